"""Leave-classes-out folds: which object classes each fold withholds, and the frames it trains on.

A fold withholds a group of object classes (Wall, the tank's wall, is never withheld: it is scene,
not an object). Its training set is the training split without every frame that contains a withheld
class, so the model never sees those objects, not even as unlabelled background. The folds together
withhold every object class exactly once.

The groups are chosen to keep the reduced training sets large: over every assignment of the object
classes to the groups, the one whose smallest reduced training set is largest (ties: the larger total,
then the first in class order). :func:`plan_folds` is that search (``sonar-leave-out --plan`` runs it
on the box files of the training split); its result on ``splits/train.txt`` is fixed as ``FOLDS`` so
results stay reproducible when the search or the data changes.

The reference of a fold sees every class but as many frames: a seeded random subset, of the reduced
set's size, of all training frames (:func:`reference_names`).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from ...runtime.errors import ConfigError
from ..data import CLASSES, read_boxes, read_split

NEVER_WITHHELD = ("Wall",)
OBJECT_CLASSES = tuple(c for c in CLASSES if c not in NEVER_WITHHELD)
# plan_folds(frame_classes(root, "train")) on splits/train.txt (996 frames): 592 / 590 / 611 frames left.
FOLDS: tuple[tuple[str, ...], ...] = (
    ("Bottle", "Tire"),
    ("Can", "Hook", "Propeller", "Valve"),
    ("Chain", "Drink-carton", "Shampoo-bottle", "Standing-bottle"),
)
MAX_ASSIGNMENTS = 2_000_000


def frame_classes(root: Path, split: str) -> list[tuple[str, frozenset[str]]]:
    """(name, classes present) for every frame of ``split``, from the box files alone."""
    return [(n, frozenset(read_boxes(root / "boxes" / f"{n}.xml")[1])) for n in read_split(root, split)]


def remaining(frames: list[tuple[str, frozenset[str]]], withheld) -> list[str]:
    """Names of the frames that contain none of the ``withheld`` classes, in their order."""
    drop = set(withheld)
    return [n for n, labels in frames if not labels & drop]


def reference_names(names: list[str], count: int, seed: int | list[int]) -> list[str]:
    """``count`` of ``names`` drawn at random (``seed``), without repeats, in their original order."""
    if not 0 <= count <= len(names):
        raise ConfigError(f"cannot draw {count} reference frames from {len(names)}")
    pick = np.random.default_rng(seed).choice(len(names), size=count, replace=False)
    return [names[i] for i in np.sort(pick)]


def plan_folds(
    frames: list[tuple[str, frozenset[str]]], classes: tuple[str, ...] = OBJECT_CLASSES, groups: int = 3
) -> tuple[tuple[str, ...], ...]:
    """The assignment of ``classes`` to ``groups`` non-empty folds that maximises the smallest number of
    frames left (ties: the largest total, then the first in class order). Exhaustive: groups**classes."""
    n = len(classes)
    if not 1 <= groups <= n:
        raise ConfigError(f"cannot split {n} classes into {groups} folds")
    if groups**n > MAX_ASSIGNMENTS:
        raise ConfigError(f"{groups} folds of {n} classes: {groups**n} assignments, too many to search")
    bit = {c: 1 << i for i, c in enumerate(classes)}
    masks = np.array([sum(bit.get(c, 0) for c in labels) for _, labels in frames], np.int64)
    uniq, weight = np.unique(masks, return_counts=True)  # (U,)
    assign = np.array(list(itertools.product(range(groups), repeat=n)), np.int64)  # (A, n)
    used = np.stack([(assign == g).any(1) for g in range(groups)], 1).all(1)
    assign = assign[used]
    gmask = np.stack([((assign == g) << np.arange(n)).sum(1) for g in range(groups)], 1)  # (A, G)
    left = ((gmask[:, :, None] & uniq[None, None, :]) == 0) @ weight  # (A, G) frames kept per fold
    worst, total = left.min(1), left.sum(1)
    best = np.flatnonzero((worst == worst.max()) & (total == total[worst == worst.max()].max()))
    plans = sorted(_canonical(assign[i], classes, groups) for i in best)
    return plans[0]


def _canonical(assign: np.ndarray, classes: tuple[str, ...], groups: int) -> tuple[tuple[str, ...], ...]:
    idx = [tuple(int(i) for i in np.flatnonzero(assign == g)) for g in range(groups)]
    return tuple(tuple(classes[i] for i in g) for g in sorted(idx))


def plan_table(frames: list[tuple[str, frozenset[str]]], folds, val_frames=None) -> str:
    """Markdown: per fold its classes, frames removed and left (and withheld val frames if given)."""
    head = "| fold | withheld | train frames removed | left |" + (
        " val frames with them |" if val_frames else ""
    )
    lines = [head, "|---" * (head.count("|") - 1) + "|"]
    for k, group in enumerate(folds, 1):
        left = len(remaining(frames, group))
        row = f"| {k} | {', '.join(group)} | {len(frames) - left} | {left} |"
        if val_frames:
            row += f" {len(val_frames) - len(remaining(val_frames, group))} |"
        lines.append(row)
    return "\n".join(lines)


def class_table(frames: list[tuple[str, frozenset[str]]], classes: tuple[str, ...] = OBJECT_CLASSES) -> str:
    """Markdown: per class the training frames that contain it, and the classes it shares frames with."""
    lines = ["| class | frames | shares frames with |", "|---|---|---|"]
    for c in classes:
        with_c = [labels for _, labels in frames if c in labels]
        others = sorted({o for labels in with_c for o in labels} - {c} - set(NEVER_WITHHELD))
        lines.append(f"| {c} | {len(with_c)} | {', '.join(others)} |")
    return "\n".join(lines)


def check_folds(folds) -> None:
    """Every object class withheld exactly once, Wall never (ConfigError otherwise)."""
    flat = [c for g in folds for c in g]
    if sorted(flat) != sorted(OBJECT_CLASSES) or any(not g for g in folds):
        raise ConfigError(f"folds must withhold each of {', '.join(OBJECT_CLASSES)} exactly once")


def plan_report(root: Path, train_split: str, val_split: str) -> str:
    """What ``sonar-leave-out --plan`` prints: classes per frame, FOLDS with their frame counts, and
    whether the search on these box files still gives FOLDS."""
    frames, val = frame_classes(root, train_split), frame_classes(root, val_split)
    best = plan_folds(frames, groups=len(FOLDS))
    return "\n\n".join(
        [
            f"{len(frames)} training frames ({train_split}); frames containing each object class:",
            class_table(frames),
            "The folds (FOLDS, fixed in trainer/eval/folds.py):",
            plan_table(frames, FOLDS, val),
            "The search now (largest smallest reduced set): "
            + ("the same folds." if best == FOLDS else "\n\n" + plan_table(frames, best, val)),
        ]
    )
