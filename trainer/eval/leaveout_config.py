"""``sonar-leave-out``'s configuration: the recipe it trains (the flags of each step),
:class:`LeaveOutConfig` (frozen, its fields exactly the command line's destinations), :func:`parse_args`
(the command line, 1:1), and the two ways a configuration is written down again: the command line that
makes a fold (:func:`leaveout_command`, on each fold's card) and the settings a fold's ``run.json``
records (:func:`fold_settings`, checked before a fold is reused). The protocol is trainer/eval/leaveout.py.

The defaults are the recipe of the published folds (models/leave-out/fold-N/, their cards list its
commands; tests/trainer/eval/test_leaveout_recipe.py checks them): the first stage of ``fast-hard-v2``
(step 1 of runtime/models/MODEL_CARD.md) from scratch, 0-2 made objects pasted into every training frame
of both stages, and the bundled ``fast``'s rescorer (8,16,16 channels, hidden 64, 8 jittered boxes,
no size cue)."""

from __future__ import annotations

import argparse
import shlex
from dataclasses import dataclass

from ...runtime.argtypes import int_at_least, positive_int
from ...runtime.errors import ConfigError
from ..copypaste import add_paste_arguments, check_paste
from .folds import FOLDS

DESCRIPTION = (
    "sonar-leave-out: the leave-classes-out protocol (how well the product finds classes it never saw)"
)
FIRST_STAGE = ("--arch", "fast", "--channels", "12,12,24,4", "--hidden", "16", "--input", "frames")
FIRST_STAGE += ("--patience", "6", "--hard-cells", "64")
STAGE1_EXPORT = ("--default-pre-nms", "20000", "--no-check")  # the same weights are checked at the end
RESCORER = ("--rerank", "100", "--pre-nms", "20000")
# The first stage's kernels while the rescorer learns its proposals, fixed: with a timed trial at load
# (--layout auto) the kernels, and so some proposals and the rescorer, depend on the machine's load;
# blocked is what the trial picked for the published folds' withheld models (retrained with it, their
# rescorers come out weight for weight; the references' were not retrained so).
RESCORER += ("--layout", "blocked")
# The rescorer's size (and jittered boxes) by recipe: the bundled fast's (runtime/models/MODEL_CARD.md,
# fast-rescore-s8pj8n), or fast-hard-v2's smaller one (the comparison the card gives).
RESCORER_RECIPES = {
    "fast": ("--channels", "8,16,16", "--hidden", "64", "--jitter", "8"),
    "fast-hard-v2": ("--channels", "8,12,12"),
}
FINAL_EXPORT = ("--default-rescore", "100", "--default-nms", "0.5", "--default-top-k", "100")
FINAL_EXPORT += ("--default-pre-nms", "20000")
EPOCHS, RESCORE_EPOCHS, HOLD = 16, 8, 100
KINDS = ("model", "reference")
PUBLISHED = ("model.onnx", "model.rescore.onnx", "reference.onnx", "reference.rescore.onnx", "fold.json")
PUBLISH_DIR = "models/leave-out"


@dataclass(frozen=True)
class LeaveOutConfig:
    data: str | None = None  # watertank folder (default: $SONAR_DATA or ../shared/data/watertank)
    train_split: str = "train"
    val_split: str = "val"
    plan: bool = False  # print the folds and their frame counts, rerun the search, and stop
    folds: tuple[int, ...] = ()  # 1-based; empty: every fold
    out: str = "runs/leaveout"
    epochs: int = EPOCHS
    rescore_epochs: int = RESCORE_EPOCHS
    hold: int = HOLD  # last N frames of each model's training frames: its validation split
    seed: int = 0  # draws the reference frames (with the fold number)
    threads: int = 1
    score_only: bool = False
    force: bool = False
    publish: str | None = None
    paste: int = 2  # both stages: 0..N made objects pasted into each training frame (trainer/copypaste.py)
    train_seed: int = 0  # both stages' --seed (weights, sampling, augmentation); --seed draws frames
    size_cue: bool = (
        False  # True: the rescorer with the box's size too (no sonar-train-rescore --no-size-cue)
    )
    rescorer_recipe: str = "fast"  # the rescorer's size: a key of RESCORER_RECIPES

    def __post_init__(self):
        check_paste(self.paste)
        if self.epochs < 1 or self.rescore_epochs < 1 or self.hold < 1 or self.threads < 1:
            raise ConfigError("--epochs, --rescore-epochs, --hold and --threads must be >= 1")
        bad = [k for k in self.folds if not 1 <= k <= len(FOLDS)]
        if bad:
            raise ConfigError(f"--fold {bad[0]}: folds are 1 to {len(FOLDS)}")
        if self.rescorer_recipe not in RESCORER_RECIPES:
            raise ConfigError(
                f"--rescorer-recipe {self.rescorer_recipe!r}: one of {', '.join(RESCORER_RECIPES)}"
            )


def parse_args(argv=None) -> LeaveOutConfig:
    p = argparse.ArgumentParser(prog="sonar-leave-out", description=DESCRIPTION)
    d = LeaveOutConfig()
    p.add_argument("--data", help="watertank data folder (default: $SONAR_DATA or ../shared/data/watertank)")
    p.add_argument("--train-split", default=d.train_split, help="split (or list file) the folds reduce")
    p.add_argument("--val-split", default=d.val_split, help="split (or list file) scored")
    p.add_argument("--plan", action="store_true", help="print the folds and their frame counts, then stop")
    p.add_argument(
        "--fold",
        dest="folds",
        metavar="N",
        type=int_at_least(1),
        action="append",
        default=[],
        help=f"run this fold (1-{len(FOLDS)}, repeatable; default: all)",
    )
    p.add_argument("--out", default=d.out, help="work and result folder")
    p.add_argument("--epochs", type=positive_int, default=d.epochs, help="first-stage epochs")
    p.add_argument("--rescore-epochs", type=positive_int, default=d.rescore_epochs, help="rescorer epochs")
    p.add_argument("--hold", type=positive_int, default=d.hold, help="held-out frames for model selection")
    p.add_argument("--seed", type=int, default=d.seed, help="seed of the reference frames")
    p.add_argument(
        "--train-seed",
        type=int,
        default=d.train_seed,
        help="seed of both stages' training (sonar-train / sonar-train-rescore --seed; default 0)",
    )
    p.add_argument("--threads", type=positive_int, default=d.threads)
    p.add_argument(
        "--size-cue",
        action=argparse.BooleanOptionalAction,
        default=d.size_cue,
        help="the rescorer with the box's log width and height, or (default) without "
        "(sonar-train-rescore --no-size-cue)",
    )
    p.add_argument(
        "--rescorer-recipe",
        choices=sorted(RESCORER_RECIPES),
        default=d.rescorer_recipe,
        help="the rescorer's size: the bundled fast's (default: 8,16,16, hidden 64, 8 jittered boxes) or "
        "fast-hard-v2's (8,12,12)",
    )
    add_paste_arguments(p, d.paste, "both stages: ")
    p.add_argument("--score-only", action="store_true", help="score existing fold models, train nothing")
    p.add_argument("--force", action="store_true", help="retrain and rescore folds whose outputs exist")
    p.add_argument(
        "--publish",
        nargs="?",
        const=PUBLISH_DIR,
        metavar="DIR",
        help=f"copy fold models to DIR/fold-N/ (default {PUBLISH_DIR})",
    )
    a = vars(p.parse_args(argv))
    a["folds"] = tuple(sorted(set(a["folds"])))
    return LeaveOutConfig(**a)


def leaveout_command(k: int, cfg: LeaveOutConfig) -> str:
    """The sonar-leave-out command line that trains fold ``k`` as ``cfg`` does."""
    d, argv = LeaveOutConfig(), ["--fold", str(k)]
    names = (
        "data",
        "train_split",
        "out",
        "epochs",
        "rescore_epochs",
        "hold",
        "seed",
        "train_seed",
        "threads",
        "paste",
    )
    for name in names:
        if getattr(cfg, name) != getattr(d, name):
            argv += ["--" + name.replace("_", "-"), str(getattr(cfg, name))]
    if cfg.size_cue != d.size_cue:
        argv += ["--size-cue" if cfg.size_cue else "--no-size-cue"]
    if cfg.rescorer_recipe != d.rescorer_recipe:
        argv += ["--rescorer-recipe", cfg.rescorer_recipe]
    return "sonar-leave-out " + shlex.join(argv) + "  # runs these:"


SETTINGS = ("train_split", "epochs", "rescore_epochs", "hold", "seed", "train_seed", "paste")
SETTINGS += ("size_cue", "rescorer_recipe")  # what makes a fold's models; the rest is where and how fast


def fold_settings(k: int, cfg: LeaveOutConfig) -> dict:
    """What a fold's run.json records of the recipe that made it: the withheld classes and SETTINGS."""
    return {"withheld": list(FOLDS[k - 1]), **{n: getattr(cfg, n) for n in SETTINGS}}
