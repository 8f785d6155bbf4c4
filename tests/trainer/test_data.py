import numpy as np
import pytest
from sonar_proposals.runtime.png import write_png
from sonar_proposals.trainer.data import (
    CLASSES,
    load_sample,
    load_split,
    read_boxes,
    read_split,
    resolve_root,
)
from sonar_proposals.trainer.errors import DataError

XML = """<annotation><object><name>Can</name><bndbox><x>10</x><y>20</y><w>30</w><h>40</h></bndbox></object>
<object><name>Wall</name><bndbox><x>0</x><y>1</y><w>5</w><h>6</h></bndbox></object></annotation>"""


def _layout(tmp_path, xml=XML):
    for d in ("images", "boxes", "splits"):
        (tmp_path / d).mkdir()
    write_png(tmp_path / "images" / "f1.png", np.full((48, 32), 7, np.uint8))
    (tmp_path / "boxes" / "f1.xml").write_text(xml)
    (tmp_path / "splits" / "val.txt").write_text("f1\n")
    return tmp_path


def test_reads_boxes_as_xyxy(tmp_path):
    root = _layout(tmp_path)
    s = load_sample(resolve_root(root), "f1")
    np.testing.assert_array_equal(s.boxes, [[10, 20, 40, 60], [0, 1, 5, 7]])
    assert s.boxes.dtype == np.float32 and s.labels == ("Can", "Wall") and s.image.shape == (48, 32)
    assert read_split(root, "val") == ["f1"]


def _box(x: str, w: str) -> str:
    """A box file with one Can at (``x``, 1), ``w`` wide and 3 tall."""
    bndbox = f"<bndbox><x>{x}</x><y>1</y><w>{w}</w><h>3</h></bndbox>"
    return f"<annotation><object><name>Can</name>{bndbox}</object></annotation>"


@pytest.mark.parametrize(
    "xml, match",
    [
        ("<annotation><object>", r"f1\.xml: cannot parse box file"),
        ("<annotation><object><name>Can</name></object></annotation>", "no name or no bndbox"),
        (_box("a", "2"), "needs numeric x, y, w, h"),
        (_box("1", "0"), "non-positive or non-finite size"),
    ],
)
def test_malformed_xml_names_the_file(tmp_path, xml, match):
    root = _layout(tmp_path, xml)
    with pytest.raises(DataError, match=match):
        read_boxes(root / "boxes" / "f1.xml")


def test_missing_image_and_folder(tmp_path):
    root = _layout(tmp_path)
    (root / "images" / "f1.png").unlink()
    with pytest.raises(DataError, match=r"f1\.png: image missing"):
        load_sample(root, "f1")
    with pytest.raises(DataError, match="not a data folder"):
        resolve_root(tmp_path / "nowhere")
    with pytest.raises(DataError, match=r"splits/test\.txt: cannot read list file"):
        read_split(root, "test")


def test_a_split_is_read_as_every_list_file(tmp_path):
    """runtime/listfile.py's rules, as sonar-detect and sonar-replay read --list: comments, blank lines
    and a trailing .png."""
    root = _layout(tmp_path)
    (root / "splits" / "mine.txt").write_text("# the frames I label\n\nf1\n  f2.png  \n# f3\nf1\n")
    assert read_split(root, "mine") == ["f1", "f2", "f1"]
    assert read_split(root, str(root / "splits" / "mine.txt")) == ["f1", "f2", "f1"]


def test_sonar_train_reads_a_commented_list(tmp_path):
    """training_frames: how sonar-train and sonar-train-rescore read --train-split and --val-split."""
    pytest.importorskip("tqdm")
    from sonar_proposals.trainer.data import training_frames

    root = _layout(tmp_path)
    (tmp_path / "list.txt").write_text("# one frame\nf1\n")
    train, val, desc = training_frames(str(root), str(tmp_path / "list.txt"), "val")
    assert len(train) == len(val) == 1 and desc["train_frames"] == 1


def test_corrupt_image_names_the_file(tmp_path):
    root = _layout(tmp_path)
    (root / "images" / "f1.png").write_bytes(b"\x89PNG\r\n\x1a\nxx")
    with pytest.raises(DataError, match=r"f1\.png"):
        load_sample(root, "f1")


def test_real_data_splits(data_root):
    val = load_split(data_root, "val")
    assert len(val) == 249 and len(read_split(data_root, "train")) == 996
    labels = {lab for s in val for lab in s.labels}
    assert labels <= set(CLASSES)
    assert all(s.image.shape == (480, 320) for s in val[:20])
    assert sum(len(s.boxes) for s in val) == 511
