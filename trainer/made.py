"""Made objects for copy-paste augmentation (trainer/copypaste.py): generic shapes with a shadow,
drawn from random numbers alone, no class's look in them (issue 16; docs/RESULTS.md section 10b).

:func:`synthetic_cutout` makes one of :data:`SHAPES`: a speckled ellipse or bar of random size, aspect
and angle (the returns of runtime/synth.py's objects, turned), 1.5-3.5 times as bright as the background
it lands on, with a shadow 0.5-2 times its height, darkened to 0.3-0.7 - shapes and sizes no class need
have, with the physics every object shares. Rings, beads and upright objects (whose box takes in their
shadow) were made after seeing which withheld classes failed; blobs (a random outline, uneven returns,
gaps) are no shape in particular. A :class:`Cutout` is what trainer/copypaste.py pastes, cut from a
frame or made here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..runtime.errors import ConfigError

SHAPES = ("ellipse", "bar", "ring", "beads", "upright", "blob")  # what synthetic_cutout can make
BASIC_SHAPES = ("ellipse", "bar")  # the shapes of section 10b (the default)


@dataclass(frozen=True)
class Cutout:
    """An object to paste (trainer/copypaste.py): cut from a frame (``object_bank``) or made here."""

    pixels: np.ndarray  # (h, w) uint8, the object's box
    mask: np.ndarray  # (h, w) bool, the object's pixels
    shadow: float = 1.0  # factor on the band above the pasted object (its acoustic shadow); 1: none
    shadow_len: float = 0.0  # that band's height, in object heights
    relative: bool = False  # pixels are multiples of the median of the fan pixels they are pasted on
    boxed_shadow: bool = False  # the pasted object's box takes in its shadow (an upright object)


SYNTH_SIDE = (10.0, 120.0)  # a made object's longer side, pixels (log-uniform)
SYNTH_GAIN = (1.5, 3.5)  # a made object's mean return over the local background's median
SYNTH_SHADOW = (0.3, 0.7)  # its shadow's darkening


def check_shapes(shapes: tuple[str, ...]) -> tuple[str, ...]:
    """``shapes`` if it is a non-empty set of :data:`SHAPES`, else ConfigError naming the bad one."""
    if not shapes:
        raise ConfigError(f"--paste-shapes: name at least one of {', '.join(SHAPES)}")
    for k in shapes:
        if k not in SHAPES:
            raise ConfigError(f"--paste-shapes: unknown shape {k!r} (one of {', '.join(SHAPES)})")
    return tuple(dict.fromkeys(shapes))


def shapes_arg(text: str) -> tuple[str, ...]:
    """argparse type of ``--paste-shapes``: comma-separated names of :data:`SHAPES`."""
    import argparse

    try:
        return check_shapes(tuple(k.strip() for k in text.split(",") if k.strip()))
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--paste-shapes: ")) from None


def _turned_grid(a: float, b: float, t: float):
    """Pixel grid around a shape with half axes ``a``, ``b`` turned by ``t``: coordinates along them."""
    half = int(np.ceil(max(abs(a * np.cos(t)) + abs(b * np.sin(t)), abs(a * np.sin(t)) + abs(b * np.cos(t)))))
    v, u = np.mgrid[-half : half + 1, -half : half + 1].astype(np.float32)
    return u * np.cos(t) + v * np.sin(t), -u * np.sin(t) + v * np.cos(t)


def _beads(rng, long: float) -> np.ndarray:
    """Discs of one radius (1.5-4 px) a radius or two apart along a bent line ``long`` px long."""
    r = float(rng.uniform(1.5, 4.0))
    n = max(int(long / (r * rng.uniform(1.5, 2.5))), 3)
    t0, bend = rng.uniform(0, 2 * np.pi), rng.uniform(-2.0, 2.0) / long
    step = long / n
    ang = t0 + bend * step * np.arange(n)
    cy, cx = np.cumsum(step * np.sin(ang)), np.cumsum(step * np.cos(ang))
    cy, cx = cy - cy.min() + r + 1, cx - cx.min() + r + 1
    v, u = np.mgrid[0 : int(cy.max() + r + 2), 0 : int(cx.max() + r + 2)].astype(np.float32)
    mask = np.zeros(v.shape, bool)
    for y, x in zip(cy, cx, strict=True):
        mask |= (v - y) ** 2 + (u - x) ** 2 <= r * r
    return mask


def _smooth_field(rng, shape: tuple[int, int], cells: int) -> np.ndarray:
    """Uniform noise on a ``cells`` x ``cells`` grid, bilinearly spread over ``shape``: values in 0..1
    that vary over a few cells of the shape, not from pixel to pixel."""
    grid = rng.random((cells, cells))
    ys, xs = np.linspace(0, cells - 1, shape[0]), np.linspace(0, cells - 1, shape[1])
    rows = np.stack([np.interp(xs, np.arange(cells), g) for g in grid])  # (cells, W)
    return np.stack([np.interp(ys, np.arange(cells), c) for c in rows.T], axis=1).astype(np.float32)


def _blob(rng, a: float, b: float, t: float) -> tuple[np.ndarray, np.ndarray]:
    """An irregular object in an ellipse's place (half axes ``a``, ``b``, turned by ``t``): its outline the
    ellipse's times 1 + random harmonics 2-5 (amplitude up to 0.25 / (k / 2) each), its returns uneven
    (a smooth field over 3-6 cells, 0.4-1), and its weakest 0-35 % of pixels missing (holes, gaps, parts).
    Returns (mask, return factor) on one grid."""
    ur, vr = _turned_grid(1.7 * a, 1.7 * b, t)
    ur, vr = ur / 1.7, vr / 1.7  # the grid 1.7 times the ellipse: room for the outline's bumps
    rho, theta = np.hypot(ur / a, vr / b), np.arctan2(vr / b, ur / a)
    k = np.arange(2, 6)
    amp, phase = rng.uniform(0, 0.25, 4) / (k / 2), rng.uniform(0, 2 * np.pi, 4)
    edge = 1 + (amp[:, None, None] * np.cos(k[:, None, None] * theta + phase[:, None, None])).sum(0)
    mask = rho <= edge
    field = _smooth_field(rng, mask.shape, int(rng.integers(3, 7)))
    mask &= field >= np.quantile(field[mask], rng.uniform(0.0, 0.35))
    return mask, 0.4 + 0.6 * field


def synthetic_cutout(rng, shapes: tuple[str, ...] = BASIC_SHAPES) -> Cutout:
    """A generic object (module docstring), one of ``shapes`` drawn alike: an ``ellipse`` or a ``bar``,
    longer side log-uniform in SYNTH_SIDE, aspect 1-4, turned by any angle; a ``ring`` (such an ellipse
    with a hole of 0.4-0.75 of it); ``beads`` (small discs along a bent line that long); an ``upright``
    object (a narrow return along the range axis, 8-40 px, whose shadow, 1-4 times as long and darkened
    to 0.15-0.5, is part of its box, as boxes are drawn round standing objects); a ``blob`` (:func:`_blob`:
    an ellipse's place with a random outline, uneven returns and gaps: no shape in particular). Rayleigh speckle whose
    mean is SYNTH_GAIN times the background it lands on (``relative``), falling to 0.6 of that away
    from the sonar (up), as runtime/synth.py's bars; a shadow 0.5-2 heights long, darkened to
    SYNTH_SHADOW (an upright object's: above)."""
    kind = shapes[int(rng.integers(len(shapes)))]
    uneven = None
    long = float(np.exp(rng.uniform(np.log(SYNTH_SIDE[0]), np.log(SYNTH_SIDE[1]))))
    shadow, shadow_len = float(rng.uniform(*SYNTH_SHADOW)), float(rng.uniform(0.5, 2.0))
    if kind == "upright":
        h = float(np.exp(rng.uniform(np.log(8.0), np.log(40.0))))
        w = h / float(rng.uniform(1.5, 5.0))
        v, u = np.mgrid[0 : max(int(round(h)), 2), 0 : max(int(round(w)), 2)].astype(np.float32)
        mask = ((u + 0.5 - w / 2) / (w / 2)) ** 2 + ((v + 0.5 - h / 2) / (h / 2)) ** 2 <= 1.0
        shadow, shadow_len = float(rng.uniform(0.15, 0.5)), float(rng.uniform(1.0, 4.0))
    elif kind == "beads":
        mask = _beads(rng, long)
    else:
        a, b = long / 2, long / 2 / float(np.exp(rng.uniform(0.0, np.log(4.0))))  # half axes
        t = rng.uniform(0, np.pi)
        if kind == "blob":
            mask, uneven = _blob(rng, a, b, t)  # on its own, wider grid
        else:
            ur, vr = _turned_grid(a, b, t)
            inside = (ur / a) ** 2 + (vr / b) ** 2
            if kind == "ellipse":
                mask = inside <= 1.0
            elif kind == "ring":
                mask = (inside <= 1.0) & (inside >= rng.uniform(0.4, 0.75) ** 2) if b >= 3 else inside <= 1.0
            else:
                mask = (np.abs(ur) <= a) & (np.abs(vr) <= max(b, 1.0))
    ys, xs = np.nonzero(mask)
    box = np.s_[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
    mask = mask[box]
    ramp = np.linspace(0.6, 1.0, mask.shape[0], dtype=np.float32)[:, None]  # brightest facing the sonar
    gain = rng.uniform(*SYNTH_GAIN) / np.sqrt(np.pi / 2)  # Rayleigh scale for that mean
    pixels = (rng.rayleigh(gain, mask.shape) * ramp).astype(np.float32)
    if uneven is not None:
        pixels *= uneven[box]
    return Cutout(pixels, mask, shadow, shadow_len, True, kind == "upright")
