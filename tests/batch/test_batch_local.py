"""sonar-batch on a real LocalCluster: an archive folder (three .aris files, the middle one with a
damaged frame, and a bag) plus a PNG folder in one run, compared with sonar-detect frame by frame;
a second run that recomputes nothing; settings changes refused, then forced; bad usage exits 2
before any work."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from sonar_proposals.batch import cli
from sonar_proposals.batch.store import SETTINGS_FILE

from .conftest import (
    TOPIC,
    assert_same_as_detect,
    by_frame,
    damage_frame,
    read,
    repeat_aris,
    sample_bag,
    sonar_detect,
    synthetic_pngs,
)


def _files(out: Path) -> dict[str, tuple[bytes, int]]:
    return {
        str(p.relative_to(out)): (p.read_bytes(), p.stat().st_mtime_ns) for p in out.rglob("*") if p.is_file()
    }


@pytest.fixture(scope="module")
def archive_run(aris_sample, tmp_path_factory):
    """One run over ``archive/`` (a.aris, b.aris damaged at frame 3, c.aris, bag/) and ``pngs/``."""
    root = tmp_path_factory.mktemp("batch")
    archive = root / "archive"
    archive.mkdir()
    for name in ("a", "b", "c"):
        repeat_aris(aris_sample, archive / f"{name}.aris", 6)
    damage_frame(archive / "b.aris", 3)
    (archive / "d.aris").write_bytes(b"")  # not a recording at all: one row for it
    sample_bag(aris_sample, archive / "bag")
    pngs = synthetic_pngs(root / "pngs")
    out = root / "out"
    argv = [str(archive), str(pngs), "--out", str(out), "--topic", TOPIC, "--workers", "1", "--chunk", "4"]
    rc = cli.main(argv)
    return root, argv, out, rc


def test_archive_with_a_corrupt_recording_a_bag_and_pngs_matches_sonar_detect(
    archive_run, sample_detect, tmp_path, capfd
):
    root, _, out, rc = archive_run
    assert rc == 1  # the damaged frame
    archive = root / "archive"
    frames, props = read(out, "frames"), by_frame(read(out, "proposals"))
    keys = [(f["recording"], f["frame"]) for f in frames]
    assert len(keys) == len(set(keys)) == 3 * 6 + 6 + 3 + 1  # every frame exactly once
    rows = {k: f for k, f in zip(keys, frames)}
    empty = rows[(str(archive / "d.aris"), -1)]
    assert empty["name"] == "d" and "not an ARIS file: 0 bytes" in empty["error"]

    for name in ("a", "c"):
        rec = str(archive / f"{name}.aris")
        for i in range(6):
            line = dict(sample_detect[i], image=f"{name}#{i}")
            assert_same_as_detect(props[(rec, i)], rows[(rec, i)], line)
            assert rows[(rec, i)]["stamp_ns"] > 0

    rec_b = str(archive / "b.aris")
    detect_b = sonar_detect(["--aris", rec_b], tmp_path)  # frames 0-2, then the error it stops at
    assert list(detect_b) == ["b#0", "b#1", "b#2", "b#3"]
    for i in (0, 1, 2):
        assert_same_as_detect(props[(rec_b, i)], rows[(rec_b, i)], detect_b[f"b#{i}"])
    bad = rows[(rec_b, 3)]
    assert bad["error"] == detect_b["b#3"]["error"] and "frame 3" in bad["error"]
    assert bad["proposals"] == 0 and (rec_b, 3) not in props
    for i in (4, 5):  # ARIS frames have a fixed size: the ones after a bad frame are read
        assert_same_as_detect(props[(rec_b, i)], rows[(rec_b, i)], dict(sample_detect[i], image=f"b#{i}"))

    rec_bag = str(archive / "bag")
    detect_bag = sonar_detect(["--bag", rec_bag, "--topic", TOPIC], tmp_path)
    assert len(detect_bag) == 6
    for i in range(6):
        assert_same_as_detect(props[(rec_bag, i)], rows[(rec_bag, i)], detect_bag[f"bag#{i}"])

    rec_png = str(root / "pngs")
    detect_png = sonar_detect(["--images", rec_png], tmp_path)
    for i in range(3):
        assert_same_as_detect(props[(rec_png, i)], rows[(rec_png, i)], detect_png[f"synth-{i}"])
        assert rows[(rec_png, i)]["stamp_ns"] == 0
        assert props[(rec_png, i)][0]["range_m"] is None


def test_second_run_recomputes_nothing_and_changes_nothing(archive_run, capfd):
    _, argv, out, _ = archive_run
    before = _files(out)
    capfd.readouterr()
    assert cli.main(argv) == 1  # the dataset still holds the damaged frame's error
    err = capfd.readouterr().err
    assert (
        "0 to run, 9 skipped" in err
        and "1 failed (1 in skipped chunks)" in err
        and "1 recordings unreadable" in err
    )
    assert _files(out) == before  # same bytes, same files, not rewritten


def test_other_settings_are_refused(archive_run, capfd):
    _, argv, out, _ = archive_run
    before = _files(out)
    capfd.readouterr()
    assert cli.main([*argv, "--top-k", "5"]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and SETTINGS_FILE in err[0] and "proposal" in err[0] and "--force" in err[0]
    assert _files(out) == before


def test_force_starts_again_with_the_new_settings(aris_sample, tmp_path):
    out = tmp_path / "out"
    argv = [str(aris_sample), "--out", str(out), "--workers", "1", "--chunk", "4"]
    assert cli.main(argv) == 0
    assert cli.main([*argv, "--top-k", "3"]) == 2
    assert cli.main([*argv, "--top-k", "3", "--force"]) == 0
    frames = read(out, "frames")
    assert [f["frame"] for f in frames] == list(range(6)) and {f["proposals"] for f in frames} == {3}
    assert len(read(out, "proposals")) == 18


def test_usage_errors_exit_2_before_any_work(aris_sample, tmp_path, capfd):
    bad_model = tmp_path / "bad.onnx"
    bad_model.write_bytes(b"not a model")
    (tmp_path / "notes.txt").write_text("x")
    archive = tmp_path / "archive"
    archive.mkdir()
    shutil.copy(aris_sample, archive / "a.aris")
    sample_bag(aris_sample, archive / "bag")
    out = tmp_path / "out"
    cases = [
        ([str(tmp_path / "missing.aris")], "missing.aris: no such file"),
        ([str(aris_sample), "--model", str(bad_model)], "bad.onnx"),
        ([str(tmp_path / "notes.txt")], "not a recording"),
        ([str(archive)], "needs --topic"),
    ]
    for args, what in cases:
        capfd.readouterr()
        assert cli.main([*args, "--out", str(out)]) == 2, args
        err = capfd.readouterr().err.strip().splitlines()
        assert what in err[-1] and err[-1].startswith("sonar-batch: error: "), err
    assert not (out / "proposals").exists()  # nothing was computed


@pytest.mark.data
def test_val_frames_match_sonar_detect(data_root, tmp_path):
    folder = tmp_path / "val"
    folder.mkdir()
    names = (data_root / "splits" / "val.txt").read_text().split()[:3]
    for name in names:
        (folder / f"{name}.png").symlink_to(data_root / "images" / f"{name}.png")
    out = tmp_path / "out"
    assert cli.main([str(folder), "--out", str(out), "--workers", "1"]) == 0
    want = sonar_detect(["--images", str(folder)], tmp_path)
    frames, props = read(out, "frames"), by_frame(read(out, "proposals"))
    assert sorted(f["name"] for f in frames) == sorted(names)
    for f in frames:
        assert_same_as_detect(props[(str(folder), f["frame"])], f, want[f["name"]])


def test_a_stream_model_gives_sonar_detects_proposals_however_the_recording_is_cut(
    aris_sample, stream_model, tmp_path, monkeypatch
):
    """A model normalising by its stream's last 3 frames (tests/conftest.py): a chunk first proposes
    the 2 frames before it, so chunks of 2, 3 and 12 frames all give sonar-detect's proposals for the
    recording read from its start (12 frames: the sample twice). Both load with the blocked kernels
    (the timed trial pinned; the other kernels round differently in the last bit, and sonar-detect's
    0.01 px rounding can show it)."""
    from sonar_proposals.runtime import loader

    monkeypatch.setattr(loader, "_trial_ms", lambda session, *args, **kwargs: 1.0)  # the first: blocked
    model = stream_model(3)
    rec = repeat_aris(aris_sample, tmp_path / "r.aris", 12)
    line = sonar_detect(["--aris", str(rec), "--model", str(model)], tmp_path)
    for chunk in ("2", "3", "12"):
        out = tmp_path / f"out{chunk}"
        argv = [str(rec), "--out", str(out), "--model", str(model), "--workers", "1", "--chunk", chunk]
        assert cli.main(argv) == 0
        frames, props = read(out, "frames"), by_frame(read(out, "proposals"))
        assert [f["frame"] for f in frames] == list(range(12))
        for f in frames:
            assert_same_as_detect(props[(str(rec), f["frame"])], f, line[f"r#{f['frame']}"])
