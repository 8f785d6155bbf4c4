"""Reordering the samples of an ARIS frame recorded as the sonar sends them (``ReorderedSamples`` = 0).

Facts from Sound Metrics' integration SDK (SoundMetrics/aris-integration-sdk,
``common/code/Reordering/Reorder.cpp``, MIT licence; the SDK's test vectors are in
tests/data/aris_reorder/): a raw frame holds its pings one after the other; each ping, for each range
sample, 16 bytes, one per receiver channel. Channel ``c`` of ping ``p`` is beam
``CHANNEL_GROUP[c] * pings + p`` of the reordered frame (sample-major, beam-minor, as every ``.aris``
file Sound Metrics' tools write). The SDK defines the pings per frame of four ping modes only;
frames of the other modes that are not reordered are refused (aris_headers.py).
"""

from __future__ import annotations

import numpy as np

__all__ = ["CHANNEL_GROUP", "PINGS_PER_FRAME", "reorder"]

CHANNELS = 16  # receiver channels per ping
CHANNEL_GROUP = (10, 2, 14, 6, 8, 0, 12, 4, 11, 3, 15, 7, 9, 1, 13, 5)  # channel -> group of `pings` beams
PINGS_PER_FRAME = {1: 3, 3: 6, 6: 4, 9: 8}  # ping mode -> pings (beams = 16 x pings)
_GROUP = np.array(CHANNEL_GROUP)  # the index, made once


def reorder(raw: np.ndarray, ping_mode: int, samples_per_beam: int) -> np.ndarray:
    """The (samples_per_beam, beams) uint8 samples of a raw frame's ``raw`` bytes (module docstring);
    ValueError if the ping mode has no known reordering or the size does not match."""
    pings = PINGS_PER_FRAME.get(int(ping_mode))
    if pings is None:
        raise ValueError(f"ping mode {ping_mode} has no known sample reordering")
    n = pings * CHANNELS * samples_per_beam
    if raw.size != n:
        raise ValueError(f"{raw.size} samples, ping mode {ping_mode} x {samples_per_beam} needs {n}")
    by_ping = raw.reshape(pings, samples_per_beam, CHANNELS)  # [ping, sample, channel]
    out = np.empty((samples_per_beam, CHANNELS, pings), np.uint8)  # [sample, group, ping]
    out[:, _GROUP, :] = by_ping.transpose(1, 2, 0)
    return out.reshape(samples_per_beam, CHANNELS * pings)
