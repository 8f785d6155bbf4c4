"""docs/foxglove-layout.json is what view/layout.py makes for the demo's sonar."""

from __future__ import annotations

import json
from pathlib import Path

from sonar_proposals.view.layout import layout_json

DOC = Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"


def test_docs_layout_is_current():
    made = json.loads(layout_json("demo"))
    assert json.loads(DOC.read_text()) == made
    image = made["content"]["items"][0]["content"]["config"]["imageMode"]
    assert image["imageTopic"] == "/sonar/demo/image"
    assert image["annotations"] == {"/sonar/demo/proposals": {"visible": True}}
