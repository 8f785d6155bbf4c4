"""The proposal baselines: output contract, template scoring, degenerate frames, the factory."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("cv2")

from sonar_proposals.runtime.errors import ImageError  # noqa: E402
from sonar_proposals.runtime.synth import synth_frame  # noqa: E402
from sonar_proposals.trainer.data import Sample  # noqa: E402
from sonar_proposals.trainer.errors import DataError  # noqa: E402
from sonar_proposals.trainer.eval.baselines import (  # noqa: E402
    BASELINES,
    EdgeBoxes,
    ProposalMethod,
    SelectiveSearch,
    TemplateMatching,
    make_baseline,
)
from sonar_proposals.trainer.eval.baselines.selective import seed_c_rand  # noqa: E402

SMALL = dict(sizes=(24, 48, 96), aspects=(0.5, 1.0, 2.0))  # 9 window shapes: fast enough for tests


def synth_samples(seeds) -> list[Sample]:
    out = []
    for s in seeds:
        f = synth_frame(s)
        out.append(Sample(name=f"synth{s}", image=f.image, boxes=f.boxes, labels=("obj",) * len(f.boxes)))
    return out


@pytest.fixture(scope="module")
def train():
    return synth_samples(range(100, 112))


@pytest.fixture(scope="module")
def methods(train):
    return {
        "template": make_baseline("template", train, count=12, **SMALL),
        "edgeboxes": make_baseline("edgeboxes", max_boxes=300),
        "ss-fast": make_baseline("ss-fast"),
        "ss-quality": make_baseline("ss-quality", scale=0.5),
    }


def check_contract(boxes, scores, height, width, allow_empty=False):
    assert boxes.dtype == np.float32 and scores.dtype == np.float32
    assert boxes.ndim == 2 and boxes.shape[1] == 4 and scores.shape == (boxes.shape[0],)
    if not allow_empty:
        assert boxes.shape[0] > 0
    assert np.isfinite(boxes).all() and np.isfinite(scores).all()
    assert (boxes[:, 0] >= 0).all() and (boxes[:, 1] >= 0).all()
    assert (boxes[:, 2] <= width).all() and (boxes[:, 3] <= height).all()
    assert (boxes[:, 2] > boxes[:, 0]).all() and (boxes[:, 3] > boxes[:, 1]).all()
    assert (np.diff(scores) <= 0).all(), "scores must be ranked best first"


@pytest.mark.parametrize("name", BASELINES)
def test_contract_on_synthetic_frame(methods, name):
    m = methods[name]
    assert isinstance(m, ProposalMethod) and m.name == name
    img = synth_frame(7).image
    boxes, scores = m.propose(img)
    check_contract(boxes, scores, *img.shape)


@pytest.mark.parametrize("name", BASELINES)
@pytest.mark.parametrize("value", [0, 128])
def test_constant_frame_does_not_crash(methods, name, value):
    img = np.full((96, 64), value, np.uint8)
    boxes, scores = methods[name].propose(img)
    check_contract(boxes, scores, 96, 64, allow_empty=True)


@pytest.mark.parametrize("name", BASELINES)
def test_tiny_frame_does_not_crash(methods, name):
    boxes, scores = methods[name].propose(np.random.default_rng(0).integers(0, 255, (12, 9), dtype=np.uint8))
    check_contract(boxes, scores, 12, 9, allow_empty=True)


def test_template_scores_object_above_background(train):
    """A bright speckled blob on dim speckle: the window on it beats a blank window of the same shape."""
    rng = np.random.default_rng(3)
    img = rng.rayleigh(25.0, size=(240, 200))
    yy, xx = np.mgrid[0:240, 0:200]
    blob = ((xx - 150) / 18.0) ** 2 + ((yy - 60) / 14.0) ** 2 <= 1.0
    img[blob] = np.maximum(img[blob], rng.rayleigh(120.0, size=int(blob.sum())))
    img = np.clip(img, 0, 255).astype(np.uint8)
    on, off = (126, 40, 174, 80), (20, 150, 68, 190)
    tm = TemplateMatching(**SMALL).fit(train, count=12)
    s_on, s_off = tm.score_boxes(img, [on, off])
    assert s_on > s_off + 0.1
    boxes, scores = tm.propose(img)
    on_blob = (boxes[:, 0] < 150) & (boxes[:, 2] > 150) & (boxes[:, 1] < 60) & (boxes[:, 3] > 60)
    background = (boxes[:, 0] >= 0) & (boxes[:, 1] >= 100)  # windows entirely below the blob
    assert scores[on_blob].max() > scores[background].max()
    assert on_blob[:5].all(), "the best windows lie on the object"


def test_template_fit_is_seeded_and_sized(train):
    a = TemplateMatching(template_size=16, **SMALL).fit(train, count=5, seed=1)
    b = TemplateMatching(template_size=16, **SMALL).fit(train, count=5, seed=1)
    assert a.templates.shape == (5, 16, 16) and a.templates.dtype == np.uint8
    assert np.array_equal(a.templates, b.templates)
    everything = TemplateMatching(**SMALL).fit(train, count=10_000)
    assert everything.templates.shape[0] <= sum(len(s.boxes) for s in train)


def test_template_options(train):
    img = synth_frame(8).image
    tm = TemplateMatching(shapes=[(40, 40)], nms_iou=0.3, max_boxes=20).fit(train, count=4)
    boxes, scores = tm.propose(img)
    check_contract(boxes, scores, *img.shape)
    assert len(boxes) <= 20
    sizes = boxes[:, 2:] - boxes[:, :2]
    assert np.allclose(sizes[(boxes[:, 2] < img.shape[1]) & (boxes[:, 3] < img.shape[0])], 40, atol=1e-3)
    with pytest.raises(RuntimeError, match="no templates"):
        TemplateMatching().propose(img)


def test_edgeboxes_edge_map_and_max_boxes():
    eb = EdgeBoxes(max_boxes=50)
    img = synth_frame(9).image
    edge, orient = eb.edges(img)
    assert edge.dtype == np.float32 and edge.shape == img.shape
    assert 0.0 <= edge.min() and edge.max() <= 1.0 and edge.max() > 0.5
    assert 0.0 <= orient.min() and orient.max() < np.pi
    boxes, scores = eb.propose(img)
    check_contract(boxes, scores, *img.shape)
    assert len(boxes) <= 50
    again = eb.propose(img)  # OpenCV's EdgeBoxes is stateful: a fresh one per frame keeps this repeatable
    assert np.array_equal(again[0], boxes) and np.array_equal(again[1], scores)


def test_edgeboxes_orientation_is_edge_normal():
    img = np.zeros((64, 64), np.uint8)
    img[:, 32:] = 200  # a vertical step: normal along x, orientation ~0 (or ~pi)
    _, orient = EdgeBoxes().edges(img)
    o = orient[20:44, 30:34]
    assert (np.minimum(o, np.pi - o) < 0.05).all()


_SS_REPEAT = """
import numpy as np
from sonar_proposals.runtime.synth import synth_frame
from sonar_proposals.trainer.eval.baselines.selective import SelectiveSearch
from concurrent.futures import ThreadPoolExecutor
img = synth_frame(10).image
ss = SelectiveSearch("fast")
b1, s1 = ss.propose(img)
runs = [ss.propose(img)]
with ThreadPoolExecutor(3) as pool:  # OpenCV releases the GIL: concurrent calls share C's rand()
    runs += list(pool.map(ss.propose, [img] * 3))
print(all(np.array_equal(b, b1) and np.array_equal(s, s1) for b, s in runs))
"""


def test_selective_search_is_repeatable_and_scaled():
    assert seed_c_rand(0), "C's srand must be reachable, or the ranking is not repeatable"
    img = synth_frame(10).image
    ss = SelectiveSearch("fast")
    b1, s1 = ss.propose(img)
    b2, s2 = ss.propose(img)
    # The boxes are always the same; their ranking draws on C's rand(), which other libraries loaded in
    # this test process (torch, onnxruntime) may also draw from, so here only the set is compared ...
    assert sorted(map(tuple, b1.tolist())) == sorted(map(tuple, b2.tolist())) and np.array_equal(s1, s2)
    # ... and the ranking itself in a process that loads only the baseline.
    out = subprocess.run([sys.executable, "-c", _SS_REPEAT], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "True", out.stderr[-2000:]
    assert s1[0] == 1.0
    small = SelectiveSearch("fast", scale=0.5, max_boxes=30)
    boxes, scores = small.propose(img)
    check_contract(boxes, scores, *img.shape)
    assert len(boxes) <= 30


def test_inputs_and_factory_errors(methods, train):
    img = synth_frame(11).image
    boxes3, _ = methods["edgeboxes"].propose(np.repeat(img[..., None], 3, axis=2))
    boxes1, _ = methods["edgeboxes"].propose(img)
    assert np.array_equal(boxes1, boxes3)
    with pytest.raises(ImageError):
        methods["edgeboxes"].propose(np.zeros((2, 3, 4, 5), np.uint8))
    with pytest.raises(ValueError, match="unknown baseline"):
        make_baseline("nope")
    with pytest.raises(ValueError, match="train_samples"):
        make_baseline("template")
    blank = [
        Sample("blank", np.full((64, 64), 7, np.uint8), np.array([[8, 8, 40, 40]], np.float32), ("obj",))
    ]
    with pytest.raises(DataError, match="no usable ground-truth box"):
        make_baseline("template", blank)  # a constant crop would match blank areas perfectly
    with pytest.raises(ValueError):
        SelectiveSearch("medium")
    tm = make_baseline("template", templates=methods["template"].templates, **SMALL)
    assert np.array_equal(tm.propose(img)[1], methods["template"].propose(img)[1])


def test_import_does_not_load_cv2():
    code = "import sys, json, sonar_proposals.trainer.eval.baselines; print(json.dumps('cv2' in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) is False


@pytest.mark.data
def test_real_frames(data_root):
    from sonar_proposals.trainer.data import load_sample, read_split

    train = [load_sample(data_root, n) for n in read_split(data_root, "train")[:20]]
    frame = load_sample(data_root, read_split(data_root, "val")[0])
    for name in BASELINES:
        kw = dict(count=10, **SMALL) if name == "template" else {"scale": 0.5} if name == "ss-quality" else {}
        boxes, scores = make_baseline(name, train, **kw).propose(frame.image)
        check_contract(boxes, scores, *frame.image.shape)
