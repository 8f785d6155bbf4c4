"""Proposal baselines the objectness CNN is compared with, behind one interface.

Every baseline has a ``name`` and ``propose(image) -> (boxes, scores)``: float32 ``(N, 4)`` xyxy pixels
inside the frame and float32 ``(N,)`` scores, ranked best first (see common.py). OpenCV is imported in
the constructors, never at import time, and runs on one thread (``cv2.setNumThreads(1)``). One module
per method:

- ``template``: template matching, max normalised cross-correlation with T = 100 training patches
  (template.py);
- ``edgeboxes``: EdgeBoxes on a Sobel edge map standing in for Structured Edges (edgeboxes.py);
- ``ss-fast`` / ``ss-quality``: OpenCV's Selective Search in Fast or Quality mode (selective.py).

Each keeps its own settings: sonar-eval applies no NMS to EdgeBoxes and Selective Search, and the
paper's NMS 0.8 to template matching (a window scorer, like the CNN).
"""

from __future__ import annotations

from .common import ProposalMethod
from .edgeboxes import EdgeBoxes
from .selective import SelectiveSearch
from .template import TemplateMatching, grid_shapes

__all__ = [
    "BASELINES",
    "EdgeBoxes",
    "ProposalMethod",
    "SelectiveSearch",
    "TemplateMatching",
    "grid_shapes",
    "make_baseline",
]

BASELINES = ("template", "edgeboxes", "ss-fast", "ss-quality")


def make_baseline(name: str, train_samples=None, **kw) -> ProposalMethod:
    """Build a baseline by name (one of ``BASELINES``).

    ``template`` needs ``train_samples`` (a list of trainer.data.Sample) unless ``templates=`` is given;
    ``count`` (default 100) and ``seed`` (default 0) go to ``TemplateMatching.fit``, every other keyword
    to the constructor.
    """
    if name == "template":
        count, seed = kw.pop("count", 100), kw.pop("seed", 0)
        method = TemplateMatching(**kw)
        if "templates" not in kw:
            if not train_samples:
                raise ValueError("the template baseline needs train_samples (or templates=)")
            method.fit(train_samples, count=count, seed=seed)
        return method
    if name == "edgeboxes":
        return EdgeBoxes(**kw)
    if name in ("ss-fast", "ss-quality"):
        return SelectiveSearch(mode=name[3:], **kw)
    raise ValueError(f"unknown baseline {name!r}; choose from {', '.join(BASELINES)}")
