"""The shipped ARIS beam-angle tables: equal to the SDK's headers, selection, sign and cell edges."""

from __future__ import annotations

import re

import numpy as np
import pytest
from sonar_proposals.runtime.sources.aris_beams import (
    DATA_FILE,
    beam_tables,
    beams_from_ping_mode,
    natural_bearings_deg,
    table_name,
)
from sonar_proposals.runtime.sources.fan import cell_edges

ROW = re.compile(r"^\s*DEFINE_BEAMWIDTH3\(\s*(\d+)\s*,\s*(\S+)\s*,\s*(\S+)\s*,\s*(\S+)\s*\)", re.M)
NAMES = [
    "ARIS1800_1200_48",
    "ARIS1800_96",
    "ARIS3000_128",
    "ARIS3000_64",
    "ARIS_Telephoto_48",
    "ARIS_Telephoto_96",
]


def test_tables_equal_the_sdk_headers(aris_ref):
    headers = sorted((aris_ref / "beam-widths").glob("BeamWidths_*.h"))
    assert [h.stem.removeprefix("BeamWidths_") for h in headers] == NAMES
    tables = beam_tables()
    assert sorted(tables) == NAMES
    for h in headers:
        rows = ROW.findall(h.read_text())
        t = tables[h.stem.removeprefix("BeamWidths_")]
        assert [int(r[0]) for r in rows] == list(range(t.beams))
        for col, got in ((1, t.center), (2, t.left), (3, t.right)):
            np.testing.assert_array_equal(got, [float(r[col]) for r in rows])


def test_data_file_names_its_source_and_licence():
    head = DATA_FILE.read_text().splitlines()[:5]
    assert any("SoundMetrics/aris-file-sdk" in line for line in head)
    assert any("MIT licence" in line for line in head)


def test_table_selection_and_ping_modes():
    assert [beams_from_ping_mode(p) for p in (1, 2, 3, 5, 6, 8, 9, 12)] == [48, 48, 96, 96, 64, 64, 128, 128]
    assert beams_from_ping_mode(0) is None and beams_from_ping_mode(13) is None
    assert table_name(48, True) == "ARIS_Telephoto_48" and table_name(48, False) == "ARIS1800_1200_48"
    assert table_name(96, True) == "ARIS_Telephoto_96" and table_name(96, False) == "ARIS1800_96"
    assert table_name(64, False) == "ARIS3000_64" and table_name(128, False) == "ARIS3000_128"
    assert table_name(64, True) is None and table_name(32, False) is None


def test_natural_bearings_negate_the_reversed_table():
    t = beam_tables()["ARIS1800_96"]  # the one asymmetric table: centres -13.749 .. 13.8759
    b = natural_bearings_deg(t)
    assert b[0] == -t.center[-1] and b[-1] == -t.center[0] == 13.749
    assert (np.diff(b) > 0).all()


@pytest.mark.parametrize("name", NAMES)
def test_midpoint_cells_match_the_tables_edges(name):
    t = beam_tables()[name]
    edges = cell_edges(t.center, name)
    # Outer edges: exactly the tables' outermost edges (within the tables' 4-digit rounding).
    assert edges[0] == pytest.approx(t.left[0], abs=0.002) and edges[-1] == pytest.approx(
        t.right[-1], abs=0.002
    )
    if name == "ARIS_Telephoto_48":
        # Its left/right columns do not tile (gap of 0.32 deg at the boresight: -0.160 .. 0.160), so
        # only the outward edge of each beam is comparable: left on the negative side, right on the positive.
        neg = t.center < 0
        np.testing.assert_allclose(edges[:-1][neg], t.left[neg], atol=0.005)
        np.testing.assert_allclose(edges[1:][~neg], t.right[~neg], atol=0.005)
        assert edges[24] == 0.0
    else:
        np.testing.assert_array_equal(t.left[1:], t.right[:-1])  # these tables tile
        np.testing.assert_allclose(edges[1:-1], t.right[:-1], atol=0.002)
