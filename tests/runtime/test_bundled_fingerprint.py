"""The bundled models' output, pinned: the same proposals, bit for bit, on every frame of splits/val.txt.

The fingerprint of a model is the SHA-256 over, frame by frame in split order, the float32 bytes of its
boxes (N, 4) and then of its scores (N,), at the model's default settings (``Engine.default_config()``).
The pinned values were computed with onnxruntime's blocked kernels (``layout="blocked"``; ``auto``
picks by a timed trial, and the plain kernels round differently in the last bit), one per fp32 SIMD
level (onnxruntime and numpy pick AVX-512 or AVX2 code, which sum in different orders): ``tiny``'s
before the issue-11 refactor of the stages, ``fast``'s when its rescorer became ``fast-rescore-s8pj8n``
(issue 16, no size cue), both on AVX-512; the AVX2 pair at e7e217a (onnxruntime 1.32.0, numpy
2.4.6). A change of any bit of any proposal changes them; a release of either library that changes
its kernels would too (the failure prints the new digest). The recall test checks the figures of
runtime/models/MODEL_CARD.md with the project's own metric code (trainer/eval/metrics.py).
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
import pytest
from sonar_proposals.runtime.cpu import has_int8_dot, read_cpuinfo
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.loader import bundled_models
from sonar_proposals.runtime.png import read_png
from sonar_proposals.trainer.data import read_boxes, read_split
from sonar_proposals.trainer.eval.metrics import first_hit, recall_at_k

pytestmark = pytest.mark.data

# per fp32 SIMD level (runtime/cpu.py CpuInfo.simd): onnxruntime's AVX-512 and AVX2 kernels sum in
# different orders, so the last bits, and with them some proposals, differ between the two
PINNED = {
    "avx512f": {  # Xeon (the pins' first machine)
        "fast": "cabead61ed41ea72cd4bcc2d4d62fda3fe80a1c560e674aebeeb9c27ddda2c48",
        "tiny": "9da342369026753991d30036e9b0aa40ad7ddb390a4dfa2bfa4fbbc82013fa66",
    },
    "avx2+fma": {  # AMD EPYC (family 25) without AVX-512
        "fast": "3edfc7df4a575c8adc4bff00a510bd81e6a3c10b714ee699a1f8ddcd0de7af99",
        "tiny": "f0ec225fef29b1667ef4d4239148c9dd3ddae4e22d0334646193f6736a93d123",
    },
}
MODELS = ("fast", "tiny")
# tiny.int8.onnx forced on an AMD EPYC (family 25; AVX2, no VNNI), val @10/@50/@100/@300 (e7e217a)
AVX2_INT8 = (0.910, 0.980, 0.986, 0.994)
CARD = Path(bundled_models()["fast"]).with_name("MODEL_CARD.md")
KS = (10, 50, 100, 300)


@pytest.fixture(scope="module")
def val(data_root):
    names = read_split(data_root, "val")
    frames = [read_png(data_root / "images" / f"{n}.png") for n in names]
    gts = [read_boxes(data_root / "boxes" / f"{n}.xml")[0] for n in names]
    return frames, gts


def card_recall() -> dict[str, tuple[float, ...]]:
    """The card's "val recall @10/@50/@100/@300" row: per model (fast, tiny) the four figures."""
    row = next(ln for ln in CARD.read_text().splitlines() if ln.startswith("| val recall @10/@50/@100/@300"))
    cells = [c.strip() for c in row.strip("|").split("|")][1:]
    figures = [tuple(float(x) for x in re.findall(r"\d\.\d{3}", c)) for c in cells]
    assert all(len(f) == 4 for f in figures), row
    return dict(zip(("fast", "tiny"), figures))


@pytest.mark.parametrize("name", MODELS)
def test_bundled_model_fingerprint(val, name):
    simd = read_cpuinfo().simd
    frames, _ = val
    engine = Engine(name, precision="fp32", layout="blocked")  # the file and kernels the pins were made with
    cfg = engine.default_config()
    digest = hashlib.sha256()
    for frame in frames:
        p = engine.propose(frame, cfg)
        assert p.boxes.dtype == np.float32 and p.scores.dtype == np.float32
        digest.update(p.boxes.tobytes())
        digest.update(p.scores.tobytes())
    assert len(frames) == 249
    got = digest.hexdigest()
    if simd not in PINNED:
        pytest.skip(f"no {name} fingerprint pinned for {simd} kernels (this CPU gives {got})")
    assert got == PINNED[simd][name], f"{name} on {simd}: {got}"


@pytest.mark.parametrize("name", MODELS)
def test_bundled_model_recall_matches_card(val, name):
    assert val_recall(val, Engine(name, precision="fp32")) == card_recall()[name]


def val_recall(val, engine: Engine) -> tuple[float, ...]:
    frames, gts = val
    cfg = engine.default_config(top_k=max(KS))
    ranks = np.concatenate([first_hit(g, engine.propose(f, cfg).boxes, 0.5) for f, g in zip(frames, gts)])
    return tuple(round(float(r), 3) for r in recall_at_k(ranks, KS))


def test_tiny_int8_variant_recall_matches_card(val):
    """The int8 variant's row of the card, measured where the CPU has integer dot products (VNNI), the
    only CPUs where ``--precision auto`` picks it: there within 0.005 of the card (their kernels round
    back to float differently). With AVX2 alone, whose 8-bit kernels can saturate 16-bit sums, within
    0.005 of what an AMD EPYC without VNNI gave (:data:`AVX2_INT8`). On every CPU never 0.01 below the
    fp32 file."""
    row = next(
        ln for ln in CARD.read_text().splitlines() if ln.startswith("| val recall of the int8 variant")
    )
    card = tuple(float(x) for x in re.findall(r"\d\.\d{3}", row.split("|")[3]))
    got = val_recall(val, Engine("tiny", precision="int8"))
    assert len(card) == 4
    want = card if has_int8_dot() else AVX2_INT8 if read_cpuinfo().simd == "avx2+fma" else None
    if want is not None:
        assert max(abs(a - b) for a, b in zip(got, want)) <= 0.005, (got, want)
    assert all(a >= b - 0.01 for a, b in zip(got, card_recall()["tiny"]))
