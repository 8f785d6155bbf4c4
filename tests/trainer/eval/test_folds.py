"""Leave-classes-out folds (trainer/eval/folds.py): the plan search, frame removal, reference frames."""

import pytest
from sonar_proposals.runtime.errors import ConfigError
from sonar_proposals.trainer.eval.folds import (
    FOLDS,
    OBJECT_CLASSES,
    check_folds,
    frame_classes,
    plan_folds,
    plan_table,
    reference_names,
    remaining,
)


def table(*label_sets):
    return [(f"f{i}", frozenset(s)) for i, s in enumerate(label_sets)]


def test_plan_by_hand():
    # {A,B} x3, {C} x2, {D}, {A}, {} : of the 7 splits into two folds, {A,B} | {C,D} leaves 4 and 5
    # frames; the next best ({A,D} | {B,C} and {A,B,D} | {C}) leave at least 3.
    frames = table("AB", "AB", "AB", "C", "C", "D", "A", "")
    assert plan_folds(frames, ("A", "B", "C", "D"), 2) == (("A", "B"), ("C", "D"))
    assert [len(remaining(frames, g)) for g in (("A", "B"), ("C", "D"))] == [4, 5]


def test_plan_ties_go_to_the_first_in_class_order():
    # No frames: every split ties; the first is the one whose first fold is {A} alone.
    assert plan_folds([], ("A", "B", "C"), 2) == (("A",), ("B", "C"))
    with pytest.raises(ConfigError, match="cannot split 3 classes into 4 folds"):
        plan_folds([], ("A", "B", "C"), 4)


def test_plan_covers_every_object_class_once_never_wall():
    frames = table(
        {"Wall", "Bottle", "Tire"},
        {"Can"},
        {"Chain", "Hook"},
        {"Wall"},
        {"Valve", "Propeller"},
        {"Drink-carton", "Shampoo-bottle"},
        {"Standing-bottle", "Wall"},
        {"Tire"},
        {"Hook", "Can"},
    )
    plan = plan_folds(frames)
    assert len(plan) == 3 and all(plan)
    flat = [c for g in plan for c in g]
    assert sorted(flat) == sorted(OBJECT_CLASSES) and len(OBJECT_CLASSES) == 10 and "Wall" not in flat
    check_folds(plan)
    check_folds(FOLDS)
    with pytest.raises(ConfigError, match="exactly once"):
        check_folds((("Wall", *FOLDS[0]), *FOLDS[1:]))
    with pytest.raises(ConfigError, match="exactly once"):
        check_folds((FOLDS[0] + FOLDS[1][:1], *FOLDS[1:]))


def test_frame_removal_reads_the_box_files(tiny_data):
    frames = frame_classes(tiny_data, "train")
    assert [n for n, _ in frames] == [f"t{i}" for i in range(8)]
    assert frames[4][1] == {"Tire", "Can"}
    # Fold 1 withholds Bottle and Tire: t1 and t4 go, Wall-only frames stay.
    assert FOLDS[0] == ("Bottle", "Tire")
    assert remaining(frames, FOLDS[0]) == ["t0", "t2", "t3", "t5", "t6", "t7"]
    assert remaining(frames, ("Can", "Hook", "Propeller", "Valve")) == ["t1", "t5", "t7"]
    assert remaining(frames, ()) == [n for n, _ in frames]
    text = plan_table(frames, FOLDS, frame_classes(tiny_data, "val"))
    assert "| 1 | Bottle, Tire | 2 | 6 | 2 |" in text


def test_reference_frames_same_size_seeded_in_order():
    names = [f"n{i}" for i in range(50)]
    a = reference_names(names, 20, [0, 1])
    assert len(a) == len(set(a)) == 20 and set(a) <= set(names)
    assert a == sorted(a, key=names.index)  # the split's order is kept
    assert a == reference_names(names, 20, [0, 1])
    assert a != reference_names(names, 20, [0, 2])
    assert reference_names(names, 50, 3) == names
    with pytest.raises(ConfigError, match="cannot draw 51 reference frames from 50"):
        reference_names(names, 51, 0)
