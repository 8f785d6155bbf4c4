"""Copy-paste augmentation with the shared masks: objects of the training frames pasted into other
training frames at new places, scales and orientations (issue 16: objects the model never saw).

:func:`object_bank` cuts every labelled object of the training frames out of its frame: the pixels of
its box where the frame's mask (``masks/NAME.png``: 0 background, 1-11 the classes) holds the box's
class, dilated by one pixel so the object's rim comes along. :func:`paste` then puts 0..``count``
random objects into a frame: each scaled by exp(U(-0.4, 0.4)), mirrored half the time and, with
``turn``, turned by a random multiple of 90 degrees (so a tall bottle also appears lying, a wide wall
standing: shapes no class has, but with highlight and shadow on the wrong sides), placed where the
whole box lies inside the sonar fan (pixels > 0) and off the frame's own boxes (IoU <= 0.1), and
blended by the maximum of the two intensities under the mask (a sonar return adds to what is there;
the background's speckle stays). Each pasted object's box is the
bounding box of its pasted mask. Nothing is pasted into validation frames.

Shadows (issue 16: pasted objects without one look like nothing a sonar sees): the range axis runs up
these fan images (the apex lies below the bottom edge), so an object's acoustic shadow is the band above
it. With ``shadow`` :func:`object_bank` measures it for every object (:func:`measured_shadow`: the median
of the band above the box, as tall as the box, over the median beside that band), and :func:`paste`
darkens the band above each pasted object's columns by that factor before the object is blended in.
:func:`synthetic_cutout` makes generic objects instead (``synthetic``: the share of pasted objects that
are made, not cut): a speckled ellipse or bar of random size, aspect and angle (the returns of
runtime/synth.py's objects, turned), 1.5-3.5 times as bright as the background it lands on, with a
shadow 0.5-2 times its height, darkened to 0.3-0.7 - shapes and sizes no class need have, with the
physics every object shares. Made objects in both stages are what lifted the classes never seen
(docs/RESULTS.md, section 10b); cut-out ones, turned or not, did not (section 10a). ``--paste-shapes``
adds rings, beads and upright objects (whose box takes in their shadow), made after seeing which
withheld classes failed, and blobs: no shape in particular (a random outline, uneven returns, gaps),
what any object may look like (section 10b).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..runtime.boxes import box_iou
from ..runtime.errors import ConfigError
from ..runtime.png import read_png
from .data import CLASSES, read_boxes, read_split, resolve_root

MIN_SIDE = 6  # pasted objects smaller than this (pixels, either side) are skipped
MAX_TRIES = 20  # placements tried per object before it is skipped
LOG_SCALE = 0.4
SHAPES = ("ellipse", "bar", "ring", "beads", "upright", "blob")  # what synthetic_cutout can make
BASIC_SHAPES = ("ellipse", "bar")  # the shapes of section 10b (the default)


@dataclass(frozen=True)
class Cutout:
    pixels: np.ndarray  # (h, w) uint8, the object's box
    mask: np.ndarray  # (h, w) bool, the object's pixels
    shadow: float = 1.0  # factor on the band above the pasted object (its acoustic shadow); 1: none
    shadow_len: float = 0.0  # that band's height, in object heights
    relative: bool = False  # pixels are multiples of the median of the fan pixels they are pasted on
    boxed_shadow: bool = False  # the pasted object's box takes in its shadow (an upright object)


def _dilate(m: np.ndarray) -> np.ndarray:
    out = m.copy()
    out[1:] |= m[:-1]
    out[:-1] |= m[1:]
    out[:, 1:] |= m[:, :-1]
    out[:, :-1] |= m[:, 1:]
    return out


def measured_shadow(image: np.ndarray, box) -> float:
    """The darkening of the band above ``box`` (xyxy, as tall as the box) in ``image``: its median over
    the median of the strips either side of it (each half the box wide), fan pixels (> 0) only, in
    [0.05, 1]; 1.0 where the band or the strips are outside the fan."""
    x1, y1, x2, y2 = (int(round(float(v))) for v in box)
    h, w = y2 - y1, x2 - x1
    a = max(y1 - h, 0)
    band = image[a:y1, x1:x2]
    side = np.concatenate(
        [image[a:y1, max(x1 - w // 2, 0) : x1].ravel(), image[a:y1, x2 : x2 + w // 2].ravel()]
    )
    band, side = band[band > 0], side[side > 0]
    if band.size < 4 or side.size < 4 or np.median(side) <= 0:
        return 1.0
    return float(np.clip(np.median(band) / np.median(side), 0.05, 1.0))


def object_bank(
    data, split: str, exclude_classes: tuple[str, ...] = (), shadow: bool = False
) -> list[Cutout]:
    """Every object of ``split`` (a split name or list file) whose class is not excluded and whose
    mask has pixels in its box. Frames holding an excluded class contribute nothing. With ``shadow``
    each carries its measured shadow (:func:`measured_shadow`, one object height long)."""
    root = resolve_root(data)
    drop = set(exclude_classes)
    bank = []
    for name in read_split(root, split):
        boxes, labels = read_boxes(root / "boxes" / f"{name}.xml")
        if drop & set(labels):
            continue
        image = read_png(root / "images" / f"{name}.png")
        mask = read_png(root / "masks" / f"{name}.png")
        for (x1, y1, x2, y2), lab in zip(boxes, labels):
            a, b = int(np.floor(y1)), int(np.ceil(y2))
            c, d = int(np.floor(x1)), int(np.ceil(x2))
            m = mask[a:b, c:d] == CLASSES.index(lab) + 1
            if m.sum() >= MIN_SIDE * 2 and min(m.shape) >= MIN_SIDE:
                f = measured_shadow(image, (x1, y1, x2, y2)) if shadow else 1.0
                bank.append(
                    Cutout(np.ascontiguousarray(image[a:b, c:d]), _dilate(m), f, 1.0 if shadow else 0.0)
                )
    return bank


def check_paste(count: int, synthetic: float, shapes: tuple[str, ...] = BASIC_SHAPES) -> None:
    """ConfigError unless ``count`` (objects pasted per frame) >= 0, ``synthetic`` (the share made) is
    0..1 and ``shapes`` names made shapes (:func:`check_shapes`)."""
    if count < 0 or not 0.0 <= synthetic <= 1.0:
        raise ConfigError(f"--paste {count} --paste-synthetic {synthetic}: a count >= 0 and a share, 0 to 1")
    check_shapes(shapes)


def paste_bank(
    data,
    split: str,
    count: int,
    synthetic: float,
    exclude_classes: tuple[str, ...] = (),
    shadow: bool = False,
    shapes: tuple[str, ...] = BASIC_SHAPES,
) -> list[Cutout]:
    """The cut-out objects :func:`paste` draws from for ``count`` objects a frame, ``synthetic`` of them
    made (of ``shapes``): empty when nothing is pasted or every object is made (no frame is read then);
    the settings checked by :func:`check_paste`."""
    check_paste(count, synthetic, shapes)
    if count == 0 or synthetic >= 1.0:
        return []
    return object_bank(data, split, exclude_classes, shadow)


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


def add_made_arguments(p, synthetic: float, shapes: tuple[str, ...], where: str = "") -> None:
    """``--paste-synthetic`` and ``--paste-shapes`` on parser ``p`` (defaults ``synthetic``, ``shapes``;
    ``where``: e.g. "both stages: " before their help)."""
    p.add_argument(
        "--paste-synthetic",
        type=float,
        default=synthetic,
        help=f"{where}share (0-1) of pasted objects made as generic shapes with a shadow, not cut out",
    )
    p.add_argument(
        "--paste-shapes",
        type=shapes_arg,
        default=shapes,
        metavar="LIST",
        help=f"{where}shapes made, comma-separated, of {','.join(SHAPES)} (default {','.join(BASIC_SHAPES)})",
    )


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


def _cast_shadow(img: np.ndarray, m: np.ndarray, y: int, x: int, factor: float, length: float) -> None:
    """Darken, in place, the ``length`` object heights above each column of mask ``m`` placed at (y, x)."""
    if factor >= 1.0 or length <= 0:
        return
    n = int(round(length * m.shape[0]))
    for c in np.nonzero(m.any(axis=0))[0]:
        top = y + int(np.argmax(m[:, c]))
        img[max(top - n, 0) : top, x + c] *= np.float32(factor)


def _resize(a: np.ndarray, h: int, w: int) -> np.ndarray:
    """Nearest-neighbour resize of a 2-D array to (h, w)."""
    ys = np.minimum((np.arange(h) + 0.5) * a.shape[0] / h, a.shape[0] - 1).astype(int)
    xs = np.minimum((np.arange(w) + 0.5) * a.shape[1] / w, a.shape[1] - 1).astype(int)
    return a[ys][:, xs]


def paste(
    image: np.ndarray,
    boxes: np.ndarray,
    bank: list[Cutout],
    count: int,
    rng,
    turn: bool = False,
    synthetic: float = 0.0,
    shapes: tuple[str, ...] = BASIC_SHAPES,
):
    """``image`` (H, W) float32 and ``boxes`` (N, 4) with 0..``count`` objects pasted (module docstring),
    each made by :func:`synthetic_cutout` (of ``shapes``) with probability ``synthetic``, else one of
    ``bank``; returns new arrays, the inputs are not changed."""
    n = int(rng.integers(0, count + 1)) if (bank or synthetic > 0) and count > 0 else 0
    if n == 0:
        return image, boxes
    img, out = image.copy(), [boxes]
    fan = image > 0
    hh, ww = image.shape
    for _ in range(n):
        made = not bank or rng.random() < synthetic
        cut = synthetic_cutout(rng, shapes) if made else bank[int(rng.integers(len(bank)))]
        pix, m = cut.pixels, cut.mask
        if turn:
            k = int(rng.integers(4))
            pix, m = np.rot90(pix, k), np.rot90(m, k)
        if rng.random() < 0.5:
            pix, m = pix[:, ::-1], m[:, ::-1]
        s = float(np.exp(rng.uniform(-LOG_SCALE, LOG_SCALE)))
        h, w = max(int(round(pix.shape[0] * s)), 1), max(int(round(pix.shape[1] * s)), 1)
        if min(h, w) < MIN_SIDE or h >= hh or w >= ww:
            continue
        pix, m = _resize(pix, h, w).astype(np.float32), _resize(m, h, w)
        have = np.concatenate(out)
        up = int(round(cut.shadow_len * h)) if cut.boxed_shadow else 0  # box rows above the object
        if h + up >= hh:
            continue
        for _ in range(MAX_TRIES):
            y, x = int(rng.integers(up, hh - h + 1)), int(rng.integers(0, ww - w + 1))
            t = y - up
            corners = fan[t, x] and fan[t, x + w - 1] and fan[y + h - 1, x] and fan[y + h - 1, x + w - 1]
            box = np.array([[x, t, x + w, y + h]], np.float32)
            if corners and (len(have) == 0 or box_iou(box, have).max() <= 0.1):
                region = img[y : y + h, x : x + w]
                if cut.relative:
                    pix = np.clip(pix * np.float32(np.median(region[region > 0])), 0, 255)
                _cast_shadow(img, m, y, x, cut.shadow, cut.shadow_len)
                region[m] = np.maximum(region[m], pix[m])
                ys, xs = np.nonzero(m)
                top = y + ys.min() - up  # an upright object's box takes in its shadow
                out.append(np.array([[x + xs.min(), top, x + xs.max() + 1, y + ys.max() + 1]], np.float32))
                break
    return img, np.concatenate(out).astype(np.float32)
