"""The subscriber example at the top of docs/SERVICE.md and in README.md, run as written against a real
``sonar-proposald --demo`` on 127.0.0.1 (only its endpoint changed to a free port)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
DOC_ENDPOINT = "tcp/127.0.0.1:7447"


def python_block(path: Path, after: str) -> str:
    """The first ```python block of ``path`` after the line ``after`` ("" for the file's first)."""
    text = path.read_text()
    start = text.index(after) if after else 0
    m = re.compile(r"^```python\n(.*?)^```$", re.S | re.M).search(text, start)
    assert m, f"no python block in {path.name} after {after!r}"
    return m.group(1)


def examples() -> dict[str, str]:
    return {
        "SERVICE.md": python_block(ROOT / "docs" / "SERVICE.md", ""),
        "README.md": python_block(ROOT / "README.md", "### Reading the proposals from Python"),
    }


def test_the_two_copies_are_the_same_short_subscriber():
    service, readme = examples().values()
    assert service == readme and len(service.splitlines()) <= 10
    assert DOC_ENDPOINT in service and "FramePublisher" not in service  # only subscribes


@pytest.mark.zenoh
@pytest.mark.timeout(120)
def test_the_example_prints_the_demo_proposals_and_who_answered(svc_spawn, tmp_path):
    endpoint = f"tcp/127.0.0.1:{svc_spawn.free_port()}"
    flags = f"--demo -l {endpoint} --no-multicast-scouting --service-id svc-doc"
    daemon = svc_spawn.python("sonar_proposals.runtime.service", *flags.split(), name="daemon")
    runs = []
    for name, code in examples().items():
        script = tmp_path / f"example-{name.replace('.', '-')}.py"
        script.write_text(code.replace(DOC_ENDPOINT, endpoint))
        runs.append(svc_spawn.python(str(script), name=script.stem))
    line = re.compile(r"^demo seq=(\d+): (\d+) proposals by svc-doc, best (\d\.\d\d)( \d\.\d\d){2}$", re.M)
    for run in runs:
        got = svc_spawn.wait_for(
            lambda run=run: len(line.findall(run.out())) >= 3 or not (run.alive() and daemon.alive()),
            90,
            f"three proposal lines from {run.name}",
        )
        assert got is True, (run.err()[-2000:], daemon.err()[-2000:])
        found = line.findall(run.out())
        seqs = [int(seq) for seq, *_ in found]
        assert seqs == sorted(seqs) and all(int(n) == 100 for _, n, *_ in found)
