"""The package's layering: no import cycles, imports only point down, every module imports on
its own, and no public call changes torch's global settings."""

from __future__ import annotations

import ast
import fnmatch
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import torchcotan

PACKAGE = Path(torchcotan.__file__).parent

# Lowest first; a module may import modules of its own layer or of layers below it.
LAYERS = [
    ["_checks", "_backend", "_autograd", "kernels", "kernels.*", "topology", "meshes"],
    ["linalg", "linalg.*"],
    ["simplex_mesh", "operators"],
    ["functional", "functional.*", "packing"],
    ["nn", "nn.*", "cleaning"],
    ["io", "quality", "features", "render", "warmup", "cli", "__main__", "examples", "examples.*"],
]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py")) if _module_name(p)}


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _module_level_imports(name: str, path: Path) -> set[str]:
    """torchcotan modules (relative names) that ``name`` imports when it is executed."""
    tree = ast.parse(path.read_text())
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found: set[str] = set()

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, ast.If) and not _is_type_checking(node):
                visit(node.body)
                visit(node.orelse)
            elif isinstance(node, ast.Try):
                visit(node.body)
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.startswith("torchcotan."):
                        found.add(alias.name.removeprefix("torchcotan."))
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[: len(package) - (node.level - 1)] if node.level > 1 else package
                    target = ".".join([*base, *(node.module.split(".") if node.module else [])])
                elif node.module and node.module.startswith("torchcotan"):
                    target = node.module.removeprefix("torchcotan").lstrip(".")
                else:
                    continue
                names = [target] if node.module else []
                # "from . import nn" imports the submodule nn
                names += [f"{target}.{a.name}".lstrip(".") for a in node.names]
                found.update(n for n in names if n in modules)

    modules = _modules()
    visit(tree.body)
    # importing a.b.c executes the packages a and a.b first, unless the importer is inside them
    # (then they are already being imported: Python allows that)
    for target in list(found):
        parts = target.split(".")
        for i in range(1, len(parts)):
            parent = ".".join(parts[:i])
            if not (name == parent or name.startswith(parent + ".")):
                found.add(parent)
    found.discard(name)
    return {f for f in found if f in modules}


def _graph() -> dict[str, set[str]]:
    # the top-level package is the facade that re-exports everything; it is not a layer
    return {n: _module_level_imports(n, p) for n, p in _modules().items() if n}


def _layer(name: str) -> int:
    for i, patterns in enumerate(LAYERS):
        if any(fnmatch.fnmatchcase(name, p) for p in patterns):
            return i
    raise AssertionError(f"module torchcotan.{name} is in no layer of tests/test_layers.py")


def test_import_graph_has_no_cycle() -> None:
    graph = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycle = [*stack[stack.index(nxt) :], nxt]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def test_imports_only_point_down() -> None:
    wrong = [
        f"{a} (layer {_layer(a)}) imports {b} (layer {_layer(b)})"
        for a, targets in _graph().items()
        for b in targets
        if _layer(b) > _layer(a)
    ]
    assert not wrong, "imports that point up:\n" + "\n".join(sorted(wrong))


def test_the_checker_sees_imports() -> None:
    # guard against a checker that finds nothing: known edges must be in the graph
    graph = _graph()
    assert "simplex_mesh" in graph["functional.smoothing"]
    assert "linalg.pattern" in graph["simplex_mesh"]
    assert "kernels.numba_cpu" not in graph["simplex_mesh"]  # chosen at run time by _backend
    assert _layer("simplex_mesh") > _layer("linalg.cholesky")


def test_every_module_imports_alone_in_a_fresh_interpreter() -> None:
    names = sorted(f"torchcotan.{n}" if n else "torchcotan" for n in _modules())
    names = [n for n in names if not n.endswith("__main__")]
    script = textwrap.dedent(
        f"""
        import importlib, sys
        failed = []
        for name in {names!r}:
            for loaded in [m for m in sys.modules if m.split(".")[0] == "torchcotan"]:
                del sys.modules[loaded]
            try:
                importlib.import_module(name)
            except Exception as err:
                failed.append(f"{{name}}: {{type(err).__name__}}: {{err}}")
        print("\\n".join(failed))
        sys.exit(1 if failed else 0)
        """
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


_THREADS_SCRIPT = """
import sys
import torch
torch.set_num_threads({threads})
import numba
from threadpoolctl import threadpool_info
import torchcotan as tc
from torchcotan.meshes import kuhn_grid

blas = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]

def check(what):
    got = torch.get_num_threads()
    if got != {threads}:
        print(f"{{what}} changed torch's threads from {threads} to {{got}}")
        sys.exit(1)
    now = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]
    if now[: len(blas)] != blas:
        print(f"{{what}} changed BLAS threads from {{blas}} to {{now}}")
        sys.exit(1)

verts, tris = kuhn_grid(2, 40, jitter=0.2)
tets_v, tets = kuhn_grid(3, 8, jitter=0.2)
mesh = tc.SimplexMesh(tris); check("SimplexMesh")
tc.cotan_laplacian(verts, tris); check("cotan_laplacian")
tc.mass_matrix(tets_v, tets, "full"); check("mass_matrix")
v = tets_v.clone().requires_grad_(True)
tc.dirichlet_energy(v, tets, v).backward(); check("dirichlet_energy backward")
tc.simplex_volumes(v, tets).sum().backward(); check("simplex_volumes backward")
tc.laplacian_smoothing(verts, mesh, "implicit"); check("laplacian_smoothing")
ops = tc.compute_operators(verts, tris, k=16); check("compute_operators")
tc.laplacian_eigs(tets_v, tets, k=8); check("laplacian_eigs")
tc.robust_laplacian(verts, tris); check("robust_laplacian")
tc.nn.LearnedDiffusion(3)(torch.randn(verts.shape[0], 3, dtype=torch.float64), ops.to(dtype=torch.float64)); check("diffusion")
print("numba", numba.get_num_threads())
"""


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_public_calls_leave_torch_threads_alone(threads: int) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", _THREADS_SCRIPT.format(threads=threads)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    # numba's threads follow torch's (at most numba's own maximum, the number of cores)
    import numba

    expected = min(threads, numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
    assert f"numba {expected}" in proc.stdout


def test_readme_layout_matches_the_tree() -> None:
    root = PACKAGE.parent
    block = (root / "README.md").read_text().split("## Layout", 1)[1].split("```", 2)[1]
    listed: set[str] = set()
    parents: list[tuple[int, str]] = []
    for line in block.splitlines():
        if not line.strip():
            continue
        indent = len(line) - len(line.lstrip())
        names = line.strip().split("  ")[0]
        parents = [(i, p) for i, p in parents if i < indent]
        base = parents[-1][1] if parents else ""
        for name in names.split(", "):
            path = base + name
            assert (root / path).exists(), f"README's layout lists {path}, not in the tree"
            parts = path.rstrip("/").split("/")
            listed.update("/".join(parts[: i + 1]) for i in range(len(parts)))
        if names.endswith("/"):
            parents.append((indent, base + names))
    # every module and package of torchcotan is listed; a listed folder without listed
    # entries of its own (examples/classify/, data/) stands for its files
    expanded = {p.rsplit("/", 1)[0] for p in listed if "/" in p}
    missing = []
    for p in sorted(PACKAGE.rglob("*")):
        rel = str(p.relative_to(root))
        if "__pycache__" in p.parts or p.name in ("__init__.py", "py.typed"):
            continue
        if not (p.is_dir() or p.suffix == ".py") or rel in listed:
            continue
        parent = str(p.parent.relative_to(root))
        if parent in listed and parent not in expanded:
            continue
        missing.append(rel)
    assert not missing, f"not in README's layout: {missing}"
