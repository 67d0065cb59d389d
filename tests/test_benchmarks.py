"""The benchmarks run (in their --quick form) and their comparisons hold; no timing is asserted.

Needs the SHREC07 meshes and the surfaces of ../shared/data (skipped without them).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared" / "data"

pytestmark = pytest.mark.skipif(
    not (SHARED / "shrec07").is_dir() or not (SHARED / "surfaces").is_dir(),
    reason="needs ../shared/data (SHREC07 and the surfaces)",
)


def test_bench_operators_quick() -> None:
    pytest.importorskip("potpourri3d")
    pytest.importorskip("skfem")
    pytest.importorskip("tetgen")
    pytest.importorskip("fast_simplification")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_operators.py"), "--quick", "--threads"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    # one row per mesh group: SHREC07, a 5k surface and a 5k tet mesh, both sides timed
    rows = re.findall(
        r"^(SHREC07|surface \d+|tets \d+)\s+(\d+)\s+(\d+)\s+16\s+([\d.]+)\s+([\d.]+)", out, re.M
    )
    assert [r[0].split()[0] for r in rows] == ["SHREC07", "surface", "tets"], out
    assert int(rows[0][1]) == 6
    for _, _, verts, base, ours in rows:
        assert int(verts) > 0 and float(base) > 0 and float(ours) > 0
    for label in ("surface", "tets"):  # about 5000 vertices (within the generator's 10%)
        size = int(next(r[2] for r in rows if r[0].startswith(label)))
        assert 4000 <= size <= 6000, out
    # the eigenvalues of both sides agreed (the script exits non-zero otherwise)
    assert re.search(r"eigenvalues agree to [\d.e+-]+", out), out
    assert re.search(r"threads: 6 meshes, k = 16: 1 thread [\d.]+ s, 2 threads [\d.]+ s", out), out
