#!/usr/bin/env bash
# Install what the tests need into .venv and run them (the README's test command; CI runs this too).
# torch is pinned to 2.13.0 in the extras: pip takes the local CPU wheel, never a CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e . -e "./tools[dev]"  # the vehicle package and the shore tools (tools/pyproject.toml)
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/python -m mypy protocol runtime
.venv/bin/python -m pytest -q "$@"
