"""Fixtures of the benchmark smoke tests: each tool of benchmarks/ run as a real process from the repo
root on tiny inputs, checked for the figures it promises (rows, columns, finite numbers), never for
how fast anything was."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
N = r"(-?[\d.]+|nan|-?inf)"  # one printed figure; nan and inf match so that the finiteness check sees them


@dataclass
class ToolRun:
    rc: int
    out: str
    err: str

    def figures(self, pattern: str) -> list[float]:
        """The figures (the groups) of the first stdout line matching ``pattern`` (``{N}`` is a figure),
        each a finite number."""
        m = re.search(pattern.replace("{N}", N), self.out, re.MULTILINE)
        assert m, f"no line matching {pattern!r} in:\n{self.out}\n{self.err}"
        values = [float(g) for g in m.groups()]
        assert all(math.isfinite(v) for v in values), m.group(0)
        return values


@pytest.fixture(scope="session")
def bench():
    """``bench(tool, *args, rc=0)``: run benchmarks/<tool>.py from the repo root; its exit status must be ``rc``."""

    def run(tool: str, *args: str, rc: int = 0, timeout: float = 120) -> ToolRun:
        done = subprocess.run(
            [sys.executable, str(REPO / "benchmarks" / f"{tool}.py"), *args],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        assert done.returncode == rc, f"exit status {done.returncode}:\n{done.stdout}\n{done.stderr}"
        return ToolRun(done.returncode, done.stdout, done.stderr)

    return run
