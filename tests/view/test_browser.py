"""The page in a real browser: headless Chromium (Debian's; .ci/run installs it) loads the page of a real
``sonar-view`` fed by a real ``sonar-proposald --demo``; the boxes the page drew (its own state,
``window.sonarView.drawn``) are the best N of the ProposalSet the service published for that seq.

The screenshot goes to the test's temp folder; with ``SONAR_VIEW_SCREENSHOT=PATH`` it is also copied
there (how docs/figures/view-page.png is made).
"""

from __future__ import annotations

import os
import shutil
import threading

import numpy as np
import pytest
from sonar_proposals.view.headless import Browser, find_chromium
from view_helpers import free_port, wait_for

pytestmark = pytest.mark.zenoh
SHOW = 5


@pytest.fixture
def chromium():
    exe = find_chromium()
    if exe is None:
        pytest.skip("no chromium on PATH (apt-get install chromium; .ci/run installs it)")
    return exe


def test_page_draws_the_best_boxes_of_the_proposal_set(view_spawn, chromium, tmp_path):
    import zenoh
    from sonar_proposals.protocol.client import ProposalSubscriber
    from sonar_proposals.protocol.session import make_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    svc = view_spawn.service("--demo", "--demo-rate", "5", "-l", endpoint)
    view = view_spawn.view(endpoint, "--http", "0", "--show", str(SHOW))
    sets, lock = {}, threading.Lock()

    def keep(ps):
        with lock:
            sets[ps.seq] = ps
            for old in [s for s in sets if s < ps.seq - 200]:
                del sets[old]

    session = zenoh.open(make_config(mode="peer", connect=[endpoint], no_multicast_scouting=True))
    sub = ProposalSubscriber(session, "demo", callback=keep)
    try:
        wait_for(lambda: sets, 60, "a ProposalSet from the service")
        with Browser(chromium) as b:
            b.navigate(view.url)
            ready = "sonarView.drawnCount >= 2 && sonarView.drawn.hasImage && sonarView.status"
            b.wait_for(f"window.sonarView && {ready} && sonarView.status.services.length > 0", 60)
            drawn = b.evaluate("sonarView.drawn")
            b.screenshot(tmp_path / "page.png")
    finally:
        sub.close()
        session.close()
    with lock:
        ps = sets[drawn["seq"]]
    assert drawn["sonar"] == "demo" and drawn["count"] == len(ps) > SHOW
    assert drawn["boxes"] == ps.boxes[:SHOW].astype(np.float64).tolist()
    assert drawn["scores"] == ps.scores[:SHOW].astype(np.float64).tolist()
    assert drawn["hasImage"] and drawn["scale"] == 1.0
    assert (drawn["canvasWidth"], drawn["canvasHeight"]) == (320, 480)  # the demo's frames, full size
    assert drawn["geometry"]["metres_per_pixel"] > 0
    assert (tmp_path / "page.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if os.environ.get("SONAR_VIEW_SCREENSHOT"):
        shutil.copyfile(tmp_path / "page.png", os.environ["SONAR_VIEW_SCREENSHOT"])
    assert svc.alive() and view.proc.alive()
