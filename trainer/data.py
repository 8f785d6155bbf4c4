"""Read the watertank layout: ``images/NAME.png``, ``boxes/NAME.xml`` (x, y, w, h), ``splits/*.txt``.

Boxes come back in the product's convention: float32 ``(N, 4)`` xyxy pixels (see runtime/boxes.py).
The data root comes from a flag, else ``$SONAR_DATA``, else ``../shared/data/watertank`` beside the
project; nothing here is ever copied into the project.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..runtime.errors import ConfigError, ImageError
from ..runtime.listfile import read_stems
from ..runtime.png import read_png
from ..runtime.synth import synth_frame
from .errors import DataError

CLASSES = (
    "Bottle",
    "Can",
    "Chain",
    "Drink-carton",
    "Hook",
    "Propeller",
    "Shampoo-bottle",
    "Standing-bottle",
    "Tire",
    "Valve",
    "Wall",
)
ENV_VAR = "SONAR_DATA"


@dataclass(frozen=True)
class Sample:
    name: str
    image: np.ndarray  # (H, W) uint8
    boxes: np.ndarray  # (N, 4) float32 xyxy
    labels: tuple[str, ...]


def default_root() -> Path | None:
    """``$SONAR_DATA``, else the first existing ``../shared/data/watertank`` (project-relative, then cwd)."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    for base in (Path(__file__).resolve().parents[1], Path.cwd()):
        cand = base.parent / "shared" / "data" / "watertank"
        if cand.is_dir():
            return cand
    return None


def resolve_root(path: str | os.PathLike | None) -> Path:
    root = Path(path) if path else default_root()
    if root is None:
        raise DataError(f"no data folder: pass --data DIR or set {ENV_VAR}")
    if not (root / "images").is_dir() or not (root / "boxes").is_dir():
        raise DataError(f"{root}: not a data folder (needs images/ and boxes/)")
    return root


def read_split(root: Path, split: str) -> list[str]:
    """Names listed in ``splits/<split>.txt`` (or a path to any list file), read as every tool reads a
    list file (runtime/listfile.py: one name a line, ``#`` comments and blank lines skipped)."""
    path = Path(split)
    if not path.is_file():
        path = root / "splits" / f"{split}.txt"
    try:
        return read_stems(path)
    except ConfigError as exc:
        raise DataError(str(exc)) from None


def read_boxes(path: Path) -> tuple[np.ndarray, tuple[str, ...]]:
    """Parse one box file; every malformed entry raises DataError naming the file."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise DataError(f"{path}: cannot parse box file ({exc})") from None
    boxes, labels = [], []
    for k, obj in enumerate(root.findall("object")):
        name = (obj.findtext("name") or "").strip()
        bb = obj.find("bndbox")
        if not name or bb is None:
            raise DataError(f"{path}: object {k} has no name or no bndbox")
        try:
            x, y, w, h = (float(bb.findtext(t)) for t in ("x", "y", "w", "h"))
        except (TypeError, ValueError):
            raise DataError(f"{path}: object {k} ({name}) needs numeric x, y, w, h") from None
        if w <= 0 or h <= 0 or not np.isfinite([x, y, w, h]).all():
            raise DataError(f"{path}: object {k} ({name}) has a non-positive or non-finite size")
        boxes.append((x, y, x + w, y + h))
        labels.append(name)
    return np.asarray(boxes, np.float32).reshape(-1, 4), tuple(labels)


def read_data_png(path: Path, what: str) -> np.ndarray:
    """One PNG of the data folder (``what`` names it in the error: image, mask); DataError if missing or bad."""
    if not path.is_file():
        raise DataError(f"{path}: {what} missing")
    try:
        return read_png(path)
    except ImageError as exc:
        raise DataError(str(exc)) from None


def load_sample(root: Path, name: str) -> Sample:
    image = read_data_png(root / "images" / f"{name}.png", "image")
    if image.dtype != np.uint8:
        image = (image >> 8).astype(np.uint8)
    boxes, labels = read_boxes(root / "boxes" / f"{name}.xml")
    return Sample(name=name, image=image, boxes=boxes, labels=labels)


def load_split(root: Path, split: str, progress: bool = False) -> list[Sample]:
    names = read_split(root, split)
    if progress:
        from tqdm import tqdm

        names = tqdm(names, desc=f"read {split}", leave=False, disable=None)
    return [load_sample(root, n) for n in names]


Frames = list[tuple[np.ndarray, np.ndarray]]  # (image (H, W) uint8, boxes (N, 4) float32 xyxy) per frame


def training_frames(
    data: str | os.PathLike | None,
    train_split: str,
    val_split: str,
    synthetic: int = 0,
    seed: int = 0,
    max_frames: int = 0,
    exclude_classes: tuple[str, ...] = (),
) -> tuple[Frames, Frames, dict]:
    """Training and validation frames as lists of (image, boxes), and a description of the data.

    ``synthetic`` > 0: that many synthetic frames (seeded by ``seed``; val: a quarter as many, at least
    2) instead of the data folder. ``max_frames`` > 0 keeps the first N training frames; boxes of
    ``exclude_classes`` are removed from the training frames."""
    if synthetic > 0:
        tr = [synth_frame(seed * 100_003 + i) for i in range(synthetic)]
        va = [synth_frame(10**9 + seed * 100_003 + i) for i in range(max(synthetic // 4, 2))]
        desc = {"source": "synthetic", "train_frames": len(tr), "val_frames": len(va)}
        return [(f.image, f.boxes) for f in tr], [(f.image, f.boxes) for f in va], desc
    root = resolve_root(data)
    train = load_split(root, train_split, progress=True)
    if max_frames:
        train = train[:max_frames]
    val = load_split(root, val_split, progress=True)
    drop = set(exclude_classes)
    tr = []
    for s in train:
        keep = np.array([lab not in drop for lab in s.labels], bool)
        tr.append((s.image, s.boxes[keep] if keep.size else s.boxes))
    desc = {
        "source": "watertank",
        "root": root.name,
        "train_split": train_split,
        "val_split": val_split,
        "train_frames": len(tr),
        "train_boxes": int(sum(b.shape[0] for _, b in tr)),
        "val_frames": len(val),
        "excluded_classes": sorted(drop),
    }
    return tr, [(s.image, s.boxes) for s in val], desc
