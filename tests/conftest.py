"""Shared fixtures: the real data folder (tests that need it skip when it is absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

REF_ARIS = Path(__file__).resolve().parents[1].parent / "shared" / "ref" / "aris" / "sample.aris"


@pytest.fixture(scope="session")
def data_root():
    from sonar_proposals.trainer.data import default_root

    root = default_root()
    if root is None or not (root / "images").is_dir():
        pytest.skip("real watertank data not found (set SONAR_DATA or place ../shared/data/watertank)")
    return root


@pytest.fixture(scope="session")
def aris_sample() -> Path:
    """The real 6-frame ARIS 1200 recording of ../shared/ref (tests that need it skip without it)."""
    if not REF_ARIS.is_file():
        pytest.skip(f"ARIS reference recording not found: {REF_ARIS}")
    return REF_ARIS


@pytest.fixture(scope="session")
def stream_model(tmp_path_factory):
    """``stream_model(frames)``: the bundled ``fast`` with an intensity normalisation over a stream of
    ``frames`` frames (runtime/normalize.py, version 3) written into its metadata, its rescorer beside
    it: a model whose proposals depend on the frames before each one."""
    return lambda frames: _stream_model(tmp_path_factory.mktemp("stream"), frames)


def _stream_model(folder, frames: int):
    import shutil

    onnx = pytest.importorskip("onnx")
    from sonar_proposals.export.onnx_export import write_onnx
    from sonar_proposals.runtime.contract import INTENSITY_KEY
    from sonar_proposals.runtime.loader import BUNDLED_MODEL
    from sonar_proposals.runtime.normalize import Intensity

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rescorer = BUNDLED_MODEL.with_name(BUNDLED_MODEL.stem + ".rescore.onnx")
    shutil.copy(rescorer, folder / rescorer.name)
    proto = onnx.load(str(BUNDLED_MODEL))
    meta = {p.key: p.value for p in proto.metadata_props}
    meta[INTENSITY_KEY] = Intensity(frames=frames).to_json()
    return write_onnx(proto, meta, folder / BUNDLED_MODEL.name)
