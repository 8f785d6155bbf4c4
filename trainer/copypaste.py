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
:func:`~.made.synthetic_cutout` (trainer/made.py) makes generic objects instead (``synthetic``: the
share of pasted objects that are made, not cut): shapes no class need have, with the physics every
object shares. Made objects in both stages are what lifted the classes never seen (docs/RESULTS.md,
section 10b); cut-out ones, turned or not, did not (section 10a). ``edge`` places that share of the
pasted objects across the fan's edge instead: 30-90 % of the object inside the fan, only that part
blended in (no return outside the fan), its box the whole object's, as the frames' boxes of objects the
edge cuts are drawn (section 10b: the withheld boxes across the edge are where fold 1 loses its objects).
"""

from __future__ import annotations

import numpy as np

from ..runtime.boxes import box_iou
from ..runtime.errors import ConfigError
from ..runtime.png import read_png
from .data import CLASSES, read_boxes, read_split, resolve_root
from .made import BASIC_SHAPES, SHAPES, Cutout, check_shapes, shapes_arg, synthetic_cutout

MIN_SIDE = 6  # pasted objects smaller than this (pixels, either side) are skipped
MAX_TRIES = 20  # placements tried per object before it is skipped
LOG_SCALE = 0.4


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


def check_paste(
    count: int, synthetic: float, shapes: tuple[str, ...] = BASIC_SHAPES, edge: float = 0.0
) -> None:
    """ConfigError unless ``count`` (objects pasted per frame) >= 0, ``synthetic`` (the share made) and
    ``edge`` (the share placed across the fan's edge) are 0..1 and ``shapes`` names made shapes
    (:func:`check_shapes`)."""
    if count < 0 or not 0.0 <= synthetic <= 1.0:
        raise ConfigError(f"--paste {count} --paste-synthetic {synthetic}: a count >= 0 and a share, 0 to 1")
    if not 0.0 <= edge <= 1.0:
        raise ConfigError(f"--paste-edge {edge}: a share, 0 to 1")
    check_shapes(shapes)


def paste_bank(
    data,
    split: str,
    count: int,
    synthetic: float,
    exclude_classes: tuple[str, ...] = (),
    shadow: bool = False,
    shapes: tuple[str, ...] = BASIC_SHAPES,
    edge: float = 0.0,
) -> list[Cutout]:
    """The cut-out objects :func:`paste` draws from for ``count`` objects a frame, ``synthetic`` of them
    made (of ``shapes``), ``edge`` of them across the fan's edge: empty when nothing is pasted or every
    object is made (no frame is read then); the settings checked by :func:`check_paste`."""
    check_paste(count, synthetic, shapes, edge)
    if count == 0 or synthetic >= 1.0:
        return []
    return object_bank(data, split, exclude_classes, shadow)


def add_made_arguments(
    p, synthetic: float, shapes: tuple[str, ...], where: str = "", edge: float = 0.0
) -> None:
    """``--paste-synthetic``, ``--paste-shapes`` and ``--paste-edge`` on parser ``p`` (defaults
    ``synthetic``, ``shapes``, ``edge``; ``where``: e.g. "both stages: " before their help)."""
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
    p.add_argument(
        "--paste-edge",
        type=float,
        default=edge,
        help=f"{where}share (0-1) of pasted objects placed across the fan's edge, boxed whole",
    )


def _cast_shadow(img: np.ndarray, m: np.ndarray, y: int, x: int, factor: float, length: float) -> None:
    """Darken, in place, the ``length`` object heights above each column of mask ``m`` placed at (y, x)."""
    if factor >= 1.0 or length <= 0:
        return
    n = int(round(length * m.shape[0]))
    for c in np.nonzero(m.any(axis=0))[0]:
        top = y + int(np.argmax(m[:, c]))
        img[max(top - n, 0) : top, x + c] *= np.float32(factor)


EDGE_SEEN = (0.3, 0.9)  # share of an object placed across the fan's edge that lies inside it


def _across(fan: np.ndarray, m: np.ndarray) -> np.ndarray | None:
    """Where an object of mask ``m`` is seen when placed on the fan pixels ``fan`` (both (h, w) bool):
    ``m`` inside the fan, if that is 30-90 % of it, else None (no sonar return outside the fan; its box
    stays the whole object's, as the frames' boxes of objects cut by the fan's edge are drawn)."""
    seen = m & fan
    share = seen.sum() / max(int(m.sum()), 1)
    return seen if EDGE_SEEN[0] <= share <= EDGE_SEEN[1] else None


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
    edge: float = 0.0,
    fg: np.ndarray | None = None,
):
    """``image`` (H, W) float32 and ``boxes`` (N, 4) with 0..``count`` objects pasted (module docstring),
    each made by :func:`synthetic_cutout` (of ``shapes``) with probability ``synthetic``, else one of
    ``bank``; with probability ``edge`` an object is placed across the fan's edge (:func:`_across`);
    returns new arrays, the inputs are not changed; ``fg`` (H, W) bool, where given, is set in place
    where a pasted object is seen."""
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
        across = edge > 0 and rng.random() < edge  # no draw when never across: earlier runs reproduce
        for _ in range(MAX_TRIES):
            y, x = int(rng.integers(up, hh - h + 1)), int(rng.integers(0, ww - w + 1))
            t = y - up
            if across:  # the part of it inside the fan, or None
                seen = _across(fan[y : y + h, x : x + w], m)
            else:  # wholly inside: the box's four corners in the fan
                corners = fan[t, x] and fan[t, x + w - 1] and fan[y + h - 1, x] and fan[y + h - 1, x + w - 1]
                seen = m if corners else None
            box = np.array([[x, t, x + w, y + h]], np.float32)
            if seen is not None and (len(have) == 0 or box_iou(box, have).max() <= 0.1):
                region = img[y : y + h, x : x + w]
                if cut.relative:
                    pix = np.clip(pix * np.float32(np.median(region[region > 0])), 0, 255)
                _cast_shadow(img, m, y, x, cut.shadow, cut.shadow_len)  # outside the fan 0 stays 0
                region[seen] = np.maximum(region[seen], pix[seen])
                if fg is not None:
                    fg[y : y + h, x : x + w] |= seen
                ys, xs = np.nonzero(m)
                top = y + ys.min() - up  # an upright object's box takes in its shadow
                out.append(np.array([[x + xs.min(), top, x + xs.max() + 1, y + ys.max() + 1]], np.float32))
                break
    return img, np.concatenate(out).astype(np.float32)
