"""Fixtures of the frame-source tests: the real ARIS reference recording (skip when absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

REF_ARIS = Path(__file__).resolve().parents[3].parent / "shared" / "ref" / "aris"


@pytest.fixture(scope="session")
def aris_ref() -> Path:
    """``../shared/ref/aris`` (headers, beam-width tables, sample.aris)."""
    if not (REF_ARIS / "sample.aris").is_file():
        pytest.skip(f"ARIS reference material not found: {REF_ARIS / 'sample.aris'}")
    return REF_ARIS


@pytest.fixture(scope="session")
def aris_sample(aris_ref: Path) -> Path:
    """The real 6-frame ARIS 1200 telephoto recording."""
    return aris_ref / "sample.aris"
