"""``sonar_proposals.runtime``'s curated names (runtime/__init__.py), each imported on first use."""

from __future__ import annotations

import sonar_proposals.runtime as R


def test_curated_names_resolve_to_their_modules():
    from sonar_proposals.runtime.engine import Engine
    from sonar_proposals.runtime.loader import load_model
    from sonar_proposals.runtime.sources import frames
    from sonar_proposals.runtime.stages import ProposalConfig, Proposals

    assert (R.Engine, R.load_model, R.ProposalConfig, R.Proposals) == (
        Engine,
        load_model,
        ProposalConfig,
        Proposals,
    )
    sources = ["FrameSource", "SourceFrame", "PngFrames", "SyntheticFrames", "ArisFrames", "BagFrames"]
    assert all(getattr(R, name) is getattr(frames, name) for name in sources)
    assert sorted(R.__all__) == sorted(["Engine", "load_model", "ProposalConfig", "Proposals", *sources])
    assert set(R.__all__) <= set(dir(R))


def test_a_name_outside_the_api_is_an_attribute_error():
    import pytest

    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        R.nothing_here  # noqa: B018
