"""A tiny watertank-like data folder: synthetic frames (runtime/synth.py) with named boxes."""

from __future__ import annotations

import pytest
from sonar_proposals.runtime.png import write_png
from sonar_proposals.runtime.synth import SynthConfig, synth_frame

# Two boxes a frame (the synthetic frame's own), labelled as listed.
TRAIN = (
    ("Can", "Wall"),  # t0
    ("Bottle", "Wall"),  # t1
    ("Chain", "Hook"),  # t2
    ("Valve", "Wall"),  # t3
    ("Tire", "Can"),  # t4
    ("Drink-carton", "Wall"),  # t5
    ("Propeller", "Wall"),  # t6
    ("Shampoo-bottle", "Standing-bottle"),  # t7
)
VAL = (("Bottle", "Can"), ("Tire", "Chain"), ("Hook", "Wall"))


@pytest.fixture()
def tiny_data(tmp_path):
    root = tmp_path / "data"
    for d in ("images", "boxes", "splits"):
        (root / d).mkdir(parents=True)
    cfg = SynthConfig(width=160, height=240, min_objects=2, max_objects=2)
    for prefix, frames, seed0 in (("t", TRAIN, 0), ("v", VAL, 100)):
        for i, labels in enumerate(frames):
            f = synth_frame(seed0 + i, cfg)
            assert len(f.boxes) == len(labels)
            write_png(root / "images" / f"{prefix}{i}.png", f.image)
            objs = "".join(
                f"<object><name>{lab}</name><bndbox><x>{b[0]:.0f}</x><y>{b[1]:.0f}</y>"
                f"<w>{b[2] - b[0]:.0f}</w><h>{b[3] - b[1]:.0f}</h></bndbox></object>"
                for lab, b in zip(labels, f.boxes)
            )
            (root / "boxes" / f"{prefix}{i}.xml").write_text(f"<annotation>{objs}</annotation>")
        split = "train" if prefix == "t" else "val"
        (root / "splits" / f"{split}.txt").write_text("".join(f"{prefix}{i}\n" for i in range(len(frames))))
    return root
