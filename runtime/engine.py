"""The proposal engine: a first stage (objectness of every window), ranking or thresholding, NMS, and an
optional second stage. numpy + onnxruntime only.

``Engine`` composes a :class:`~.stages.FirstStage` and an optional :class:`~.stages.SecondStage`
(runtime/stages.py). The product's first stage is runtime/network.py :class:`~.network.NetworkStage`
(one onnxruntime session, the window table cached per frame size), so the per-frame work is: validate,
one ``session.run``, a top-k or threshold selection over the flattened maps, then NMS over the
survivors (in onnxruntime's C++, runtime/suppress.py; the same indices as runtime/boxes.py
:func:`~.boxes.nms`). The second stage is the one the model names in its metadata (runtime/rescore.py
:func:`~.rescore.load_second_stage`, the rescorer) unless one is passed in: its best
``ProposalConfig.rescore`` proposals are re-ranked ahead of the rest.

Pixel meaning and frame size (runtime/pixels.py; protocol/PROTOCOL.md section 4, "Pixel types"):
both stages see one *working frame*, float32 in the model's input units. Each pixel type is a
fraction of its full scale (uint8 255, uint16 65535, float32 1.0, floats clipped to 0.0..1.0),
mapped onto the model's ``full_scale`` (255 for the bundled models, which take raw 8-bit values), so
the same scene gives the same proposals, bit for bit, as uint8 ``v``, uint16 ``257 v`` or float32
``v / 255``. A frame whose longer side exceeds ``ProposalConfig.max_side`` (the model's ``max_side``
default, else 768; never below the model's minimum side) is box-averaged by the smallest integer
factor that brings it within, so the cost of any legal frame stays that of a max_side frame; one whose
longer side is below ``ProposalConfig.min_side`` (the model's ``min_side`` default, else never) has its
pixels repeated by the smallest whole factor that brings it there, never past max_side. The proposals
(and the rescorer's crops, taken from the working frame as in training) come back in the frame's own
pixels, so range/bearing via its geometry stay right. Frames smaller than the model's minimum are
zero-padded. Memory: one float32 working frame per call (conversion in strips when downscaling).
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np

from ..protocol.messages import MAX_PIXELS, FanGeometry
from .contract import DEFAULT_NMS, DEFAULT_TOP_K
from .errors import ImageError
from .loader import ModelInfo
from .network import WINDOW_CACHE_BYTES, NetworkStage, check_image
from .normalize import IntensityStream, Stream
from .pixels import bilinear, to_frame, to_units, working_factor, working_frame
from .rescore import load_second_stage
from .stages import FirstStage, ProposalConfig, Proposals, SecondStage
from .suppress import Suppressor, _suppress, _widen, candidates, select
from .valid import (
    FanTest,
    InsideCache,
    RegionCache,
    block_mask,
    fan_crop,
    flip_boxes,
    range_runs_down,
    span_mask,
)

__all__ = ["DEFAULT_NMS", "DEFAULT_TOP_K", "WINDOW_CACHE_BYTES", "Engine", "NetworkStage", "ProposalConfig"]
__all__ += ["Proposals", "candidates", "check_image", "select"]

CROP_MARGIN = 32  # px of a canvas around the fan's bounding box the network still sees (fan_crop)


class Engine:
    """Working frame, first stage, candidate selection and NMS, then the second stage (if any)."""

    def __init__(
        self,
        model_path: str | os.PathLike | None = None,
        threads: int = 1,
        second: SecondStage | None = None,
        precision: str = "auto",
        layout: str = "auto",
    ):
        self.network = NetworkStage(model_path, threads, precision, layout)
        self.first: FirstStage = self.network
        self.info: ModelInfo = self.network.info
        self.second: SecondStage | None = (
            second if second is not None else load_second_stage(self.info, threads)
        )
        self.suppress = Suppressor()
        self.regions = RegionCache()
        self._inside = InsideCache()

    @property
    def model_id(self) -> str:
        """The model's id, joined by ``+`` with its second stage's id when one is loaded."""
        if self.second is not None and self.second.model_id:
            return f"{self.first.model_id}+{self.second.model_id}"
        return self.first.model_id

    @property
    def model(self) -> ModelInfo:
        return self.info

    def default_config(self, **overrides) -> ProposalConfig:
        """ProposalConfig from the model's recommended settings (its metadata), else the fallbacks of
        runtime/contract.py, then ``overrides`` (None values are ignored, except ``threshold``, which
        switches to thresholding; ``max_side=0`` turns downscaling off and ``min_side=0`` upsampling:
        None)."""
        kw = dict(self.info.defaults)
        kw.update({k: v for k, v in overrides.items() if v is not None})
        if overrides.get("threshold") is not None and overrides.get("top_k") is None:
            kw["top_k"] = None
        for side in ("max_side", "min_side"):
            if kw.get(side) == 0:
                kw[side] = None
        return ProposalConfig(**kw)

    def stream(self) -> IntensityStream:
        """A new intensity stream for one sonar or recording (runtime/normalize.py): give it with each
        of that stream's frames, in order, to :meth:`propose`. A model whose normalisation takes a
        frame's own statistics (version 1), or that has none, keeps nothing in it."""
        norm = self.info.intensity
        return IntensityStream(1) if norm is None else norm.stream()

    def min_size(self) -> tuple[int, int]:
        """Smallest frame (H, W) for which every pyramid level holds at least one window."""
        return self.first.min_size()

    def factor(self, height: int, width: int, config: ProposalConfig | None = None) -> float:
        """Frame pixels per working pixel of a ``height`` x ``width`` frame: an integer > 1 when it is
        downscaled, ``1 / u`` when upsampled (runtime/pixels.py ``working_factor``; never to more than
        the protocol's MAX_PIXELS, whatever min_side says), 1 as it is."""
        cfg = config or self.default_config()
        side = None if cfg.max_side is None else max(cfg.max_side, *self.min_size())
        return working_factor(height, width, side, cfg.min_side, MAX_PIXELS)

    def working(
        self,
        image: np.ndarray,
        config: ProposalConfig | None = None,
        region: np.ndarray | None = None,
        stream: Stream | None = None,
    ) -> tuple[np.ndarray, float]:
        """A validated frame's working frame (float32, model units; normalised when the model names an
        intensity normalisation, its statistics over ``region``, the frame's valid pixels, default
        :func:`~.valid.span_mask`, and ``stream``'s, which takes this frame's: :meth:`stream`) and its
        factor (:meth:`factor`)."""
        x, valid, f = self._units(image, config, region)
        norm = self.info.intensity
        if norm is None:
            return x, f
        return (
            norm.apply_uint8(x, valid, stream) if x.dtype == np.uint8 else norm.apply(x, valid, stream)
        ), f

    def _units(self, image: np.ndarray, config: ProposalConfig | None, region: np.ndarray | None):
        """What the normalisation takes: the working frame in model units (a uint8 frame of a 255-unit
        model at its own size as it is), its valid pixels (None without a normalisation) and factor."""
        h, w = image.shape
        f = self.factor(h, w, config)
        if self.info.intensity is None:
            return working_frame(image, self.info.full_scale, f), None, f
        valid = self.regions.region(image) if region is None else region
        if f == 1 and image.dtype == np.uint8 and self.info.full_scale == 255.0:
            return image, valid, f
        x = working_frame(image, self.info.full_scale, f)
        return x, block_mask(valid, f)[: x.shape[0], : x.shape[1]], f

    def _run(self, image: np.ndarray, config: ProposalConfig | None = None):
        """The first stage's network run alone, on the working frame (for timing, benchmarks/speed.py)."""
        return self.network._run(self.working(check_image(image), config)[0])

    def maps(self, image: np.ndarray) -> list[np.ndarray]:
        """Objectness maps per pyramid level of the frame at its own size (in model units, never
        downscaled), each float32 (K, rows, cols)."""
        image = check_image(image)
        x = to_units(image, self.info.full_scale)
        if self.info.intensity is not None:
            x = self.info.intensity.apply(x, self.regions.region(image))
        return self.network.maps(x)

    def scored_windows(
        self, image: np.ndarray, config: ProposalConfig | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Every window of the frame with its objectness: ((N, 4) boxes in the frame's pixels, (N,)
        scores). The boxes may be a cached table: do not write to them."""
        x, f = self.working(check_image(image), config)
        boxes, scores = self.first.scored_windows(x)
        return to_frame(boxes, f), scores

    def region(self, image: np.ndarray, geometry: FanGeometry | None = None) -> np.ndarray:
        """The frame's valid region (runtime/valid.py): bool (H, W), do not write to it."""
        return self.regions.region(check_image(image), geometry)

    def propose(
        self,
        image: np.ndarray,
        config: ProposalConfig | None = None,
        geometry: FanGeometry | None = None,
        region: np.ndarray | None = None,
        stream: Stream | None = None,
    ) -> Proposals:
        """The frame's proposals, best first. ``geometry``: the frame's fan (its valid region is then
        the polar hull of its non-zero pixels, and its apex says which way range runs); ``region``: a
        bool (H, W) valid region given outright (e.g. ``FanMap.mask``); ``stream``: the intensity
        stream of the sonar or recording the frame belongs to (:meth:`stream`; None: the frame's own
        statistics), fed the frames in order. With ``config.fan_only`` no
        proposal centred outside the valid region is returned: the windows centred outside are dropped
        before the ranking, so the best ``top_k`` inside come back; a frame without a valid pixel gives
        none. With ``config.range_down`` (None: as the geometry's apex says) the frame is flipped top
        to bottom before the network and the boxes flipped back (``Proposals.range_down``). Where the
        valid region is known (fan only, or a normalised model) the frame runs on the region's bounding
        box grown by :data:`CROP_MARGIN` (runtime/valid.py ``fan_crop``) where that is smaller than the
        frame, its boxes moved back: a black canvas around the fan neither lowers the working
        resolution nor adds windows."""
        cfg = config or self.default_config()
        image = check_image(image)
        part = self._prepare(image, cfg, geometry, region)
        if part is None:  # fan only, and not a valid pixel
            down = range_runs_down(cfg.range_down, geometry, image.shape[0])
            return Proposals(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), down)
        sub, moved, valid, window, down, (x0, y0) = part
        p = self._propose(sub, cfg, moved, valid, window, down, stream)
        if x0 == y0 == 0:  # not cropped, or only at the bottom and right: the boxes as they are
            return p
        shift = np.array([x0, y0, x0, y0], np.float32)
        return Proposals(np.ascontiguousarray(p.boxes + shift), p.scores, down)

    def observe(
        self,
        image: np.ndarray,
        config: ProposalConfig | None = None,
        geometry: FanGeometry | None = None,
        region: np.ndarray | None = None,
        stream: Stream | None = None,
    ) -> None:
        """Give ``stream`` this frame's statistics as :meth:`propose` with the same arguments would,
        without proposing: a stream's earlier frames whose proposals are not wanted (sonar-batch's
        chunks start so). Nothing to do without a normalisation or a stream."""
        norm = self.info.intensity
        if norm is None or stream is None:
            return
        cfg = config or self.default_config()
        part = self._prepare(check_image(image), cfg, geometry, region)
        if part is not None:
            sub, _, valid, _, down, _ = part
            if down:
                sub, valid = sub[::-1], valid[::-1]
            x, v, _ = self._units(sub, cfg, valid)
            norm.observe(x, v, stream)

    def _prepare(self, image: np.ndarray, cfg: ProposalConfig, geometry: FanGeometry | None, region):
        """The part of the frame the network sees and what goes with it: ``(part, its geometry, its
        valid region (None where not needed), polar window, range down, (x0, y0) of the part)``;
        None for a fan-only frame without a valid pixel."""
        down = range_runs_down(cfg.range_down, geometry, image.shape[0])
        valid, window = None, None
        if not (cfg.fan_only or self.info.intensity is not None):
            return image, geometry, valid, window, down, (0, 0)
        if region is not None:
            valid = region
        elif geometry is not None:
            valid, window = self.regions.hull(image, geometry)
        else:
            valid = span_mask(image)
        if valid.shape != image.shape:
            raise ImageError(f"valid region of shape {valid.shape} for a frame of shape {image.shape}")
        if cfg.fan_only and not valid.any():
            return None
        crop = self._crop(valid, cfg)
        if crop is None:
            return image, geometry, valid, window, down, (0, 0)
        y0, y1, x0, x1 = crop
        moved = None  # the same fan in the part's pixels (its polar window is the frame's)
        if geometry is not None:
            moved = replace(geometry, apex_x=geometry.apex_x - x0, apex_y=geometry.apex_y - y0)
        sub, sub_valid = (np.ascontiguousarray(a[y0:y1, x0:x1]) for a in (image, valid))
        return sub, moved, sub_valid, window, down, (x0, y0)

    def _crop(self, valid: np.ndarray, cfg: ProposalConfig) -> tuple[int, int, int, int] | None:
        """``fan_crop`` of the valid region, aligned to the coarsest pyramid level's cells at the
        crop's own working factor (a corner aligned to ``align`` moved down to ``align * f`` is where
        aligning to ``align * f`` at once puts it: the region is scanned once)."""
        w = self.info.windows
        align = w.stride * round(1 / min(w.scales))
        crop = fan_crop(valid, CROP_MARGIN, align)
        if crop is None:
            return None
        y0, y1, x0, x1 = crop
        a = align * max(1, int(self.factor(y1 - y0, x1 - x0, cfg)))  # upsampled: align itself will do
        y0, x0 = y0 // a * a, x0 // a * a
        return None if (y0, y1, x0, x1) == (0, valid.shape[0], 0, valid.shape[1]) else (y0, y1, x0, x1)

    def _propose(
        self,
        image: np.ndarray,
        cfg: ProposalConfig,
        geometry: FanGeometry | None,
        valid: np.ndarray | None,
        window,
        down: bool,
        stream: Stream | None = None,
    ) -> Proposals:
        """:meth:`propose` once the valid region and the range direction are known."""
        h = image.shape[0]
        if down:
            image, valid = image[::-1], None if valid is None else valid[::-1]
        x, f = self.working(image, cfg, valid, stream)
        boxes, scores = self.first.scored_windows(x)
        test = None
        if cfg.fan_only:
            test = FanTest(valid, geometry, window, h if down else None)  # type: ignore[arg-type]
            inside = self._inside.get(test, boxes, f)
            idx = inside[candidates(scores[inside], cfg)]
        else:
            idx = candidates(scores, cfg)
        r = cfg.rescore if self.second is not None else 0
        if self.second is None or r == 0:
            p = _suppress(boxes[idx], scores[idx], cfg, self.suppress)
        elif (
            test is None
        ):  # keep at least the best r for the second stage, which re-ranks them and cuts to top_k
            kept = _suppress(boxes[idx], scores[idx], replace(cfg, top_k=_widen(cfg.top_k, r)), self.suppress)
            p = self.second.rescore(x, kept, cfg)
        else:
            p = self._rescore_inside(x, f, boxes[idx], scores[idx], cfg, test, _widen(cfg.top_k, r))
        out = to_frame(p.boxes, f)
        if down:
            out = flip_boxes(out, h)
        return Proposals(np.ascontiguousarray(out, np.float32), p.scores, down)

    def _rescore_inside(self, x, f, boxes, scores, cfg: ProposalConfig, test, wide: int | None) -> Proposals:
        """Fan only with a second stage: refined boxes may move out of the fan, and those are dropped.
        The second stage answers for the best ``wide`` NMS survivors; where fewer than ``top_k`` of its
        answers stay inside and NMS had more to give, it answers again for twice as many (greedy NMS's
        first ``wide`` of those are the same), and the best ``top_k`` inside are kept."""
        assert self.second is not None
        for n in (wide, None if wide is None else 2 * wide):
            kept = _suppress(boxes, scores, replace(cfg, top_k=n), self.suppress)
            p = self.second.rescore(x, kept, replace(cfg, top_k=None))
            keep = np.flatnonzero(test(to_frame(p.boxes, f)))
            if n is None or cfg.top_k is None or len(keep) >= cfg.top_k or len(kept) < n:
                break
        keep = keep[: cfg.top_k]
        return Proposals(p.boxes[keep], p.scores[keep])

    def objectness_map(self, image: np.ndarray, config: ProposalConfig | None = None) -> np.ndarray:
        """Per-pixel objectness for display: each level's best shape, upsampled bilinearly to the frame
        (cell centres at their window centres), then the maximum over levels. float32 (H, W)."""
        h, w = check_image(image).shape
        x, f = self.working(image, config)
        w_cfg = self.info.windows
        out = np.zeros((h, w), np.float32)
        for lv, m in enumerate(self.network.maps(x)):
            best = m.max(axis=0)  # (rows, cols)
            if best.size == 0:
                continue
            ys = to_frame(w_cfg.centres(best.shape[0], lv), f)
            xs = to_frame(w_cfg.centres(best.shape[1], lv), f)
            out = np.maximum(out, bilinear(best, ys, xs, h, w))
        return out
