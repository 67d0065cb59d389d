# Sourced by demo.sh and test.sh: create .venv and install the CPU build of torch into it first
# (an unpinned torch would pull a multi-GB CUDA build).
python3 -m venv .venv
. .venv/bin/activate
python -m pip install --quiet --upgrade pip
python -m pip install --quiet "torch==2.13.0" $( [ -d /opt/wheels ] && echo --find-links /opt/wheels )
