"""Per-beam angles of every ARIS model and lens (package data ``aris_beams.txt``).

The angles are Sound Metrics' composite-lens beam tables (SoundMetrics/aris-file-sdk,
``beam-width-metrics/``, MIT licence; the source line is kept in the data file). They are stored in
the SDK's numbering and sign: beam 0 first, and beam 0 is the right-most (starboard) beam of the
recorded samples, at the table's most negative angle, so the tables' angles grow to port.
:func:`natural_bearings_deg` turns a table into the bearings of the samples in natural order (port
to starboard, clockwise-positive, as :class:`~sonar_proposals.protocol.FanGeometry` uses).

Beam cells for the fan are built from the centres (edges halfway between centres, see
:mod:`.fan`): for five tables these edges agree with the tables' own left/right edges within
0.002 deg; in ``ARIS_Telephoto_48`` the left/right columns do not tile (0.32 deg gaps, centres on
an edge) but its outer edges (+-7.487 deg) equal the midpoint rule's.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SourceError

__all__ = ["BeamTable", "beam_tables", "natural_bearings_deg", "table_name", "beams_from_ping_mode"]

DATA_FILE = Path(__file__).with_name("aris_beams.txt")

_PING_MODE_BEAMS = {1: 48, 2: 48, 3: 96, 4: 96, 5: 96, 6: 64, 7: 64, 8: 64, 9: 128, 10: 128, 11: 128, 12: 128}
_lock = threading.Lock()
_tables: dict[str, BeamTable] = {}


@dataclass(frozen=True, eq=False)
class BeamTable:
    """One SDK beam table: float64 (n,) centre, left and right angles (deg), beam 0 first."""

    name: str
    center: np.ndarray
    left: np.ndarray
    right: np.ndarray

    @property
    def beams(self) -> int:
        return int(self.center.size)


def beams_from_ping_mode(ping_mode: int) -> int | None:
    """Beam count of an ARIS ping mode (1..12), None for an unknown mode."""
    return _PING_MODE_BEAMS.get(int(ping_mode))


def table_name(beams: int, large_lens: bool) -> str | None:
    """Name of the table for ``beams`` beams with or without the telephoto lens, None if none exists.

    48 beams: ARIS 1200/1800; 96: ARIS 1800; 64 and 128: ARIS 3000 (no telephoto table).
    """
    if large_lens:
        return {48: "ARIS_Telephoto_48", 96: "ARIS_Telephoto_96"}.get(beams)
    return {48: "ARIS1800_1200_48", 96: "ARIS1800_96", 64: "ARIS3000_64", 128: "ARIS3000_128"}.get(beams)


def _parse(path: Path) -> dict[str, BeamTable]:
    cols: dict[str, dict[str, np.ndarray]] = {}
    for n, line in enumerate(path.read_text(encoding="ascii").splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < 3 or parts[1] not in ("center", "left", "right"):
            raise SourceError(f"{path}: line {n}: expected '<table> <center|left|right> <angles...>'")
        try:
            cols.setdefault(parts[0], {})[parts[1]] = np.array([float(v) for v in parts[2:]])
        except ValueError:
            raise SourceError(f"{path}: line {n}: angles must be numbers") from None
    tables = {}
    for name, c in cols.items():
        if set(c) != {"center", "left", "right"} or len({a.size for a in c.values()}) != 1:
            raise SourceError(f"{path}: table {name} needs center, left and right rows of equal length")
        if not (np.diff(c["center"]) > 0).all():
            raise SourceError(f"{path}: table {name}: centres must increase")
        tables[name] = BeamTable(name, c["center"], c["left"], c["right"])
    return tables


def beam_tables() -> dict[str, BeamTable]:
    """All shipped tables by name (read once)."""
    with _lock:
        if not _tables:
            _tables.update(_parse(DATA_FILE))
        return dict(_tables)


def natural_bearings_deg(table: BeamTable) -> np.ndarray:
    """Bearings (deg, clockwise-positive, increasing) of the sample columns in natural order.

    Natural column ``j`` is SDK beam ``n - 1 - j``; the SDK's angles grow to port, so the bearing
    is the negated table angle: ``bearing[j] = -center[n - 1 - j]``.
    """
    return -table.center[::-1].copy()
