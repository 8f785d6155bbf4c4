"""The rescorer in int8 against fp32: batches of real crops, one thread, interleaved (issues 15, 16).

    python benchmarks/research/int8_rescorer.py [MODEL.onnx]

Takes the best 100 first-stage proposals (no rescoring) of the first 40 of the first 896 training frames
(never val) under MODEL (default: the bundled ``fast``), crops them as the engine does, calibrates a
static QDQ (per channel) copy of MODEL's rescorer on the first 32 frames' crops (export/quantize.py,
runs/int8/rescore.int8.onnx), and prints the median ``session.run`` of both on the other 8 frames'
crops (5 passes, interleaved) with the largest score difference.
"""

import os
import sys
import time
from pathlib import Path

import numpy as np
from sonar_proposals.export.quantize import quantize_feeds
from sonar_proposals.runtime.contract import CROPS_INPUT, EXTRAS_INPUT, rescore_extras
from sonar_proposals.runtime.crops import crop_boxes
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.loader import new_session
from sonar_proposals.runtime.png import read_png

os.sched_setaffinity(0, {0})
D = Path("../shared/data/watertank")
engine = Engine(sys.argv[1] if len(sys.argv) > 1 else "fast", threads=1)
if engine.second is None:
    raise SystemExit(f"{engine.model_id}: no rescorer")
info = engine.second.info
feeds = []
for name in (D / "splits" / "train.txt").read_text().split()[:40]:
    image = read_png(D / "images" / f"{name}.png")
    p = engine.propose(image, engine.default_config(rescore=0))
    crops = crop_boxes(image.astype(np.float32), p.boxes[:100], info.size, info.context)[:, None]
    feeds.append(
        {CROPS_INPUT: crops.astype(np.float32), EXTRAS_INPUT: rescore_extras(p.boxes[:100], p.scores[:100])}
    )

os.makedirs("runs/int8", exist_ok=True)
src, q = engine.model.rescorer, Path("runs/int8/rescore.int8.onnx")
quantize_feeds(src, q, feeds[:32])
a, b = (new_session(p, 1, "the rescorer") for p in (src, q))
ta, tb, err = [], [], 0.0
for _ in range(5):
    for f in feeds[32:]:
        t = time.perf_counter()
        oa = a.run(None, f)
        ta.append(time.perf_counter() - t)
        t = time.perf_counter()
        ob = b.run(None, f)
        tb.append(time.perf_counter() - t)
        err = max(err, float(np.abs(oa[0] - ob[0]).max()))
print(f"{engine.model_id} rescorer, batches of {len(feeds[32][CROPS_INPUT])} crops, one thread:")
print(
    f"fp32 {np.median(ta) * 1e3:.2f} ms, int8 {np.median(tb) * 1e3:.2f} ms; score max abs difference {err:.3f}"
)
