"""The training frames' object pixels (trainer/masks.py) and the first stage learning them
(``sonar-train --mask-weight``, trainer/train.py)."""

import dataclasses
import json
import math

import numpy as np
import pytest
from sonar_proposals.runtime.png import read_png
from sonar_proposals.runtime.windows import WindowConfig, padded_levels
from sonar_proposals.trainer.data import CLASSES
from sonar_proposals.trainer.errors import DataError
from sonar_proposals.trainer.masks import MASK_LAYERS, cell_shares, mask_loss, object_masks
from sonar_proposals.trainer.patches import augment
from sonar_proposals.trainer.window_presets import resolve_windows

GRID = resolve_windows("grid21")  # scales 1, 1/2, 1/4; stride 4; padding 24


def test_cell_shares_by_hand():
    fg = np.zeros((40, 48), np.float32)
    fg[0:8, 0:4] = 1  # 8 x 4 object pixels in the top-left corner
    lv0, lv1, lv2 = cell_shares(fg, GRID)
    # level 0: padded 88 x 96 -> 22 x 24 cells; the object fills padded rows 24-31, cols 24-27
    assert lv0.shape == (22, 24) and lv0[6, 6] == lv0[7, 6] == 1 and lv0.sum() == 2
    # level 1: the frame halved (object 4 x 2 px at 0, 0), padded 68 x 72 -> 17 x 18 cells;
    # cell (6, 6) covers padded rows 24-27, cols 24-27: 4 x 2 of its 16 pixels are object
    assert lv1.shape == (17, 18) and lv1[6, 6] == 0.5 and lv1.sum() == 0.5
    # level 2: quartered (2 x 1 px), padded 58 x 60 -> 14 x 15 cells; 2 of cell (6, 6)'s 16 pixels
    assert lv2.shape == (14, 15) and lv2[6, 6] == 0.125 and lv2.sum() == 0.125
    # at stride 2: level 0's 44 x 48 cells, the object on padded rows 24-31 -> cells 12-15, cols 12-13
    half = cell_shares(fg, GRID, 2)[0]
    assert half.shape == (44, 48) and half[12:16, 12:14].min() == 1 and half.sum() == 8


@pytest.mark.parametrize("shape", [(320, 480), (321, 479), (97, 130)])
@pytest.mark.parametrize("stem", ["pool", "stride"])
def test_cell_shares_lie_on_the_backbones_maps(shape, stem):
    torch = pytest.importorskip("torch")
    from sonar_proposals.export.networks import build_model, default_config

    cfg = dataclasses.replace(default_config("fast", GRID.num_shapes), stem=stem)
    model, seen = build_model(cfg), {}
    at, stride = MASK_LAYERS["middle"]
    model.features[at].register_forward_hook(lambda m, i, o: seen.__setitem__("map", o))
    levels = padded_levels(np.zeros(shape, np.float32), GRID)
    fg = np.zeros(shape, np.float32)
    for lvl, out, mid in zip(levels, cell_shares(fg, GRID), cell_shares(fg, GRID, stride)):
        with torch.no_grad():
            z = model.features(torch.from_numpy(lvl)[None, None])
        assert tuple(z.shape[-2:]) == out.shape and MASK_LAYERS["output"] == (None, GRID.stride)
        assert tuple(seen["map"].shape[1:]) == (cfg.channels[2], *mid.shape)  # the 3x3 convolution's


def test_mask_loss_by_hand():
    torch = pytest.importorskip("torch")
    head = torch.nn.Conv2d(2, 1, 1)
    with torch.no_grad():
        head.weight.zero_()
        head.bias.fill_(0.5)  # every cell's logit 0.5, whatever the features
    feats = {0: torch.zeros(1, 2, 2, 2), 1: torch.ones(1, 2, 1, 1)}
    shares = [np.array([[0, 1], [0.25, 0]], np.float32), np.array([[1]], np.float32)]
    p = 1 / (1 + math.exp(-0.5))
    want = sum(-(t * math.log(p) + (1 - t) * math.log(1 - p)) for t in (0, 1, 0.25, 0, 1)) / 5
    assert float(mask_loss(head, feats, shares).detach()) == pytest.approx(want, rel=1e-6)
    with pytest.raises(ValueError, match="level 1"):
        mask_loss(head, feats, [shares[0], np.zeros((2, 2), np.float32)])


def test_augment_mirrors_the_mask_with_its_frame():
    image = np.zeros((10, 20), np.uint8)
    image[2:4, 1:3] = 200
    seen = set()
    for seed in range(8):
        fg = image > 0
        img, _ = augment(image, np.zeros((0, 4), np.float32), np.random.default_rng(seed), True, 0.0, fg)
        assert np.array_equal(fg, img > 0)
        seen.add(bool(fg[2, 1]))
    assert seen == {True, False}  # some frames mirrored, some not


def test_object_masks_read_the_frames_masks(data_root):
    masks = object_masks(str(data_root), "val", 3)
    names = (data_root / "splits" / "val.txt").read_text().split()[:3]
    assert len(masks) == 3 and all(m.dtype == bool for m in masks)
    for m, n in zip(masks, names):
        assert np.array_equal(m, read_png(data_root / "masks" / f"{n}.png") > 0)


def test_object_masks_leave_out_the_excluded_classes(data_root):
    names = (data_root / "splits" / "val.txt").read_text().split()
    labels = [read_png(data_root / "masks" / f"{n}.png") for n in names[:40]]
    cls = next(CLASSES[v - 1] for lab in labels for v in np.unique(lab) if 0 < v < len(CLASSES))
    masks = object_masks(str(data_root), "val", 40, (cls,))
    for m, lab in zip(masks, labels):
        assert np.array_equal(m, (lab > 0) & (lab != CLASSES.index(cls) + 1))
    assert any((lab == CLASSES.index(cls) + 1).any() for lab in labels)
    with pytest.raises(DataError, match="unknown classes to exclude from the masks: Boat"):
        object_masks(str(data_root), "val", 1, ("Boat",))


def test_missing_mask_names_the_file(tmp_path):
    for d in ("images", "boxes", "masks", "splits"):
        (tmp_path / d).mkdir()
    (tmp_path / "splits" / "s.txt").write_text("a\n")
    with pytest.raises(DataError, match=r"masks/a\.png: mask missing"):
        object_masks(str(tmp_path), "s")


def test_first_stage_learns_the_object_pixels_and_exports_the_same_network(data_root, tmp_path, capsys):
    pytest.importorskip("torch")
    from sonar_proposals.export.checkpoint import load_checkpoint, read_checkpoint
    from sonar_proposals.trainer.train import main

    names = (data_root / "splits" / "train.txt").read_text().split()
    (tmp_path / "tr.txt").write_text("\n".join(names[:3]) + "\n")
    (tmp_path / "va.txt").write_text("\n".join(names[3:5]) + "\n")
    base = ["--data", str(data_root), "--arch", "fast", "--channels", "6,6,8,4", "--hidden", "8"]
    base += ["--train-split", str(tmp_path / "tr.txt"), "--val-split", str(tmp_path / "va.txt")]
    base += ["--hard-cells", "16", "--lr", "0.01", "--epochs", "2"]
    assert main(base + ["--mask-weight", "1", "--out", str(tmp_path / "m")]) == 0
    err = capsys.readouterr().err
    losses = [float(part.split()[0]) for part in err.split("object pixels' loss ")[1:]]
    assert len(losses) == 2 and 0 < losses[1] < losses[0]  # one per epoch, and it is learnt
    assert main(base + ["--out", str(tmp_path / "p")]) == 0
    assert "object pixels" not in capsys.readouterr().err
    with_mask, _, _, blob = load_checkpoint(tmp_path / "m" / "best.pt")
    plain, _, _, _ = load_checkpoint(tmp_path / "p" / "best.pt")
    assert with_mask.state_dict().keys() == plain.state_dict().keys()  # the head is not exported
    assert blob["training"]["config"]["mask_weight"] == 1.0
    last = read_checkpoint(tmp_path / "m" / "last.pt")
    assert tuple(last["mask_head"]["weight"].shape) == (1, 8, 1, 1)  # the middle map: c2 = 8 channels
    assert blob["training"]["config"]["mask_layer"] == "middle"
    assert main(base[:-1] + ["3", "--mask-weight", "1", "--resume", "--out", str(tmp_path / "m")]) == 0
    cap = capsys.readouterr()
    assert "at epoch 2" in cap.err and json.loads(cap.out.strip().splitlines()[-1])["epochs"] == 3
    assert (
        main(
            base[:-2]
            + ["--epochs", "1", "--mask-weight", "1", "--mask-layer", "output", "--out", str(tmp_path / "o")]
        )
        == 0
    )
    assert "object pixels' loss" in capsys.readouterr().err
    assert tuple(read_checkpoint(tmp_path / "o" / "last.pt")["mask_head"]["weight"].shape) == (1, 4, 1, 1)


@pytest.mark.parametrize(
    "args, words",
    [
        (["--mask-weight", "-1"], "--mask-weight must be >= 0"),
        (
            ["--arch", "fast", "--mask-weight", "1", "--synthetic", "4"],
            "--mask-weight goes with --input frames",
        ),
        (
            ["--arch", "fast", "--mask-weight", "1", "--input", "crops"],
            "--mask-weight goes with --input frames",
        ),
        (["--mask-weight", "1"], "--input frames --arch fast"),  # tiny: no such map
    ],
)
def test_mask_weight_checks(args, words, capsys):
    from sonar_proposals.trainer.train import parse_args

    with pytest.raises(SystemExit):
        parse_args(args)
    assert words in capsys.readouterr().err


def test_window_config_of_the_tests():
    assert isinstance(GRID, WindowConfig) and GRID.stride == 4 and GRID.padding == 24
    assert GRID.scales == (1.0, 0.5, 0.25)
