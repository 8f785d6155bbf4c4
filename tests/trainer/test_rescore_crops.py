"""The rescorer's training examples (trainer/rescore_crops.py)."""

import numpy as np
from sonar_proposals.runtime.boxes import box_iou
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.synth import synth_frame
from sonar_proposals.trainer.rescore_config import RescoreTrainConfig
from sonar_proposals.trainer.rescore_crops import jittered, proposal_crops


def test_jittered_boxes_stay_near_their_box_and_inside_the_frame():
    gt = np.array([[10, 20, 50, 100], [0, 0, 30, 30]], np.float32)
    rng = np.random.default_rng(0)
    j = jittered(gt, 200, (120, 60), rng)
    assert j.dtype == np.float32 and 380 <= len(j) <= 400  # 2 x 200, a few too thin dropped
    assert j[:, 0].min() >= 0 and j[:, 1].min() >= 0 and j[:, 2].max() <= 60 and j[:, 3].max() <= 120
    best = box_iou(j, gt).max(1)
    assert np.median(best) > 0.6 and (best > 0.3).mean() > 0.95  # sd 0.1 of the side, 0.2 in log size
    assert jittered(gt, 0, (120, 60), rng).shape == (0, 4)
    assert jittered(np.zeros((0, 4), np.float32), 3, (120, 60), rng).shape == (0, 4)


def test_paste_adds_objects_to_the_training_frames_only():
    frames = [(f.image, f.boxes) for f in (synth_frame(s) for s in range(4))]
    own = sum(len(b) for _, b in frames)
    engine = Engine("fast")
    cfg = RescoreTrainConfig(per_frame=20, paste=3)
    gts = proposal_crops(engine, frames, cfg, False, rng=np.random.default_rng(0)).boxes
    assert sum(len(g) for g in gts) > own  # 0-3 made objects per frame
    assert all(len(g) >= len(b) for g, (_, b) in zip(gts, frames))
    plain = proposal_crops(engine, frames, cfg, False).boxes  # no rng (validation): nothing pasted
    assert [len(g) for g in plain] == [len(b) for _, b in frames]
