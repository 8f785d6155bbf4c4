"""``sonar-leave-out --publish`` with its defaults reproduces the published folds (models/leave-out/fold-N/):
the same fold.json, the card's own sonar-leave-out line parses to the defaults, and the steps it runs
are, word for word, the commands each card says made its models, but one: the recipe fixes the proposal
model's kernels while the rescorer learns (``--layout blocked``, trainer/eval/leaveout_config.py
RESCORER), where the cards' commands left them to a timed trial at load. Blocked is what that trial
picked for the folds' withheld models: retrained with it, their rescorers come out weight for weight
(the references' were not retrained so)."""

from __future__ import annotations

import dataclasses
import json
import shlex
from pathlib import Path

from sonar_proposals.trainer.eval.folds import FOLDS
from sonar_proposals.trainer.eval.leaveout import model_steps
from sonar_proposals.trainer.eval.leaveout_config import (
    KINDS,
    PUBLISH_DIR,
    fold_settings,
    leaveout_command,
    parse_args,
)
from sonar_proposals.trainer.eval.leaveout_report import _paste_words, _rescorer_words

REPO = Path(__file__).resolve().parents[3]
PUBLISHED = sorted((REPO / PUBLISH_DIR).glob("fold-*"))
RUNS = "  # runs these:"


def card_commands(fd: Path) -> list[str]:
    """The lines of the card's "Made with" block."""
    text = (fd / "README.md").read_text()
    block = text.split("Made with:", 1)[1].split("```bash\n", 1)[1].split("```", 1)[0]
    return block.splitlines()


def test_the_defaults_are_the_published_folds_recipe():
    assert [fd.name for fd in PUBLISHED] == [f"fold-{k}" for k in range(1, len(FOLDS) + 1)]
    for k, fd in enumerate(PUBLISHED, 1):
        first, *steps = card_commands(fd)
        assert first.endswith(RUNS)
        made = parse_args(shlex.split(first.removesuffix(RUNS))[1:])
        cfg = parse_args(["--fold", str(k), "--out", made.out, "--publish"])
        assert cfg.publish == PUBLISH_DIR
        assert made == dataclasses.replace(cfg, publish=None)  # the card's flags are the defaults
        assert fold_settings(k, cfg) == fold_settings(k, made)
        assert leaveout_command(k, cfg) == f"sonar-leave-out --fold {k} --out {made.out}{RUNS}"
        fd_run = Path(cfg.out) / f"fold-{k}"
        want = [
            f"{prog} {shlex.join(argv)}" for kind in KINDS for prog, argv in model_steps(fd_run, kind, k, cfg)
        ]
        layout = " --layout blocked"
        assert all((layout in w) == w.startswith("sonar-train-rescore ") for w in want)
        assert steps == [w.replace(layout, "") for w in want]
        # the fold.json run_fold writes, and the card's words for the recipe
        fold = {"withheld": list(FOLDS[k - 1]), "model": "model.onnx", "reference": "reference.onnx"}
        assert json.loads((fd / "fold.json").read_text()) == fold
        settings = fold_settings(k, cfg)
        card = (fd / "README.md").read_text()
        assert _paste_words(settings) + _rescorer_words(settings) + ", on the " in card
