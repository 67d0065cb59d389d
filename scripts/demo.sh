#!/usr/bin/env bash
# Install torchcotan into .venv and run the main job on MESH (default: the bundled spot).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/_venv.sh
python -m pip install --quiet -e .
torchcotan info "$@"
