"""A fixed Gaussian in front of a backbone (``ModelConfig.smooth``): the speckle of a sonar whose pixels
are noisier than the water tank's averaged before the first convolution learns anything of it.

The first 3x3 convolution of a smoothed backbone (:class:`SmoothedConv`) runs with its kernel composed
with the Gaussian, a ``(3 + 2r) x (3 + 2r)`` kernel computed from the learnt 3x3 one: the same as
smoothing the input first (zeros beyond its edge) except in the outermost ``r`` pixels, and the same
computation in training, in the exported graph and in onnxruntime. Nothing new is learnt or stored:
the state dict keeps the 3x3 weight, so an unsmoothed model's weights load into a smoothed one.
"""

from __future__ import annotations

import math

import torch
from torch import nn

MAX_SMOOTH = 3.0  # sigma, pixels


def gaussian_taps(sigma: float) -> torch.Tensor:
    """The 1-D Gaussian of ``sigma`` pixels, cut at ``r = ceil(2 sigma)`` either side, summing to 1."""
    r = math.ceil(2.0 * sigma)
    k = torch.arange(-r, r + 1, dtype=torch.float64)
    w = torch.exp(-(k**2) / (2.0 * sigma**2))
    return (w / w.sum()).float()


class SmoothedConv(nn.Conv2d):
    """A 3x3 convolution of the input smoothed by a Gaussian of ``sigma``: stride 1 with one pixel of
    zeros around (``stride=1``, as ``Conv2d(..., 3, padding=1)``), or stride 2 with one row and
    column of zeros before the input and none after (``stride=2``, as export/networks.py
    ``StrideConv``), the Gaussian's radius of zeros added to both."""

    def __init__(self, c_in: int, c_out: int, sigma: float, stride: int = 1):
        super().__init__(c_in, c_out, 3, stride=stride, padding=0)
        if sigma <= 0 or stride not in (1, 2):
            raise ValueError(
                f"a smoothed convolution needs sigma > 0 and stride 1 or 2, got {sigma}, {stride}"
            )
        self.sigma = float(sigma)
        taps = gaussian_taps(sigma)
        self.radius = (taps.numel() - 1) // 2
        self.register_buffer("taps", torch.outer(taps, taps)[None, None], persistent=False)

    def kernel(self) -> torch.Tensor:
        """The composed kernel (out, in, 3 + 2r, 3 + 2r): every 3x3 slice spread by the Gaussian."""
        r, (o, i, k, _) = self.radius, self.weight.shape
        w = nn.functional.pad(self.weight.reshape(o * i, 1, k, k), (r, r, r, r))
        return nn.functional.conv2d(w, self.taps, padding=r).reshape(o, i, k + 2 * r, k + 2 * r)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        r = self.radius
        pads = (1 + r, r, 1 + r, r) if self.stride[0] == 2 else (1 + r,) * 4
        return nn.functional.conv2d(nn.functional.pad(x, pads), self.kernel(), self.bias, self.stride)
