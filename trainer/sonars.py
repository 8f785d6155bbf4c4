"""Other sonars and settings as training augmentation (``--sonars P``), and the intensity
normalisation the runtime applies (``--intensity``), for both stages.

:func:`change` gives a training frame, with probability ``P``, the look of another sonar or setting
(runtime/perturb.py, the changes benchmarks/robustness.py measures): each of these independently,
drawn over the ranges that benchmark spans, applied in this order:

- a fan of another aperture (14..130 degrees; a narrower fan cut about the same apex, or the frame in
  a wider black canvas), so the fan's edge and apex stop being objects: probability 1/3;
- another resolution (x0.5..x1.5, log-uniform; x2 is left out of training for its cost): 1/4;
- a gain offset of -20..+20 dB of ARIS's log samples: 1/2;
- a factor on the values (x0.25..x4, log-uniform, saturating at 255): 1/2;
- another display curve (gamma 0.4..2.5, log-uniform): 1/2;
- multiplicative speckle of relative std 0.1..0.5: 1/3.

Range direction is not augmented: the tools know it (a frame's geometry, or ``--range-down``) and the
engine turns such frames before the network sees them (runtime/engine.py). Blur across beams is not
augmented either: the bundled models hold it unaugmented (docs/RESULTS.md, robustness).

:func:`normalise` maps a frame as the engine does for a model with the ``intensity`` metadata key
(runtime/normalize.py over runtime/valid.py's :func:`span_mask`, the valid region of a frame without
geometry), so training and inference see the same numbers; ``export-onnx`` writes that key for a
checkpoint trained with ``--intensity``.
"""

from __future__ import annotations

import math

import numpy as np

from ..runtime import perturb
from ..runtime.errors import ConfigError
from ..runtime.normalize import Intensity
from ..runtime.valid import span_mask

__all__ = ["change", "check_sonars", "normalise", "to_uint8"]

APERTURE = (14.0, 130.0)  # degrees
RESOLUTION = (0.5, 1.5)  # factor, log-uniform
OFFSET_DB = 20.0  # +-
SCALE = (0.25, 4.0)  # log-uniform
GAMMA = (0.4, 2.5)  # log-uniform
SPECKLE = (0.1, 0.5)  # relative std
P_APERTURE, P_RESOLUTION, P_OFFSET, P_SCALE, P_GAMMA, P_SPECKLE = 1 / 3, 1 / 4, 1 / 2, 1 / 2, 1 / 2, 1 / 3
MIN_VALID = 64  # pixels: a change that leaves fewer valid pixels is not applied

_INTENSITY = Intensity()


def check_sonars(p: float) -> None:
    """ConfigError unless ``p`` (the share of training frames changed) is within 0..1."""
    if not 0.0 <= p <= 1.0:
        raise ConfigError(f"--sonars {p}: a share of the training frames, 0..1")


def to_uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def _log_uniform(rng, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def change(image: np.ndarray, boxes: np.ndarray, rng, p: float) -> tuple[np.ndarray, np.ndarray]:
    """``image`` (uint8 (H, W)) and ``boxes`` (float32 (N, 4) xyxy) as another sonar or setting would
    show them, with probability ``p`` (module docstring); otherwise as given. Every draw from ``rng``."""
    if p <= 0 or rng.random() >= p:
        return image, boxes
    c = perturb.Changed(image, np.asarray(boxes, np.float32).reshape(-1, 4), span_mask(image))
    if rng.random() < P_APERTURE:
        degrees = rng.uniform(*APERTURE)
        try:
            c = _kept(c, perturb.aperture(c.image, c.boxes, c.valid, degrees))
        except ValueError:  # a valid region without a fan's straight sides: no apex to turn about
            pass
    if rng.random() < P_RESOLUTION:
        c = _kept(c, perturb.resolution(c.image, c.boxes, c.valid, _log_uniform(rng, *RESOLUTION)))
    if rng.random() < P_OFFSET:
        c = perturb.offset_db(c.image, c.boxes, c.valid, rng.uniform(-OFFSET_DB, OFFSET_DB))
    if rng.random() < P_SCALE:
        c = perturb.scale(c.image, c.boxes, c.valid, _log_uniform(rng, *SCALE))
    if rng.random() < P_GAMMA:
        c = perturb.gamma(c.image, c.boxes, c.valid, _log_uniform(rng, *GAMMA))
    if rng.random() < P_SPECKLE:
        c = perturb.speckle(c.image, c.boxes, c.valid, rng.uniform(*SPECKLE), int(rng.integers(2**31)))
    return c.image, c.boxes


def _kept(before: perturb.Changed, after: perturb.Changed) -> perturb.Changed:
    """``after`` unless it left too little of the fan to learn from."""
    return after if int(after.valid.sum()) >= MIN_VALID else before


def normalise(image: np.ndarray) -> np.ndarray:
    """``image`` (uint8 or float32 (H, W), 0..255) normalised as the engine does for a model with the
    contract's intensity normalisation: float32 (H, W)."""
    return _INTENSITY.apply(np.asarray(image, np.float32), span_mask(image))


def add_sonar_arguments(p, share: float, where: str = "", intensity: bool = True) -> None:
    """``--sonars`` (default ``share``) and, with ``intensity``, ``--intensity`` on parser ``p``
    (``where``: e.g. "frames input: " before their help)."""
    p.add_argument(
        "--sonars",
        type=float,
        default=share,
        metavar="P",
        help=f"{where}show this share (0..1) of the training frames as another sonar or setting "
        "(aperture, resolution, gain, scale, gamma, speckle: trainer/sonars.py)",
    )
    if intensity:
        p.add_argument(
            "--intensity",
            action="store_true",
            help=f"{where}normalise every frame's intensity as the runtime does (runtime/normalize.py); "
            "export-onnx then stores the normalisation in the model",
        )
