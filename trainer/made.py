"""Made objects for copy-paste augmentation (trainer/copypaste.py): generic shapes with a shadow, drawn
from random numbers alone, no class's look in them.

:func:`made_object` makes one of :data:`SHAPES`: a speckled ellipse or bar of random size, aspect and
angle, 1.5-3.5 times as bright as the background it lands on, with a shadow 0.5-2 times its height,
darkened to 0.3-0.7: shapes and sizes no class need have, with the physics every object shares.

runtime/synth.py draws the objects of its whole synthetic frames with a shadow model of its own, and
the two are kept apart on purpose: a synthetic frame knows its fan's geometry (apex, bearing and range
of every pixel), so its shadows fall along range at the object's bearings, while the made objects land
in recorded frames whose geometry the data does not give, so theirs is the band above each of their
columns (the range axis runs up the fan images). Both are pinned: the bundled ``fast`` and the
published leave-out folds were trained on these objects draw for draw (tests/trainer/test_made.py),
and the demo's and the tests' synthetic frames on runtime/synth.py's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SHAPES = ("ellipse", "bar")  # what made_object makes, drawn alike

MADE_SIDE = (10.0, 120.0)  # a made object's longer side, pixels (log-uniform)
MADE_GAIN = (1.5, 3.5)  # a made object's mean return over the local background's median
MADE_SHADOW = (0.3, 0.7)  # its shadow's darkening
MADE_SHADOW_LEN = (0.5, 2.0)  # its shadow's length, in object heights


@dataclass(frozen=True)
class MadeObject:
    """An object to paste (trainer/copypaste.py)."""

    pixels: np.ndarray  # (h, w) float32, the object's box: multiples of the background it lands on
    mask: np.ndarray  # (h, w) bool, the object's pixels
    shadow: float  # factor on the band above the pasted object (its acoustic shadow)
    shadow_len: float  # that band's height, in object heights


def _turned_grid(a: float, b: float, t: float):
    """Pixel grid around a shape with half axes ``a``, ``b`` turned by ``t``: coordinates along them."""
    half = int(np.ceil(max(abs(a * np.cos(t)) + abs(b * np.sin(t)), abs(a * np.sin(t)) + abs(b * np.cos(t)))))
    v, u = np.mgrid[-half : half + 1, -half : half + 1].astype(np.float32)
    return u * np.cos(t) + v * np.sin(t), -u * np.sin(t) + v * np.cos(t)


def made_object(rng) -> MadeObject:
    """A generic object (module docstring): an ``ellipse`` or a ``bar`` (drawn alike), longer side
    log-uniform in MADE_SIDE, aspect 1-4, turned by any angle; Rayleigh speckle whose mean is MADE_GAIN
    times the background it lands on, falling to 0.6 of that away from the sonar (up); a shadow
    MADE_SHADOW_LEN heights long, darkened to MADE_SHADOW."""
    kind = SHAPES[int(rng.integers(len(SHAPES)))]
    long = float(np.exp(rng.uniform(np.log(MADE_SIDE[0]), np.log(MADE_SIDE[1]))))
    shadow, shadow_len = float(rng.uniform(*MADE_SHADOW)), float(rng.uniform(*MADE_SHADOW_LEN))
    a, b = long / 2, long / 2 / float(np.exp(rng.uniform(0.0, np.log(4.0))))  # half axes
    t = rng.uniform(0, np.pi)
    ur, vr = _turned_grid(a, b, t)
    if kind == "ellipse":
        mask = (ur / a) ** 2 + (vr / b) ** 2 <= 1.0
    else:
        mask = (np.abs(ur) <= a) & (np.abs(vr) <= max(b, 1.0))
    ys, xs = np.nonzero(mask)
    mask = mask[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
    ramp = np.linspace(0.6, 1.0, mask.shape[0], dtype=np.float32)[:, None]  # brightest facing the sonar
    gain = rng.uniform(*MADE_GAIN) / np.sqrt(np.pi / 2)  # Rayleigh scale for that mean
    pixels = (rng.rayleigh(gain, mask.shape) * ramp).astype(np.float32)
    return MadeObject(pixels, mask, shadow, shadow_len)
