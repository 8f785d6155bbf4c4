"""The contract between export/, trainer/ and runtime/: what an exported file holds and how it is read.

Everything a producer (the exporter, the trainers) and the consumer (the engine) must agree on is
stated here once: the metadata format and version of both networks, their input and output names, the
rescorer's per-box "extras" (:func:`rescore_extras`), its crop keys, the box-delta scale and encoding
(encode/decode: runtime/boxes.py), the rescorer checkpoint's format and version, the network's
downsampling, the input's full scale, and the proposal settings used when a model recommends none.
numpy only.
"""

from __future__ import annotations

import numpy as np

# -- the proposal network (first stage) ----------------------------------------------------------
METADATA_FORMAT = "sonar-proposals-onnx"
METADATA_VERSION = 1
FRAME_INPUT = "frame"  # float32 (1, 1, H, W), in the model's units (MODEL_FULL_SCALE)
INPUT_KEY = "input"  # metadata key of the input's JSON description
FULL_SCALE_KEY = "full_scale"  # in it (optional; export-onnx writes none): a full-scale pixel's input value
MODEL_FULL_SCALE = 255.0  # when a model states none: raw 8-bit values, what the bundled models take
MODEL_STRIDE = 4  # the backbone's downsampling: two 2x poolings; the window stride must equal it


def objectness_names(levels: int) -> list[str]:
    """Output names of the proposal network, one (1, K, rows, cols) map per pyramid level."""
    return [f"objectness_{i}" for i in range(levels)]


# -- the rescorer (second stage) -----------------------------------------------------------------
RESCORE_FORMAT = "sonar-proposals-rescore"
RESCORE_VERSION = 1
RESCORE_CONFIG_KEY = "rescore_config"  # metadata key of the rescorer's JSON configuration
RESCORER_KEY = "rescorer"  # a proposal model's metadata naming its rescorer: {"file": NAME, "model_id": ID}
CROP_SIZE_KEY = "size"  # crop side in pixels (in the configuration)
CROP_CONTEXT_KEY = "context"  # crop = box grown by this factor about its centre
BOX_DELTAS_KEY = "box_deltas"  # the rescorer also predicts 4 box deltas per proposal
CROPS_INPUT = "crops"  # float32 (N, 1, S, S), the proposal model's units, from its working frame
EXTRAS_INPUT = "extras"  # float32 (N, NUM_EXTRAS), :func:`rescore_extras`
RESCORE_INPUTS = (CROPS_INPUT, EXTRAS_INPUT)
SCORE_OUTPUT = "score"  # (N,) predicted IoU-objectness in [0, 1]
DELTAS_OUTPUT = "deltas"  # optional (N, 4) box deltas relative to each proposal
RESCORE_CHECKPOINT_FORMAT = "sonar-proposals-rescore-checkpoint"
RESCORE_CHECKPOINT_VERSION = 1

NORMAL_SIDE = 96.0  # box sides are given to the rescorer as log(side / 96)
NUM_EXTRAS = 3
EXTRAS_DESCRIPTION = "log(w/96), log(h/96), first-stage logit"


def rescore_extras(boxes: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """The rescorer's per-box inputs besides the crop: float32 (N, 3) = log(w / 96), log(h / 96) and
    the first stage's logit (its objectness clipped to [1e-4, 1 - 1e-4])."""
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    p = np.clip(np.asarray(scores, np.float32).reshape(-1), 1e-4, 1 - 1e-4)
    if p.shape[0] != b.shape[0]:
        raise ValueError(f"{b.shape[0]} boxes but {p.shape[0]} scores")
    out = np.empty((b.shape[0], NUM_EXTRAS), np.float32)
    out[:, 0] = np.log(np.maximum(b[:, 2] - b[:, 0], 1.0) / NORMAL_SIDE)
    out[:, 1] = np.log(np.maximum(b[:, 3] - b[:, 1], 1.0) / NORMAL_SIDE)
    out[:, 2] = np.log(p / (1 - p))
    return out


# -- box deltas (the rescorer's refinement; encode/decode in runtime/boxes.py) ---------------------
DELTA_ENCODING = "center-log"  # (dx / w, dy / h, log(w' / w), log(h' / h)) relative to the box
DELTA_SCALE = (0.1, 0.1, 0.2, 0.2)  # network output times these = the encoded delta
MAX_LOG_SCALE = 2.0  # a refined side is at most e^2 (7.4x) or at least e^-2 of the original

# -- proposal settings when a model's metadata recommends none (``defaults`` metadata) --------------
DEFAULTS_KEY = "defaults"
DEFAULT_TOP_K = 100
DEFAULT_NMS = 0.8  # the paper's T_s
DEFAULT_PRE_NMS = 6000
DEFAULT_RESCORE = 0
DEFAULT_MAX_SIDE = 768  # working size: longer frames are box-averaged to it (docs/RESULTS.md section 8)
DEFAULT_MIN_SIDE = None  # shorter frames are not upsampled (a model's metadata may set a size)
DEFAULT_FAN_ONLY = False  # drop proposals centred outside the frame's valid region (runtime/valid.py)
DEFAULT_KEYS = ("top_k", "nms_iou", "pre_nms", "rescore", "max_side", "min_side", "fan_only")

# -- intensity normalisation (optional ``intensity`` metadata; runtime/normalize.py applies it) ------
# A model whose metadata has no INTENSITY_KEY takes the working frame as it is (raw values on
# MODEL_FULL_SCALE: the bundled models and the published folds). One that has it takes, per frame,
# ``center + spread * (x - median) / (p_high - p_low)`` over the valid (in-fan) pixels (runtime/valid.py),
# ``outside`` elsewhere. Percentiles are numpy's "linear" ones, so an offset ``x + b`` and a scale
# ``a x`` (a > 0) of the valid pixels leave the result unchanged (up to float rounding) as long as no
# pixel saturates. Why p10..p90: on 42 val frames (raw fan: median 66, p90 - p10 85.5 of 255) the median
# error of the normalised fan pixels after +32 / -32 levels, x0.25, x0.5, x2 (clipped to 0..255, rounded)
# is 0.000 / 0.001 / 0.016 / 0.011 / 0.012 of the spread; p50..p99 gives 0.000 / 0.000 / 0.011 / 0.007 /
# 0.165 (its upper end saturates at x2), p25..p75 0.038 at x0.25 (coarse levels). x4 saturates more
# than half of these fans (0.255): no statistic undoes that, it is left to augmentation.
# Version 2 adds ``frames``: the median and range used are the medians, over a stream's last ``frames``
# frames (this one included, frames without valid pixels left out), of each frame's own, so what one
# frame's content does to its percentiles (a wall, a bright object: the tank's fans vary 2x in p90 - p10
# frame to frame) does not move it, while a gain or scale held over the stream is undone; version 1 (no
# ``frames``) is ``frames`` 1, the frame's own statistics. A caller without a stream gets version 1's.
# Version 3 adds ``tail``: a saturated pixel (at the input's full scale, ``top`` model units) is not
# mapped where the map puts full scale but ``tail`` above it, at the mean a clipped value has: above a
# threshold c of 130..190 normalised units (where a stream at x2..x1.3 clips) the train frames' values
# exceed c by 23..28 on average (an exponential tail), so a fan clipped by a high gain shows its
# echoes about as bright as they would be, not as a flat plateau where the clip falls. A frame with
# no saturated pixel is mapped as at version 2.
INTENSITY_KEY = "intensity"  # metadata key: JSON {"name", "version", "low", "high",
# "center", "spread", "outside", "min_range", "frames" (versions 2, 3), "tail", "top" (version 3)}
INTENSITY_NAME = "fan-median-range"
INTENSITY_VERSION = 3  # this runtime reads 1, 2 and 3
INTENSITY_TAIL = 27.0  # model units above the map of full scale at which a saturated pixel is shown
INTENSITY_FRAMES = 16  # frames of a stream whose statistics' medians normalise a frame (versions 2, 3)
INTENSITY_MAX_FRAMES = 4096  # a bound on ``frames`` (the stream keeps two floats a frame)
INTENSITY_LOW = 10.0  # percentile of the valid pixels: the range's lower end
INTENSITY_HIGH = 90.0  # ... its upper end
INTENSITY_CENTER = 69.0  # the median is mapped to this (model units: the train frames' median median)
INTENSITY_SPREAD = 85.0  # p_high - p_low is mapped to this (the train frames' median p90 - p10)
INTENSITY_OUTSIDE = 0.0  # value of the pixels outside the valid region
INTENSITY_MIN_RANGE = 8.0  # a range below this (a flat or saturated fan) counts as this (model units)
