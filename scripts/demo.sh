#!/usr/bin/env bash
# Install torchcotan into .venv and run the main job on MESH (default: the bundled spot):
# statistics, spectral features into out/features/, and a picture into out/torchcotan.png.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/_venv.sh
python -m pip install --quiet -e .
mkdir -p out
torchcotan info "$@"
torchcotan features "$@" --out out/features
torchcotan render "$@" --out out/torchcotan.png
