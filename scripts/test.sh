#!/usr/bin/env bash
# Install torchcotan with its test extras into .venv, then run ruff, mypy and pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/_venv.sh
python -m pip install --quiet -e ".[test]"
ruff check torchcotan tests benchmarks
ruff format --check torchcotan tests benchmarks
mypy
python -m pytest -q "$@"
