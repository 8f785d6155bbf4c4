"""The vehicle install: importing the runtime and protocol must load neither torch nor cv2."""

import json
import subprocess
import sys

CODE = """
import json, sys
import importlib, pkgutil
import sonar_proposals.protocol as P, sonar_proposals.runtime as R
mods = []
for pkg in (P, R):
    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
        if not m.name.endswith(".__main__"):  # running it would start the service
            mods.append(importlib.import_module(m.name).__name__)
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.synth import synth_frame
Engine().propose(synth_frame(0).image)  # a whole frame through the bundled model
heavy = sorted(m for m in ("torch", "cv2", "matplotlib", "tqdm", "onnx", "dask", "distributed", "pyarrow") if m in sys.modules)
top = sorted({m.split(".")[0] for m in sys.modules if not m.startswith("_")})
print(json.dumps({"heavy": heavy, "top": top, "mods": mods}))
"""


def test_runtime_and_protocol_import_no_heavy_packages():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=60, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["heavy"] == [], f"runtime/protocol imported {res['heavy']}"
    assert "numpy" in res["top"] and "onnxruntime" in res["top"]
    assert (
        "sonar_proposals.runtime.engine" in res["mods"] and "sonar_proposals.protocol.client" in res["mods"]
    )
    assert (
        "sonar_proposals.runtime.service.main" in res["mods"] and "sonar_proposals.protocol.v1" in res["mods"]
    )


def test_one_import_root():
    """No generic top-level packages: everything lives under sonar_proposals."""
    import importlib.util

    for name in ("runtime", "protocol", "export", "trainer"):
        spec = importlib.util.find_spec(f"sonar_proposals.{name}")
        assert spec is not None
    code = "import importlib.util as u; print([n for n in ('runtime','protocol','trainer','export') if u.find_spec(n)])"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True, cwd="/"
    )
    assert out.stdout.strip() == "[]"


LIGHT = """
import json, sys
import sonar_proposals.protocol, sonar_proposals.runtime
loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("zenoh", "onnxruntime") or m.startswith("sonar_proposals."))
from sonar_proposals.runtime import Engine, ProposalConfig, Proposals, PngFrames, load_model
print(json.dumps({"loaded": loaded, "engine": "sonar_proposals.runtime.engine" in sys.modules}))
"""


def test_importing_the_packages_loads_only_their_init():
    """``import sonar_proposals.protocol`` / ``.runtime`` load neither zenoh, onnxruntime nor the engine:
    the client, the session and the runtime's API are imported on first use of one of their names."""
    out = subprocess.run(
        [sys.executable, "-c", LIGHT], capture_output=True, text=True, timeout=60, check=True
    )
    res = json.loads(out.stdout.strip().splitlines()[-1])
    loaded = res["loaded"]
    assert [m for m in loaded if not m.startswith("sonar_proposals.protocol.")] == [
        "sonar_proposals.protocol",
        "sonar_proposals.runtime",
    ], loaded
    assert not {"sonar_proposals.protocol.client", "sonar_proposals.protocol.session"} & set(loaded)
    assert res["engine"]  # and the API is there once asked for
