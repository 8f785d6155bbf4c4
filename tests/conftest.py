"""Shared fixtures: the real data folder (tests that need it skip when it is absent)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def data_root():
    from sonar_proposals.trainer.data import default_root

    root = default_root()
    if root is None or not (root / "images").is_dir():
        pytest.skip("real watertank data not found (set SONAR_DATA or place ../shared/data/watertank)")
    return root
