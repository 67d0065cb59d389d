#!/usr/bin/env bash
# Install torchcotan into .venv and run the main job on MESH (default: the bundled spot):
# statistics, spectral features into out/features/, and a picture into out/torchcotan.png.
set -euo pipefail
# the arguments that name existing files or folders are made absolute first: the script works
# from the repository root, and a MESH given relative to the caller's folder must still be found
args=()
for arg in "$@"; do
    if [ -e "$arg" ]; then
        arg="$(cd "$(dirname -- "$arg")" && pwd)/$(basename -- "$arg")"
    fi
    args+=("$arg")
done
cd "$(dirname "$0")/.."
. scripts/_venv.sh
python -m pip install --quiet -e .
# numba's kernels into their disk cache once, so that no later call waits for a compiler
torchcotan compile --quiet
mkdir -p out
# ${args[@]+...}: an empty array under `set -u` (bash < 4.4 calls it unbound)
torchcotan info ${args[@]+"${args[@]}"}
torchcotan features ${args[@]+"${args[@]}"} --out out/features
torchcotan render ${args[@]+"${args[@]}"} --out out/torchcotan.png
