#!/usr/bin/env bash
# Install torchcotan with its test extras into .venv (CPU torch first), then ruff, mypy and pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
. .venv/bin/activate
python -m pip install --quiet --upgrade pip
# the CPU build of torch first: an unpinned torch would pull a multi-GB CUDA build
python -m pip install --quiet "torch==2.13.0" $( [ -d /opt/wheels ] && echo --find-links /opt/wheels )
python -m pip install --quiet -e ".[test]"
ruff check torchcotan tests benchmarks
ruff format --check torchcotan tests benchmarks
mypy
python -m pytest -q "$@"
