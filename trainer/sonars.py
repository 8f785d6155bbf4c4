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

``--sonar-changes`` names the changes drawn (default all six); the others are drawn and dropped.

:func:`normalise` maps a frame as the engine does for a model with the ``intensity`` metadata key
(runtime/normalize.py over runtime/valid.py's :func:`span_mask`, the valid region of a frame without
geometry), so training and inference see the same numbers; ``export-onnx`` writes that key for a
checkpoint trained with ``--intensity`` (the checkpoint records it). From the contract's version 2 a
frame is normalised in a stream: :class:`Reference` gives it the other frames of one, training frames
under the same changes of values (one sonar at one setting), as the engine's stream at sea holds the
last frames of one sonar.
"""

from __future__ import annotations

import math

import numpy as np

from ..runtime import perturb
from ..runtime.contract import INTENSITY_FRAMES, INTENSITY_TAIL
from ..runtime.errors import ConfigError
from ..runtime.normalize import Intensity, IntensityStream
from ..runtime.valid import span_mask

__all__ = [
    "CHANGES",
    "Reference",
    "apply",
    "change",
    "check_changes",
    "check_sonars",
    "draw",
    "normalise",
    "to_uint8",
]

APERTURE = (14.0, 130.0)  # degrees
RESOLUTION = (0.5, 1.5)  # factor, log-uniform
OFFSET_DB = 20.0  # +-
SCALE = (0.25, 4.0)  # log-uniform
GAMMA = (0.4, 2.5)  # log-uniform
SPECKLE = (0.1, 0.5)  # relative std
P_APERTURE, P_RESOLUTION, P_OFFSET, P_SCALE, P_GAMMA, P_SPECKLE = 1 / 3, 1 / 4, 1 / 2, 1 / 2, 1 / 2, 1 / 3
MIN_VALID = 64  # pixels: a change that leaves fewer valid pixels is not applied
CHANGES = ("aperture", "resolution", "offset_db", "scale", "gamma", "speckle")  # --sonar-changes
REF_POOL = 64  # training frames a training frame's stream draws its other frames from (Reference)
_VALUES = {
    "offset_db": perturb.offset_db,
    "scale": perturb.scale,
    "gamma": perturb.gamma,
    "speckle": perturb.speckle,
}

_INTENSITY = Intensity()


def check_sonars(p: float) -> None:
    """ConfigError unless ``p`` (the share of training frames changed) is within 0..1."""
    if not 0.0 <= p <= 1.0:
        raise ConfigError(f"--sonars {p}: a share of the training frames, 0..1")


def to_uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def _log_uniform(rng, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def draw(rng, p: float, changes: tuple[str, ...] = CHANGES) -> tuple[tuple, ...]:
    """The changes (name, strength) of one training frame, with probability ``p`` (module docstring),
    only those named in ``changes`` (``--sonar-changes``; the others are drawn and dropped, so the
    draws do not depend on it); () for a frame left as recorded. Every draw from ``rng``."""
    if p <= 0 or rng.random() >= p:
        return ()
    ops: list[tuple] = []
    if rng.random() < P_APERTURE:
        ops.append(("aperture", rng.uniform(*APERTURE)))
    if rng.random() < P_RESOLUTION:
        ops.append(("resolution", _log_uniform(rng, *RESOLUTION)))
    if rng.random() < P_OFFSET:
        ops.append(("offset_db", rng.uniform(-OFFSET_DB, OFFSET_DB)))
    if rng.random() < P_SCALE:
        ops.append(("scale", _log_uniform(rng, *SCALE)))
    if rng.random() < P_GAMMA:
        ops.append(("gamma", _log_uniform(rng, *GAMMA)))
    if rng.random() < P_SPECKLE:
        ops.append(("speckle", rng.uniform(*SPECKLE), int(rng.integers(2**31))))
    return tuple(op for op in ops if op[0] in changes)


def check_changes(changes: tuple[str, ...]) -> None:
    """ConfigError unless every name is one of :data:`CHANGES`."""
    bad = [c for c in changes if c not in CHANGES]
    if bad or not changes:
        raise ConfigError(f"--sonar-changes {','.join(changes)}: names among {','.join(CHANGES)}")


def apply(image: np.ndarray, boxes: np.ndarray, ops: tuple[tuple, ...], values_only: bool = False):
    """``image`` (uint8 (H, W)) and ``boxes`` (float32 (N, 4) xyxy) under the changes ``ops``
    (:func:`draw`), in their order; ``values_only``: the changes of pixel values alone (offset, scale,
    gamma, speckle), as a stream's other frames take them (:class:`Reference`)."""
    if not ops:
        return image, boxes
    c = perturb.Changed(image, np.asarray(boxes, np.float32).reshape(-1, 4), span_mask(image))
    for name, strength, *seed in ops:
        if name == "aperture" and not values_only:
            try:
                c = _kept(c, perturb.aperture(c.image, c.boxes, c.valid, strength))
            except ValueError:  # a valid region without a fan's straight sides: no apex to turn about
                pass
        elif name == "resolution" and not values_only:
            c = _kept(c, perturb.resolution(c.image, c.boxes, c.valid, strength))
        elif name in _VALUES:
            c = _VALUES[name](c.image, c.boxes, c.valid, strength, *seed)
    return c.image, c.boxes


def change(
    image: np.ndarray, boxes: np.ndarray, rng, p: float, changes: tuple[str, ...] = CHANGES
) -> tuple[np.ndarray, np.ndarray]:
    """``image`` (uint8 (H, W)) and ``boxes`` (float32 (N, 4) xyxy) as another sonar or setting would
    show them, with probability ``p`` (module docstring); otherwise as given. Every draw from ``rng``."""
    return apply(image, boxes, draw(rng, p, changes))


def _kept(before: perturb.Changed, after: perturb.Changed) -> perturb.Changed:
    """``after`` unless it left too little of the fan to learn from."""
    return after if int(after.valid.sum()) >= MIN_VALID else before


class Reference:
    """The other frames of a training frame's stream (runtime/normalize.py, versions 2 and 3): a stream is one
    sonar at one setting, so its other ``frames - 1`` frames are training frames drawn at random from a
    pool of ``pool`` (every second pixel each way) under the same changes of pixel values; their
    statistics and the frame's own give the stream's, as the engine's stream does at sea."""

    def __init__(self, frames: list, norm: Intensity = _INTENSITY, pool: int = REF_POOL, seed: int = 0):
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(frames), size=min(pool, len(frames)), replace=False) if frames else []
        self.norm = norm
        self.images = [to_uint8(np.asarray(frames[i][0]))[::2, ::2].copy() for i in pick]
        self.valid = [span_mask(im) for im in self.images]
        self.recorded = [norm.stats(im, v) for im, v in zip(self.images, self.valid)]

    def stream(self, ops: tuple[tuple, ...], rng) -> IntensityStream:
        """A stream holding ``frames - 1`` frames drawn from ``rng`` under ``ops``' changes of values."""
        s = self.norm.stream()
        n = min(s.frames - 1, len(self.images))  # version 1: a stream of 1 frame, none else
        changes = any(op[0] in _VALUES for op in ops)
        for i in rng.choice(len(self.images), size=n, replace=False) if n else []:
            if not changes:
                s.add(self.recorded[i])
                continue
            moved = tuple((*op[:2], int(rng.integers(2**31))) if op[0] == "speckle" else op for op in ops)
            im, _ = apply(self.images[i], np.zeros((0, 4), np.float32), moved, values_only=True)
            s.add(self.norm.stats(im, self.valid[i]))
        return s


def normalise(
    image: np.ndarray, stream: IntensityStream | None = None, norm: Intensity = _INTENSITY
) -> np.ndarray:
    """``image`` (uint8 or float32 (H, W), 0..255) normalised as the engine does for a model with the
    intensity normalisation ``norm`` (the contract's), in ``stream`` (:class:`Reference`; None: the
    frame's own statistics): float32 (H, W)."""
    return norm.apply(np.asarray(image, np.float32), span_mask(image), stream)


def intensity_of(frames: int, tail: float = INTENSITY_TAIL) -> Intensity:
    """``--intensity-frames`` / ``--intensity-tail``'s normalisation: the contract's over a stream of
    ``frames`` frames, a saturated pixel shown ``tail`` above the map of full scale (version 3); tail 0:
    none, version 2 (``fast-any-v2``), or with frames 1 a frame's own statistics (version 1, as
    ``tiny-any-v1`` was trained)."""
    if tail == 0:
        return Intensity(version=1, frames=1) if frames == 1 else Intensity(version=2, frames=frames)
    return Intensity(frames=frames, tail=tail)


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
    p.add_argument(
        "--sonar-changes",
        type=lambda t: tuple(x for x in t.split(",") if x),
        default=CHANGES,
        metavar="NAMES",
        help=f"{where}the changes --sonars draws, comma-separated (default: all, {','.join(CHANGES)})",
    )
    if intensity:
        p.add_argument(
            "--intensity-frames",
            type=int,
            default=INTENSITY_FRAMES,
            metavar="N",
            help=f"{where}with --intensity: normalise by the statistics of a stream of N frames "
            f"(runtime/normalize.py; default {INTENSITY_FRAMES}); 1: each frame's own",
        )
        p.add_argument(
            "--intensity-tail",
            type=float,
            default=INTENSITY_TAIL,
            metavar="T",
            help=f"{where}with --intensity: show a saturated pixel T model units above the map of full "
            f"scale (version 3; default {INTENSITY_TAIL}); 0: as the map puts it (version 2; with "
            "--intensity-frames 1 version 1)",
        )
        p.add_argument(
            "--intensity",
            action="store_true",
            help=f"{where}normalise every frame's intensity as the runtime does (runtime/normalize.py); "
            "export-onnx then stores the normalisation in the model",
        )
