"""``sonar-leave-out``: the leave-classes-out protocol (how well the product finds classes it never saw).

Folds (trainer/eval/folds.py): three groups of object classes that together withhold every object class
once (Wall never), chosen so the reduced training sets stay large; ``--plan`` prints them and reruns the
search. Per fold two models are trained from scratch, both stages, by the recipe of
trainer/eval/leaveout_config.py (the first stage's of step 1 of runtime/models/MODEL_CARD.md; the
bundled ``fast`` itself is warm-started from a model that saw every class, so it cannot stand for a
fold). The command runs the steps in-process (their ``parse_args`` and ``train`` / ``train_rescorer`` /
``run``); each fold's card lists them as command lines. The two models of a fold:

- the fold's *model*: every frame of the training split that contains a withheld class is removed (the
  objects are not merely unlabelled: the model never sees them);
- its *reference*: the same recipe on as many frames, drawn at random (seeded) from the whole training
  split, so it does see the withheld classes. The gap between the two then measures classes, not frame
  count.

Model selection never on val: of each model's frames the last ``--hold`` (100) are the validation
split, the rest train. The first stage's last epoch is kept (``last.pt``; should early stopping end a
run sooner, the epoch it stopped at), and the rescorer with the best validation loss (``best.pt``).

Scoring (trainer/eval/leaveout_report.py) on ``--val-split`` (splits/val.txt): Engine.propose with each
model's own settings at top-k 300, recall @10/@50/@100/@300 at IoU 0.5 and 0.7 by trainer/eval/metrics.py
for the withheld classes' boxes, the other classes' boxes and per class, under the model and the
reference. Everything goes to ``--out`` (runs/leaveout): ``fold-N/`` with the work folders, the exported
``model.onnx`` and ``reference.onnx`` (each with its ``.rescore.onnx``), ``fold.json``, ``ranks.csv`` and
a card (``README.md``); then ``leaveout.csv``, ``per_class.csv``, ``leaveout.md`` and ``leaveout.png``
over every scored fold. A fold whose models exist is not retrained (``--force`` retrains; an
interrupted first stage resumes from its ``last.pt``). ``--publish [DIR]`` copies each fold's models,
``fold.json`` and card to ``DIR/fold-N/`` (default ``models/leave-out``, at the repo root when run from
there; not installed with the package). Folds may run at once in separate processes (``--fold N``
each, one core each, the same ``--out``): each writes only its own folder, and the summary files are
rewritten atomically from every fold scored so far.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import sys
from pathlib import Path

from tqdm import tqdm

from ...export import cli as export_cli
from ...export.errors import ExportError
from ...runtime.engine import Engine
from ...runtime.errors import ConfigError, SonarRuntimeError
from .. import rescore_train as rescore_trainer
from .. import train as first_trainer
from ..copypaste import current_settings
from ..data import load_split, resolve_root
from ..errors import CheckpointError, DataError
from . import leaveout_report as report
from .folds import FOLDS, check_folds, frame_classes, plan_report, reference_names
from .folds import remaining as remaining_frames
from .leaveout_config import (
    FINAL_EXPORT,
    FIRST_STAGE,
    KINDS,
    PUBLISHED,
    RESCORER,
    RESCORER_RECIPES,
    STAGE1_EXPORT,
    LeaveOutConfig,
    fold_settings,
    leaveout_command,
    parse_args,
)


def _write_list(path: Path, names: list[str]) -> None:
    report.write_atomic(path, "".join(f"{n}\n" for n in names))


def fold_frames(frames, k: int, cfg: LeaveOutConfig) -> dict[str, list[str]]:
    """The frames each model of fold ``k`` (1-based) trains on (hold-out included, last)."""
    reduced = remaining_frames(frames, FOLDS[k - 1])
    if len(reduced) <= cfg.hold:
        raise ConfigError(f"fold {k}: {len(reduced)} training frames left, not more than --hold {cfg.hold}")
    return {
        "model": reduced,
        "reference": reference_names([n for n, _ in frames], len(reduced), [cfg.seed, k]),
    }


def model_steps(fd: Path, kind: str, k: int, cfg: LeaveOutConfig) -> list[tuple[str, list[str]]]:
    """The four commands that make ``fd/<kind>.onnx``: train, export, train the rescorer, export both."""
    wd, mid = fd / kind, f"leaveout-f{k}" + ("-ref" if kind == "reference" else "")
    lists = ["--train-split", str(wd / "train.txt"), "--val-split", str(wd / "hold.txt")]
    common = [*(["--data", cfg.data] if cfg.data else []), *lists, "--threads", str(cfg.threads)]
    last, stage1, rs = str(wd / "stage1" / "last.pt"), str(wd / "stage1.onnx"), wd / "rescore"
    both = ["--paste", str(cfg.paste)] if cfg.paste else []
    if cfg.train_seed:  # flags of both stages
        both += ["--seed", str(cfg.train_seed)]
    first = [
        *FIRST_STAGE,
        *both,
        *common,
        "--epochs",
        str(cfg.epochs),
        "--out",
        str(wd / "stage1"),
        "--model-id",
        mid,
    ]
    second = [
        *RESCORER_RECIPES[cfg.rescorer_recipe],
        *RESCORER,
        *both,
        *([] if cfg.size_cue else ["--no-size-cue"]),
        "--epochs",
        str(cfg.rescore_epochs),
        "--out",
        str(rs),
        "--model-id",
        f"{mid}-rescore",
    ]
    return [
        ("sonar-train", first),
        ("export-onnx", [last, "-o", stage1, *STAGE1_EXPORT]),
        ("sonar-train-rescore", ["--model", stage1, *common, *second]),
        (
            "export-onnx",
            [last, "-o", str(fd / f"{kind}.onnx"), "--rescorer", str(rs / "best.pt"), *FINAL_EXPORT],
        ),
    ]


def _run_step(prog: str, argv: list[str]) -> None:
    if prog == "sonar-train":
        first_trainer.train(first_trainer.parse_args([*argv, "--resume"]))
    elif prog == "sonar-train-rescore":
        rescore_trainer.train_rescorer(rescore_trainer.parse_args(argv))
    else:
        export_cli.run(export_cli.parse_args(argv))


def train_model(fd: Path, kind: str, names: list[str], k: int, cfg: LeaveOutConfig) -> None:
    """Train and export one model of a fold. A step whose output exists is skipped; an interrupted
    first stage resumes from its last.pt."""
    wd = fd / kind
    wd.mkdir(parents=True, exist_ok=True)
    _write_list(wd / "train.txt", names[: -cfg.hold])
    _write_list(wd / "hold.txt", names[-cfg.hold :])
    # The first stage is done once it is exported; the rescorer once its history is written.
    done = [wd / "stage1.onnx", wd / "stage1.onnx", wd / "rescore" / "history.json", fd / f"{kind}.onnx"]
    for (prog, argv), marker in zip(model_steps(fd, kind, k, cfg), done):
        if marker.is_file():
            continue
        tqdm.write(f"fold {k} {kind}: {prog} {shlex.join(argv)}", file=sys.stderr)
        _run_step(prog, argv)


def run_fold(frames, k: int, cfg: LeaveOutConfig) -> bool:
    """Train fold ``k`` unless its models exist (``force``: from scratch); True if it trained."""
    fd = Path(cfg.out) / f"fold-{k}"
    made = fd / "run.json"
    settings = fold_settings(k, cfg)
    if cfg.force and fd.is_dir():
        shutil.rmtree(fd)  # nothing of an earlier run is reused
    if made.is_file():
        old = current_settings(_read_json(made).get("settings") or {}, made)
        if old != settings:
            raise ConfigError(f"{made}: made with other settings ({old}); pass --force to retrain")
        if all((fd / f).is_file() for f in PUBLISHED):
            return False
    fd.mkdir(parents=True, exist_ok=True)
    sets = fold_frames(frames, k, cfg)
    info = {"settings": settings, "frames": len(sets["model"]), "removed": len(frames) - len(sets["model"])}
    report.write_atomic(made, json.dumps(info, indent=1) + "\n")
    commands = [leaveout_command(k, cfg)]
    for kind in KINDS:
        train_model(fd, kind, sets[kind], k, cfg)
        commands += [f"{prog} {shlex.join(argv)}" for prog, argv in model_steps(fd, kind, k, cfg)]
    info["commands"] = commands
    report.write_atomic(made, json.dumps(info, indent=1) + "\n")
    fold = {"withheld": list(FOLDS[k - 1]), "model": "model.onnx", "reference": "reference.onnx"}
    report.write_atomic(fd / "fold.json", json.dumps(fold, indent=1) + "\n")
    return True


def _read_json(path: Path) -> dict:
    try:
        out = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: cannot read fold file ({exc})") from None
    if not isinstance(out, dict):
        raise DataError(f"{path}: not a fold file (no JSON object)")
    return out


def read_fold(fd: Path) -> tuple[dict, dict]:
    """A fold folder's fold.json and run.json (DataError naming the file if missing or malformed)."""
    fold, info = _read_json(fd / "fold.json"), _read_json(fd / "run.json")
    for path, d, keys in (
        (fd / "fold.json", fold, ("withheld", "model", "reference")),
        (fd / "run.json", info, ("settings", "frames", "removed")),
    ):
        if any(k not in d for k in keys):
            raise DataError(f"{path}: not a fold file (needs {', '.join(keys)})")
    return fold, {**info, "settings": current_settings(info["settings"], fd / "run.json")}


def score_fold(fd: Path, samples, threads: int) -> None:
    """Rank the val boxes under the fold's model and reference (ranks.csv)."""
    fold, _ = read_fold(fd)
    ranks = [report.rank_boxes(Engine(fd / fold[kind], threads=threads), samples) for kind in KINDS]
    report.write_ranks(fd / "ranks.csv", report.fold_ranks(samples, *ranks))


def fold_result(fd: Path, k: int) -> dict:
    fold, info = read_fold(fd)
    r = report.read_ranks(fd / "ranks.csv")
    return {
        "fold": k,
        "withheld": tuple(fold["withheld"]),
        "frames": info["frames"],
        "groups": report.group_recall(r, fold["withheld"]),
        "classes": report.class_recall(r),
    }


def write_card(fd: Path, result: dict | None, k: int, cfg: LeaveOutConfig) -> None:
    fold, info = read_fold(fd)
    base = result or {"fold": k, "withheld": tuple(fold["withheld"]), "frames": info["frames"]}
    meta = {**info, **fold, "hold": info["settings"]["hold"], "seed": info["settings"]["seed"]}
    meta["model_id"], meta["reference_id"] = (Engine(fd / fold[kind]).model_id for kind in KINDS)
    report.write_atomic(fd / "README.md", report.card(base, meta, info.get("commands", [])))


def publish(fd: Path, dest: Path) -> None:
    """Copy a fold's models, fold.json and card to ``dest`` (each file atomically)."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in (*PUBLISHED, "README.md"):
        tmp = dest / f"{name}.{os.getpid()}.tmp"
        shutil.copyfile(fd / name, tmp)
        tmp.replace(dest / name)


def run(cfg: LeaveOutConfig) -> str:
    check_folds(FOLDS)
    root = resolve_root(cfg.data)
    if cfg.plan:
        return plan_report(root, cfg.train_split, cfg.val_split)
    out = Path(cfg.out)
    frames = frame_classes(root, cfg.train_split)
    selected = cfg.folds or tuple(range(1, len(FOLDS) + 1))
    samples = None
    for k in tqdm(selected, desc="folds", disable=None):
        fd = out / f"fold-{k}"
        trained = False if cfg.score_only else run_fold(frames, k, cfg)
        if trained or cfg.score_only or cfg.force or not (fd / "ranks.csv").is_file():
            if samples is None:
                samples = load_split(root, cfg.val_split, progress=True)
            score_fold(fd, samples, cfg.threads)
        write_card(fd, fold_result(fd, k), k, cfg)
    results = [
        fold_result(out / f"fold-{k}", k)
        for k in range(1, len(FOLDS) + 1)
        if (out / f"fold-{k}" / "ranks.csv").is_file()
    ]
    report.write_atomic(out / "leaveout.csv", report.summary_csv(results))
    report.write_atomic(out / "per_class.csv", report.class_csv(results))
    table = report.markdown(results)
    report.write_atomic(out / "leaveout.md", table)
    report.plot(results, out / "leaveout.png")
    if cfg.publish:
        for k in selected:
            publish(out / f"fold-{k}", Path(cfg.publish) / f"fold-{k}")
    return table


def main(argv=None) -> int:
    try:
        cfg = parse_args(argv)
        print(run(cfg))
    except (DataError, CheckpointError, ExportError, SonarRuntimeError, OSError) as exc:
        print(f"sonar-leave-out: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
