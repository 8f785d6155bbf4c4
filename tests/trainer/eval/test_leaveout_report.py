"""The arithmetic and files of sonar-leave-out's report (trainer/eval/leaveout_report.py), by hand."""

import numpy as np
import pytest
from sonar_proposals.trainer.errors import DataError
from sonar_proposals.trainer.eval.leaveout_report import (
    FoldRanks,
    class_recall,
    group_recall,
    markdown,
    mean_recall,
    read_ranks,
    summary_csv,
    write_ranks,
)
from sonar_proposals.trainer.eval.metrics import NEVER


def ranks():
    # Four boxes: two Chains (withheld), a Can and a Wall.
    m5 = np.array([3, 60, 0, NEVER])  # Chain found at 3 and 60; Can at 0; Wall never
    m7 = np.array([30, NEVER, 200, NEVER])
    r5 = np.array([0, 9, 120, 299])
    r7 = np.array([0, 12, 400, NEVER])
    return FoldRanks(
        ("a", "a", "b", "b"), ("Chain", "Chain", "Can", "Wall"), {0.5: m5, 0.7: m7}, {0.5: r5, 0.7: r7}
    )


def test_group_and_class_recall_by_hand():
    g = group_recall(ranks(), ["Chain", "Hook"])
    # @10 @50 @100 @300
    assert g[("withheld", 0.5)][0] == 2 and list(g[("withheld", 0.5)][1]) == [0.5, 0.5, 1.0, 1.0]
    assert list(g[("withheld", 0.7)][1]) == [0.0, 0.5, 0.5, 0.5]
    assert list(g[("reference", 0.5)][1]) == [1.0, 1.0, 1.0, 1.0]
    assert list(g[("reference", 0.7)][1]) == [0.5, 1.0, 1.0, 1.0]
    assert g[("seen", 0.5)][0] == 2 and list(g[("seen", 0.5)][1]) == [0.5, 0.5, 0.5, 0.5]
    assert list(g[("reference seen", 0.5)][1]) == [0.0, 0.0, 0.0, 1.0]
    c = class_recall(ranks())
    assert sorted(c) == ["Can", "Chain", "Wall"]
    n, m, ref = c["Can"][0.7]
    assert n == 1 and list(m) == [0.0, 0.0, 0.0, 1.0] and list(ref) == [0.0, 0.0, 0.0, 0.0]


def test_mean_over_folds_is_the_plain_mean():
    a = {"fold": 1, "withheld": ("Chain",), "frames": 10, "groups": group_recall(ranks(), ["Chain"])}
    b = {"fold": 2, "withheld": ("Can",), "frames": 12, "groups": group_recall(ranks(), ["Can"])}
    m = mean_recall([a, b])
    # withheld @10, IoU 0.5: fold 1 0.5 (Chains), fold 2 1.0 (the Can)
    assert m[("withheld", 0.5)][0] == 3 and m[("withheld", 0.5)][1][0] == pytest.approx(0.75)
    text = summary_csv([a, b])
    assert "mean,,,withheld,0.5,3,0.75000,0.75000,1.00000,1.00000" in text.splitlines()
    md = markdown([{**a, "classes": class_recall(ranks())}])
    assert "| 1 | Chain | 10 | 0.500 / 0.500 / 1.000 / 1.000 (2) |" in md
    assert (
        "| Chain | 1 | 2 | 0.500 / 1.000 | 0.500 / 1.000 | 1.000 / 1.000 | 1.000 / 1.000 | 0.500 / 1.000 |"
        in md
    )


def test_ranks_file_round_trip(tmp_path):
    write_ranks(tmp_path / "ranks.csv", ranks())
    assert (tmp_path / "ranks.csv").read_text().splitlines()[4] == "b,Wall,-1,-1,299,-1"
    back = read_ranks(tmp_path / "ranks.csv")
    assert back.labels == ranks().labels and back.frames == ranks().frames
    for t in (0.5, 0.7):
        np.testing.assert_array_equal(back.model[t], ranks().model[t])
        np.testing.assert_array_equal(back.reference[t], ranks().reference[t])
    (tmp_path / "bad.csv").write_text("frame,class\na,Can\n")
    with pytest.raises(DataError, match="bad.csv: not a sonar-leave-out ranks file"):
        read_ranks(tmp_path / "bad.csv")


def test_card_words_for_pasted_objects():
    from sonar_proposals.trainer.eval.leaveout_report import _paste_words

    assert _paste_words({"hold": 100}) == "" and _paste_words({"paste": 0}) == ""
    words = _paste_words({"paste": 2})
    assert words.startswith(" with 0-2 made objects (generic ellipses") and "%" not in words


def test_card_says_when_the_rescorer_had_no_size_cue():
    from sonar_proposals.trainer.eval.leaveout_report import card

    fold = {"fold": 3, "withheld": ["Chain"], "frames": 600}
    info = {"model": "model.onnx", "model_id": "m", "reference": "reference.onnx", "reference_id": "r"}
    info.update(removed=10, hold=100, seed=0)
    with_cue = card(fold, {**info, "settings": {"paste": 2}}, ["cmd"])
    without = card(fold, {**info, "settings": {"paste": 2, "size_cue": False}}, ["cmd"])
    assert "without the size cue" not in with_cue and "its rescorer without the size cue" in without
    fast = card(fold, {**info, "settings": {"size_cue": False, "rescorer_recipe": "fast"}}, ["cmd"])
    assert (
        "its rescorer of the bundled `fast`'s size (8,16,16 channels, hidden 64, 8 jittered boxes) and without the size cue"
        in fast
    )
    assert "8,16,16 channels" not in without
