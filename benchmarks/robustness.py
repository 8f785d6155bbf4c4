"""Recall of val frames under other sonars and settings: each change of runtime/perturb.py at several
strengths, applied to the frame and its boxes, for several models in one run.

    python benchmarks/robustness.py [--model fast --model models/previous/fast-hard-v2/fast.onnx]
        [--frames 40] [--change scale=0.5,2 --change range] [--fan-only] [--out robustness/]
        [--data DIR | --synthetic]

For each model (a file or a bundled name; default ``fast``), change and strength: recall @10 / @50 / @100
of the changed boxes at IoU 0.5 (trainer/eval/metrics.py, pooled over the frames' boxes, as sonar-eval),
and the share of the best 10 and 50 proposals whose centre lies outside the changed frame's valid
region (its fan). Each model runs at its own defaults (export-onnx --default-*), the frames of one change and strength
in order as one sonar's intensity stream (runtime/normalize.py; a model normalising by its stream's
last frames sees a setting held over the stream, as at sea); ``--fan-only`` adds
each model again with ``fan_only`` forced on (rows ``MODEL+fan-only``). The change ``range`` has two
strengths: ``down`` (the frame flipped, given to the engine as it is) and ``flip-back`` (the same frame
with ``range_down=True``: what the engine does when a frame's geometry puts its apex at the top).
Writes ``robustness.csv`` (one row per model, change and strength) and ``robustness.png`` (recall @10
and @50 against strength, one panel per change; matplotlib, the ``eval`` extra) under ``--out``, and
prints the table and, per model, where issue 30's goal (@10 >= 0.90 and @50 >= 0.95 at offsets of
+-10 dB, scales x0.5-x2, gamma 0.5-2, speckle up to 0.3, resolutions x0.5-x2, range drawn downward
with ``--range-down`` and apertures of 14-130 degrees) is met and where not. ``speckle_grain``
(speckle of relative std 0.3 whose factor is drawn per S x S pixel cell, as a sonar's resolution
cell spans several pixels) is reported, outside the goal, whose speckle has a factor a pixel. Frames: the first
``--frames`` of ``splits/val.txt`` (bench_data.py), or of ``--split`` (another split or a list file,
e.g. the training frames held out for choices).
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from bench_data import add_data_flags, data_root, samples, synthetic
from sonar_proposals.runtime import perturb
from sonar_proposals.runtime.argtypes import positive_int
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.errors import SonarRuntimeError
from sonar_proposals.runtime.valid import centres_inside, span_mask
from sonar_proposals.trainer.eval.metrics import first_hit, recall_at_k

KS = (10, 50, 100)
OUTSIDE_KS = (10, 50)
IOU = 0.5
# change -> (strengths, function(image, boxes, valid, strength) -> perturb.Changed); "none" is the frame as recorded
CHANGES: dict[str, tuple[tuple, Callable]] = {
    "none": ((0,), lambda i, b, v, s: perturb.Changed(i, b, v)),
    "offset_db": ((-20.0, -10.0, 10.0, 20.0), perturb.offset_db),
    "scale": ((0.25, 0.5, 2.0, 4.0), perturb.scale),
    "gamma": ((0.4, 0.5, 2.0, 2.5), perturb.gamma),
    "speckle": ((0.1, 0.3, 0.5), perturb.speckle),
    # speckle of relative std 0.3 (the goal's edge) whose factor is drawn per S x S pixel cell
    "speckle_grain": ((2.0, 3.0), lambda i, b, v, s, seed=0: perturb.speckle(i, b, v, 0.3, seed, int(s))),
    "resolution": ((0.5, 0.75, 1.5, 2.0), perturb.resolution),
    "range": (("down", "flip-back"), lambda i, b, v, s: perturb.range_down(i, b, v)),
    "aperture_deg": ((14.0, 20.0, 60.0, 130.0), perturb.aperture),
}
SEEDED = ("speckle", "speckle_grain")  # changes drawn at random: frame i's draw seeded by i
# issue 30's goal: @10 >= 0.90 and @50 >= 0.95 under each change within these strengths (range: the frame
# drawn downward and given with --range-down, as a frame's geometry gives it; "down" alone is reported)
GOAL = (0.90, 0.95)
GOAL_RANGE: dict[str, Callable[[object], bool]] = {
    "none": lambda s: True,
    "offset_db": lambda s: abs(float(s)) <= 10.0,
    "scale": lambda s: 0.5 <= float(s) <= 2.0,
    "gamma": lambda s: 0.5 <= float(s) <= 2.0,
    "speckle": lambda s: float(s) <= 0.3,
    "speckle_grain": lambda s: False,  # reported: the goal's speckle is a factor a pixel
    "resolution": lambda s: 0.5 <= float(s) <= 2.0,
    "range": lambda s: s == "flip-back",
    "aperture_deg": lambda s: 14.0 <= float(s) <= 130.0,
}
FIELDS = ["model", "change", "strength", "frames", "boxes", *(f"recall@{k}" for k in KS)]
FIELDS += [f"outside@{k}" for k in OUTSIDE_KS]


def parse_change(text: str) -> tuple[str, tuple]:
    name, _, values = text.partition("=")
    if name not in CHANGES:
        raise argparse.ArgumentTypeError(f"unknown change {name!r} (one of {', '.join(CHANGES)})")
    if not values:
        return name, CHANGES[name][0]
    if name == "range":
        got = tuple(values.split(","))
        if not set(got) <= {"down", "flip-back"}:
            raise argparse.ArgumentTypeError("range strengths are down and flip-back")
        return name, got
    try:
        got = tuple(float(v) for v in values.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: strengths must be numbers, comma-separated") from None
    if name == "speckle_grain" and not all(g >= 1 and g == int(g) for g in got):
        raise argparse.ArgumentTypeError(f"{text!r}: a speckle grain is a whole number of pixels >= 1")
    return name, got


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n", 1)[1],
    )
    ap.add_argument("--model", action="append", help="ONNX file or bundled name (repeat; default: fast)")
    ap.add_argument(
        "--frames", type=positive_int, default=249, help="first N frames (default: all 249 of val)"
    )
    ap.add_argument("--split", default="val", help="a split of the data folder or a list file (default: val)")
    ap.add_argument(
        "--change",
        action="append",
        type=parse_change,
        metavar="NAME[=S1,S2]",
        help=f"a change and its strengths (repeat; default: every one at its strengths): {', '.join(CHANGES)}",
    )
    ap.add_argument("--fan-only", action="store_true", help="also each model with fan_only forced on")
    ap.add_argument("--out", default="robustness", help="folder for robustness.csv and robustness.png")
    add_data_flags(ap)
    return ap.parse_args(argv)


def measure(engine: Engine, cfg, frames: list, change: str, strength) -> dict:
    """One model, change and strength over the frames: recall at KS and the share outside the fan."""
    fn = CHANGES[change][1]
    ranks, outside, n_frames = [], {k: [] for k in OUTSIDE_KS}, 0
    run_cfg = cfg if strength != "flip-back" else type(cfg)(**{**cfg.__dict__, "range_down": True})
    stream = engine.stream()  # the frames under one change and strength: one sonar's stream, in order
    for i, s in enumerate(frames):
        valid = span_mask(s.image)
        extra = {"seed": i} if change in SEEDED else {}
        c = fn(s.image, s.boxes, valid, strength, **extra)
        if len(c.boxes) == 0:
            continue
        n_frames += 1
        p = engine.propose(c.image, run_cfg, stream=stream)
        ranks.append(first_hit(c.boxes, p.boxes, IOU))
        inside = centres_inside(p.boxes, c.valid)
        for k in OUTSIDE_KS:
            outside[k].append(1.0 - inside[:k].mean() if len(inside) else 0.0)
    r = recall_at_k(np.concatenate(ranks), KS) if ranks else np.full(len(KS), np.nan)
    row = {"change": change, "strength": strength, "frames": n_frames, "boxes": sum(len(x) for x in ranks)}
    row.update({f"recall@{k}": float(v) for k, v in zip(KS, r)})
    row.update(
        {f"outside@{k}": float(np.mean(outside[k])) if outside[k] else float("nan") for k in OUTSIDE_KS}
    )
    return row


def plot(rows: list[dict], path: Path) -> bool:
    """The PNG: recall @10 / @50 against strength, one panel per change, each model's as-recorded
    recall @10 dotted; False (nothing written) when the rows hold no change but as recorded."""
    changes = [c for c in CHANGES if c != "none" and any(r["change"] == c for r in rows)]
    if not changes:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models = list(dict.fromkeys(r["model"] for r in rows))
    cols = min(4, max(1, len(changes)))
    nrows = max(1, -(-len(changes) // cols))
    fig, axes = plt.subplots(nrows, cols, figsize=(4 * cols, 3.2 * nrows), squeeze=False)
    for ax, change in zip(axes.flat, changes):
        for m in models:
            sel = [r for r in rows if r["model"] == m and r["change"] == change]
            xs = [str(r["strength"]) for r in sel]
            for k, style in ((10, "-o"), (50, "--s")):
                line = ax.plot(xs, [r[f"recall@{k}"] for r in sel], style, label=f"{m} @{k}")[0]
                for r in rows:
                    if r["model"] == m and r["change"] == "none" and k == 10:
                        ax.axhline(r["recall@10"], color=line.get_color(), linestyle=":", linewidth=1)
        ax.set_title(change)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(changes) :]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("recall (IoU 0.5) under other sonars and settings")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def goal_summary(rows: list[dict]) -> list[str]:
    """Per model, one line: in how many of its rows within :data:`GOAL_RANGE` the goal :data:`GOAL` is
    met, their mean recall @10 / @50, and the rows that miss it."""
    lines = []
    for model in dict.fromkeys(r["model"] for r in rows):
        mine = [r for r in rows if r["model"] == model and GOAL_RANGE[r["change"]](r["strength"])]
        if not mine:
            continue
        miss = [r for r in mine if not (r["recall@10"] >= GOAL[0] and r["recall@50"] >= GOAL[1])]
        mean10 = float(np.mean([r["recall@10"] for r in mine]))
        mean50 = float(np.mean([r["recall@50"] for r in mine]))
        missed = ", ".join(
            f"{r['change']} {r['strength']} ({r['recall@10']:.3f} / {r['recall@50']:.3f})" for r in miss
        )
        lines.append(
            f"{model}: goal (@10 >= {GOAL[0]:.2f}, @50 >= {GOAL[1]:.2f}) met in {len(mine) - len(miss)} of "
            f"{len(mine)} rows within its ranges, mean @10 / @50 {mean10:.3f} / {mean50:.3f}"
            + (f"; missed: {missed}" if miss else "")
        )
    return lines


def main(argv=None) -> int:
    args = parse_args(argv)
    root = data_root(args)
    frames = samples(root, args.split, args.frames) if root is not None else synthetic(args.frames)
    changes = dict(args.change) if args.change else {k: v[0] for k, v in CHANGES.items()}
    changes = {"none": (0,), **changes}
    try:
        engines = [(m, Engine(m, precision="fp32")) for m in (args.model or ["fast"])]
    except SonarRuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    runs = [(m, e, e.default_config()) for m, e in engines]
    if args.fan_only:
        runs += [(f"{m}+fan-only", e, e.default_config(fan_only=True)) for m, e in engines]
    print(f"{len(frames)} frames from {f'{args.split} of {root}' if root else 'synthetic'}; IoU {IOU}")
    rows = []
    header = f"{'model':<28} {'change':<13} {'strength':>9}  " + "  ".join(f"@{k:<4}" for k in KS)
    print(header + "  " + "  ".join(f"out@{k}" for k in OUTSIDE_KS))
    for change, strengths in changes.items():
        for strength in strengths:
            for label, engine, cfg in runs:
                row = {"model": label, **measure(engine, cfg, frames, change, strength)}
                rows.append(row)
                figs = "  ".join(f"{row[f'recall@{k}']:.3f}" for k in KS)
                outs = "  ".join(f"{row[f'outside@{k}']:.3f}" for k in OUTSIDE_KS)
                print(f"{label:<28} {change:<13} {strength!s:>9}  {figs}  {outs}", flush=True)
    for line in goal_summary(rows):
        print(line)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "robustness.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    if plot(rows, out / "robustness.png"):
        print(f"wrote {out / 'robustness.csv'} and {out / 'robustness.png'}")
    else:
        print(f"wrote {out / 'robustness.csv'} (no plot: no change but as recorded)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
