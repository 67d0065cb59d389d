"""torchcotan.cleaning against brute-force loops, trimesh and constructed meshes, in any dimension n."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
import trimesh
from conftest import kuhn_mesh, random_simplices

import torchcotan as tc
from torchcotan.cleaning import (
    clean_mesh,
    normalize_volume,
    remove_duplicate_simplices,
    remove_small_pieces,
    remove_small_simplices,
    remove_unreferenced_vertices,
)
from torchcotan.topology import boundary_facets


# ----------------------------------------------------------------------------- references
def _volume(points: np.ndarray) -> float:
    """sqrt(det(E E^T)) / n!, E the edges from the first vertex."""
    e = points[1:] - points[0]
    return math.sqrt(max(float(np.linalg.det(e @ e.T)), 0.0)) / math.factorial(len(points) - 1)


def _volumes(verts: torch.Tensor, simplices: torch.Tensor) -> list[float]:
    v = verts.numpy()
    return [_volume(v[s]) for s in simplices.tolist()]


def _pieces(simplices: torch.Tensor) -> list[int]:
    """Union-find over the facets of exactly two simplices: the piece of every simplex."""
    owners: dict[tuple[int, ...], list[int]] = {}
    for i, s in enumerate(simplices.tolist()):
        for facet in itertools.combinations(sorted(s), len(s) - 1):
            owners.setdefault(facet, []).append(i)
    parent = list(range(simplices.shape[0]))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for group in owners.values():
        if len(group) == 2:
            parent[root(group[0])] = root(group[1])
    return [root(i) for i in range(simplices.shape[0])]


def _kept_pieces(verts: torch.Tensor, simplices: torch.Tensor, rel: float) -> list[bool]:
    vol = _volumes(verts, simplices)
    piece = _pieces(simplices)
    total: dict[int, float] = {}
    for p, v in zip(piece, vol, strict=True):
        total[p] = total.get(p, 0.0) + v
    return [total[p] >= rel * sum(vol) for p in piece]


def _holey_kuhn(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A Kuhn grid with a random half of its simplices gone: many pieces of all sizes."""
    verts, simplices = kuhn_mesh(n, k={1: 12, 2: 5, 3: 3, 4: 2}[n], jitter=0.3, seed=seed)
    gen = torch.Generator().manual_seed(seed)
    keep = torch.rand(simplices.shape[0], generator=gen) < 0.5
    return verts, simplices[keep]


# ----------------------------------------------------------------------------- small simplices
@pytest.mark.parametrize(("n", "m"), [(1, 2), (2, 2), (2, 3), (3, 3), (4, 4), (3, 5)])
def test_small_simplices_match_a_loop(n: int, m: int) -> None:
    verts, simplices = random_simplices(n, m, num=12, seed=n + m)
    # a degenerate simplex and a needle: a vertex of each moved onto (next to) another one
    verts = verts.clone()
    verts[simplices[0, 0]] = verts[simplices[0, 1]]
    verts[simplices[3, 0]] = verts[simplices[3, 1]] + 1e-9
    vol = _volumes(verts, simplices)
    for rel in (1e-6, 0.3, 1.0):  # not 0: whether a flat simplex is 0 or 1e-17 is roundoff
        kept, keep = remove_small_simplices(verts, simplices, rel)
        expected = [v > rel * sum(vol) / len(vol) for v in vol]
        assert keep.tolist() == expected
        torch.testing.assert_close(kept, simplices[torch.tensor(expected)])
    _, keep = remove_small_simplices(verts, simplices, 1e-6)
    assert not keep[0] and not keep[3]


def test_small_simplices_zero_removes_exactly_the_degenerate() -> None:
    verts = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [2.0, 0.0]], dtype=torch.float64)
    tris = torch.tensor([[0, 1, 2], [0, 1, 3], [1, 3, 0]])  # the last two are flat
    kept, keep = remove_small_simplices(verts, tris, 0.0)
    assert keep.tolist() == [True, False, False] and kept.tolist() == [[0, 1, 2]]
    empty = torch.zeros(0, 3, dtype=torch.int64)
    assert remove_small_simplices(verts, empty, 0.1)[0].shape == (0, 3)


# ----------------------------------------------------------------------------- pieces
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_pieces_match_union_find(n: int) -> None:
    verts, simplices = _holey_kuhn(n, seed=n)
    for rel in (0.0, 0.05, 0.2):
        kept, keep = remove_small_pieces(verts, simplices, rel)
        expected = _kept_pieces(verts, simplices, rel)
        assert keep.tolist() == expected
        torch.testing.assert_close(kept, simplices[torch.tensor(expected)])
    assert int(keep.sum()) < simplices.shape[0]  # the test means something: pieces went


def test_two_triangles_sharing_only_a_vertex_are_two_pieces() -> None:
    verts = torch.tensor(
        [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [-0.1, 0.0], [0.0, -0.1]], dtype=torch.float64
    )
    tris = torch.tensor([[0, 1, 2], [0, 3, 4]])  # areas 0.5 and 0.005, vertex 0 in both
    kept, keep = remove_small_pieces(verts, tris, 0.05)
    assert keep.tolist() == [True, False] and kept.tolist() == [[0, 1, 2]]
    assert remove_small_pieces(verts, tris, 0.001)[1].tolist() == [True, True]


def test_fin_on_a_non_manifold_edge_is_removed_and_the_surface_stays() -> None:
    sphere = trimesh.creation.icosphere(2)
    verts = torch.tensor(sphere.vertices)
    faces = torch.tensor(sphere.faces)
    a, b = (int(i) for i in faces[0, :2])
    tip = (verts[a] + verts[b]) / 2 + 1e-2 * (verts[a] + verts[b])
    verts = torch.cat([verts, tip[None]])
    fin = torch.tensor([[a, b, verts.shape[0] - 1]])  # edge ab now has three triangles
    kept, keep = remove_small_pieces(verts, torch.cat([faces, fin]), 1e-3)
    assert keep.tolist() == [True] * faces.shape[0] + [False]
    torch.testing.assert_close(kept, faces)


def test_pieces_match_trimesh_components() -> None:
    big = trimesh.creation.icosphere(2)
    small = trimesh.creation.icosphere(1, radius=0.1)
    small.vertices += big.vertices[0] - small.vertices[0]  # touching big at one vertex
    torus = trimesh.creation.torus(0.5, 0.1, major_sections=16, minor_sections=8)
    torus.vertices += [3.0, 0.0, 0.0]
    mesh = trimesh.util.concatenate([big, small, torus])
    mesh.merge_vertices()  # the touching vertex becomes one
    verts, faces = torch.tensor(mesh.vertices), torch.tensor(mesh.faces)
    components = trimesh.graph.connected_components(
        mesh.face_adjacency, nodes=np.arange(len(mesh.faces))
    )
    assert len(components) == 3
    area = mesh.area_faces
    for rel in (0.01, 0.1, 0.5):
        expected = np.zeros(len(mesh.faces), dtype=bool)
        for c in components:
            expected[c] = area[c].sum() >= rel * area.sum()
        assert remove_small_pieces(verts, faces, rel)[1].tolist() == expected.tolist()


def test_tiny_loose_tet_goes_an_attached_one_stays() -> None:
    verts, tets = kuhn_mesh(3, k=2)
    V = verts.shape[0]
    loose = torch.tensor([[5.0, 5, 5], [5.01, 5, 5], [5, 5.01, 5], [5, 5, 5.01]], dtype=verts.dtype)
    bottom = next(f for f in boundary_facets(tets) if bool((verts[f][:, 2] == 0).all()))
    apex = verts[bottom].mean(0) - torch.tensor([0.0, 0.0, 1e-3], dtype=verts.dtype)
    all_verts = torch.cat([verts, loose, apex[None]])
    tiny = torch.arange(V, V + 4)[None]  # a piece of its own
    attached = torch.cat([bottom, torch.tensor([V + 4])])[None]  # glued on a boundary facet
    kept, keep = remove_small_pieces(all_verts, torch.cat([tets, tiny, attached]), 1e-3)
    assert keep.tolist() == [True] * tets.shape[0] + [False, True]
    assert kept.shape == (tets.shape[0] + 1, 4)


# ----------------------------------------------------------------------------- vertices
@pytest.mark.parametrize("n", [1, 2, 3])
def test_unreferenced_vertices_and_the_index_map(n: int) -> None:
    verts, simplices = _holey_kuhn(n, seed=10 + n)
    new_verts, new_simplices, kept_index = remove_unreferenced_vertices(verts, simplices)
    referenced = sorted({i for s in simplices.tolist() for i in s})
    assert kept_index.tolist() == referenced
    torch.testing.assert_close(new_verts, verts[kept_index])
    torch.testing.assert_close(kept_index[new_simplices], simplices)
    assert int(new_simplices.max()) == new_verts.shape[0] - 1
    assert new_verts.shape[0] < verts.shape[0]
    # nothing to drop: the same mesh back
    again = remove_unreferenced_vertices(new_verts, new_simplices)
    torch.testing.assert_close(again[0], new_verts)
    torch.testing.assert_close(again[1], new_simplices)


# ----------------------------------------------------------------------------- normalisation
@pytest.mark.parametrize(("n", "m"), [(1, 3), (2, 2), (2, 3), (3, 3), (4, 4)])
def test_normalize_volume(n: int, m: int) -> None:
    verts, simplices = kuhn_mesh(n, k=2, jitter=0.2)
    if m > n:
        verts = torch.cat([verts, torch.zeros(verts.shape[0], m - n, dtype=verts.dtype)], 1)
    gen = torch.Generator().manual_seed(n)
    q, _ = torch.linalg.qr(torch.randn(m, m, dtype=verts.dtype, generator=gen))
    moved = 3.7 * verts @ q + torch.randn(m, dtype=verts.dtype, generator=gen)
    out, centre, scale = normalize_volume(moved, simplices)
    torch.testing.assert_close(float(tc.simplex_volumes(out, simplices).sum()), 1.0)
    mass = tc.mass_matrix(out, simplices).values()
    torch.testing.assert_close((mass[:, None] * out).sum(0), torch.zeros(m, dtype=out.dtype))
    torch.testing.assert_close(out, (moved - centre) / scale)
    volume = sum(_volumes(moved, simplices))
    torch.testing.assert_close(float(scale), volume ** (1 / n))
    # the same shape placed and scaled otherwise gives the same result up to the rotation
    reference, _, _ = normalize_volume(verts, simplices)
    torch.testing.assert_close(out, reference @ q)


def test_normalize_volume_is_differentiable() -> None:
    verts, tris = kuhn_mesh(2, k=2, jitter=0.2)
    verts = verts.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda v: normalize_volume(v, tris)[0], (verts,))


# ----------------------------------------------------------------------------- errors
def test_errors() -> None:
    verts, tris = kuhn_mesh(2, k=1)
    with pytest.raises(ValueError, match=r"rel_volume must be finite and >= 0, got -0.1"):
        remove_small_simplices(verts, tris, -0.1)
    with pytest.raises(ValueError, match=r"rel_volume must be finite and >= 0, got nan"):
        remove_small_pieces(verts, tris, float("nan"))
    with pytest.raises(TypeError, match=r"rel_volume must be a float, got str"):
        remove_small_pieces(verts, tris, "0.1")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"verts must have shape \(V, m\), got \(1, 4, 2\)"):
        remove_small_simplices(verts[None], tris, 0.1)
    with pytest.raises(
        ValueError, match=r"simplices index out of range: expected values in \[0, 4\)"
    ):
        remove_small_pieces(verts, tris + 1, 0.1)
    with pytest.raises(ValueError, match=r"simplices index out of range"):
        remove_unreferenced_vertices(verts, tris + 1)
    with pytest.raises(TypeError, match=r"verts must be a torch.Tensor, got list"):
        normalize_volume(verts.tolist(), tris)  # type: ignore[arg-type]
    flat = torch.zeros(4, 2, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"the mesh has no area to normalise \(total area 0.0\)"):
        normalize_volume(flat, tris)


def test_remove_duplicate_simplices_keeps_the_first_copy() -> None:
    simplices = torch.tensor([[0, 1, 2], [2, 3, 0], [1, 2, 0], [0, 2, 3], [3, 4, 5], [2, 1, 0]])
    kept, keep = remove_duplicate_simplices(simplices)
    assert keep.tolist() == [True, True, False, False, True, False]
    assert torch.equal(kept, simplices[[0, 1, 4]])


def test_clean_mesh_maps_back_to_the_input() -> None:
    verts, faces = kuhn_mesh(2, k=4, jitter=0.1)
    verts = torch.cat([verts, torch.zeros(verts.shape[0], 1, dtype=verts.dtype)], 1)
    V = verts.shape[0]
    loose = torch.tensor([[V, V + 1, V + 2]])  # a tiny loose triangle far away
    extra = torch.tensor([[5.0, 5, 5], [5.001, 5, 5], [5, 5.001, 5]], dtype=verts.dtype)
    all_verts = torch.cat([verts, extra, torch.ones(1, 3, dtype=verts.dtype)])  # + unreferenced
    simplices = torch.cat([faces, faces[:2], loose])  # two repeated faces
    out = clean_mesh(all_verts, simplices)
    assert out.kept_simplices.tolist() == [True] * faces.shape[0] + [False] * 3
    assert torch.equal(out.kept_verts, torch.arange(V))
    assert torch.equal(all_verts[out.kept_verts], out.verts)
    assert torch.equal(out.kept_verts[out.simplices], simplices[out.kept_simplices])
    kept = clean_mesh(all_verts, simplices, duplicates=False)
    assert int(kept.kept_simplices.sum()) == faces.shape[0] + 2
