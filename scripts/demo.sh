#!/usr/bin/env bash
# Install torchcotan into .venv (CPU torch first) and run the main job on MESH (default: bundled spot).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
. .venv/bin/activate
python -m pip install --quiet --upgrade pip
python -m pip install --quiet "torch==2.13.0" $( [ -d /opt/wheels ] && echo --find-links /opt/wheels )
python -m pip install --quiet -e .
torchcotan info "$@"
