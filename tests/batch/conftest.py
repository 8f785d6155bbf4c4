"""Fixtures of the sonar-batch tests: recordings made from the real ARIS sample (6 frames), a bag
written from it, synthetic PNG frames, and sonar-detect's answers on them to compare with."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.dataset as ds
import pytest
from sonar_proposals.runtime import detect
from sonar_proposals.runtime.png import write_png
from sonar_proposals.runtime.ros2.msgtypes import PROJECTED_SONAR_IMAGE
from sonar_proposals.runtime.sources.aris import FILE_HEADER_SIZE, open_aris
from sonar_proposals.runtime.sources.bag_write import aris_sonar_messages, write_bag
from sonar_proposals.runtime.sources.frames import synth_config
from sonar_proposals.runtime.synth import synth_frame

REF_ARIS = Path(__file__).resolve().parents[2].parent / "shared" / "ref" / "aris" / "sample.aris"
TOPIC = "/fls/raw"


@pytest.fixture(scope="session")
def aris_sample() -> Path:
    if not REF_ARIS.is_file():
        pytest.skip(f"ARIS reference recording not found: {REF_ARIS}")
    return REF_ARIS


def repeat_aris(src: Path, dst: Path, frames: int) -> Path:
    """An .aris of ``frames`` frames: the file header of ``src`` and its frames again and again."""
    with open_aris(src) as f:
        size, count = f.frame_size, len(f)
    data = src.read_bytes()
    body = data[FILE_HEADER_SIZE : FILE_HEADER_SIZE + size * count]
    with open(dst, "wb") as out:
        out.write(data[:FILE_HEADER_SIZE])
        for i in range(frames):
            out.write(body[(i % count) * size : (i % count + 1) * size])
    return dst


def damage_frame(path: Path, index: int) -> None:
    """Overwrite frame ``index``'s header signature (the frame cannot be read; the others can)."""
    with open_aris(path) as f:
        offset = FILE_HEADER_SIZE + index * f.frame_size
    with open(path, "r+b") as f:
        f.seek(offset + 12)  # the frame header's signature (Version)
        f.write(b"\xde\xad\xbe\xef")


def synthetic_pngs(folder: Path, n: int = 3) -> Path:
    folder.mkdir(parents=True)
    cfg = synth_config(160, 240)
    for i in range(n):
        write_png(folder / f"synth-{i}.png", synth_frame(100 + i, cfg).image)
    return folder


def sample_bag(aris: Path, path: Path) -> Path:
    write_bag(path, TOPIC, PROJECTED_SONAR_IMAGE, aris_sonar_messages(aris), "sqlite3")
    return path


def sonar_detect(args: list[str], tmp: Path) -> dict[str, dict]:
    """sonar-detect's lines for ``args``, by image name."""
    out = tmp / f"detect-{len(list(tmp.glob('detect-*')))}.jsonl"
    detect.main([*args, "--out", str(out)])
    return {r["image"]: r for r in map(json.loads, out.read_text().splitlines())}


@pytest.fixture(scope="session")
def sample_detect(aris_sample, tmp_path_factory) -> dict[str, dict]:
    """sonar-detect on the real sample, by frame index."""
    lines = sonar_detect(["--aris", str(aris_sample)], tmp_path_factory.mktemp("detect"))
    return {int(name.split("#")[1]): r for name, r in lines.items()}


def read(out: Path, dataset: str) -> list[dict]:
    """A dataset's rows, sorted by (recording, frame, rank)."""
    rows = ds.dataset(out / dataset).to_table().to_pylist()
    return sorted(rows, key=lambda r: (r["recording"], r["frame"], r.get("rank", 0)))


def assert_same_as_detect(proposal_rows: list[dict], frame_row: dict, line: dict) -> None:
    """One frame's rows against sonar-detect's line: names, sizes, order, floats to 1e-4."""
    assert frame_row["name"] == line["image"] and frame_row["error"] is None
    assert (frame_row["width"], frame_row["height"]) == (line["width"], line["height"])
    assert frame_row["proposals"] == len(line["proposals"]) == len(proposal_rows)
    assert [r["rank"] for r in proposal_rows] == list(range(len(proposal_rows)))
    assert {r["name"] for r in proposal_rows} <= {line["image"]}
    got = np.array([[r["x"], r["y"], r["w"], r["h"], r["score"]] for r in proposal_rows]).reshape(-1, 5)
    np.testing.assert_allclose(got, np.array(line["proposals"]).reshape(-1, 5), rtol=0, atol=1e-4)
    rb = line.get("range_bearing")
    if rb is None:
        assert all(r["range_m"] is None and r["bearing_deg"] is None for r in proposal_rows)
    else:
        got_rb = np.array([[r["range_m"], r["bearing_deg"]] for r in proposal_rows]).reshape(-1, 2)
        np.testing.assert_allclose(got_rb, np.array(rb).reshape(-1, 2), rtol=0, atol=1e-4)


def by_frame(rows: list[dict]) -> dict[tuple[str, int], list[dict]]:
    out: dict[tuple[str, int], list[dict]] = {}
    for r in rows:
        out.setdefault((r["recording"], r["frame"]), []).append(r)
    return out
