"""Combinatorics: facets and consistent orientation (``topology``), against geometry and brute
force."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
import trimesh
from conftest import kuhn_mesh

from torchcotan.topology import induced_signs, orient, simplex_facets


def _moebius(N: int = 30, W: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    u = torch.linspace(0, 2 * math.pi, N + 1, dtype=torch.float64)[:-1]
    w = torch.linspace(-0.3, 0.3, W, dtype=torch.float64)
    U, Wg = torch.meshgrid(u, w, indexing="ij")
    r = 1 + Wg * torch.cos(U / 2)
    verts = torch.stack([r * torch.cos(U), r * torch.sin(U), Wg * torch.sin(U / 2)], -1)
    faces = []
    for i in range(N):
        for j in range(W - 1):
            a, b = i * W + j, i * W + j + 1
            # the strip's ends are glued with a half twist: column j meets column W - 1 - j
            c, d = (
                ((W - 1 - j), (W - 2 - j)) if i == N - 1 else ((i + 1) * W + j, (i + 1) * W + j + 1)
            )
            faces += [[a, c, b], [b, c, d]]
    return verts.reshape(-1, 3), torch.tensor(faces)


def test_facets_match_a_brute_force_count() -> None:
    rng = np.random.default_rng(0)
    simplices = torch.from_numpy(rng.integers(0, 30, (200, 4)))
    f = simplex_facets(simplices)
    count: dict[tuple[int, ...], int] = {}
    for s in simplices.tolist():
        for a in range(4):
            key = tuple(sorted(s[:a] + s[a + 1 :]))
            count[key] = count.get(key, 0) + 1
    assert [tuple(r) for r in f.faces.tolist()] == sorted(count)
    assert f.counts.tolist() == [count[k] for k in sorted(count)]
    for s, row in zip(simplices.tolist(), f.of_simplex.tolist(), strict=True):
        for a in range(4):
            assert tuple(f.faces[row[a]].tolist()) == tuple(sorted(s[:a] + s[a + 1 :]))


def test_induced_signs_follow_the_boundary_formula() -> None:
    # brute force: the sign of the permutation (facet as listed after deleting v_a) -> sorted
    s = torch.tensor(list(itertools.permutations(range(4))))
    signs = induced_signs(s)
    for row, sig in zip(s.tolist(), signs.tolist(), strict=True):
        for a in range(4):
            rest = row[:a] + row[a + 1 :]
            inversions = sum(rest[p] > rest[q] for p in range(3) for q in range(p + 1, 3))
            assert sig[a] == (-1) ** a * (-1) ** inversions


@pytest.mark.parametrize("n", [1, 2, 3])
def test_orient_makes_full_dimensional_simplices_agree_in_sign(n: int) -> None:
    # for n = m a consistent orientation is one sign of det[p_1 - p_0, ..., p_n - p_0]
    verts, simplices = kuhn_mesh(n, 3)
    gen = torch.Generator().manual_seed(n)
    scrambled = torch.stack([row[torch.randperm(n + 1, generator=gen)] for row in simplices])
    o = orient(scrambled)
    assert bool(o.orientable.all()) and not bool(o.conflicts.any())
    fixed = torch.where(o.flips[:, None], scrambled[:, [1, 0, *range(2, n + 1)]], scrambled)
    p = verts[fixed]
    det = torch.linalg.det(p[:, 1:] - p[:, :1])
    assert bool((det > 0).all()) or bool((det < 0).all())
    # the majority of the input is kept: at most half of the simplices are reversed
    assert int(o.flips.sum()) <= simplices.shape[0] / 2


def test_orient_keeps_a_consistent_surface_and_undoes_a_minority_of_flips() -> None:
    s = trimesh.creation.icosphere(subdivisions=2)
    faces = torch.from_numpy(s.faces.astype(np.int64))
    o = orient(faces)
    assert not bool(o.flips.any()) and not bool(o.conflicts.any())
    flipped = torch.zeros(faces.shape[0], dtype=torch.bool)
    flipped[torch.randperm(faces.shape[0], generator=torch.Generator().manual_seed(0))[:60]] = True
    o = orient(torch.where(flipped[:, None], faces[:, [0, 2, 1]], faces))
    assert torch.equal(o.flips, flipped)
    # two components: each keeps its own majority
    both = torch.cat([faces, faces[:, [0, 2, 1]] + s.vertices.shape[0]])
    o = orient(both)
    assert not bool(o.flips.any()) and o.component.unique().numel() == 2


def test_orient_finds_the_seam_of_a_moebius_strip_and_non_manifold_edges() -> None:
    _, faces = _moebius()
    o = orient(faces)
    assert not bool(o.orientable.any()) and not bool(o.flips.any())
    seam = o.facets.faces[o.conflicts]
    assert seam.shape[0] >= 1 and bool((o.facets.counts[o.conflicts] == 2).all())
    # scrambled winding: a spanning tree's orientation leaves a seam as short as the input's
    # (it was every edge where the winding changed: 113 of them)
    gen = torch.Generator().manual_seed(1)
    flipped = torch.rand(faces.shape[0], generator=gen) < 0.4
    scrambled = orient(torch.where(flipped[:, None], faces[:, [0, 2, 1]], faces))
    assert int(scrambled.conflicts.sum()) <= int(o.conflicts.sum()) + 2
    # a fin: three triangles on one edge; the edge is a conflict, each side is oriented alone
    fin = torch.tensor([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    o = orient(fin)
    edge = (o.facets.faces == torch.tensor([0, 1])).all(1)
    assert bool(o.conflicts[edge].all()) and int(o.conflicts.sum()) == 1


def test_facets_and_orient_take_int32_and_skip_simplices_that_repeat_a_vertex() -> None:
    faces = torch.from_numpy(trimesh.creation.icosphere(subdivisions=1).faces.astype(np.int64))
    f64, f32 = simplex_facets(faces), simplex_facets(faces.to(torch.int32))
    assert torch.equal(f64.faces, f32.faces) and torch.equal(f64.of_simplex, f32.of_simplex)
    flipped = faces.clone()
    flipped[:3] = flipped[:3, [0, 2, 1]]
    # a face that repeats a vertex lists its own edge twice: it must not cut the components
    degenerate = torch.tensor([[faces[0, 0], faces[0, 0], faces[0, 1]]])
    o = orient(torch.cat([flipped, degenerate]).to(torch.int32))
    assert o.flips[:3].all() and not o.flips[3:].any()
    assert not bool(o.orientable[-1]) and not bool(o.conflicts.any())


def test_orient_keeps_the_orientation_of_the_larger_area() -> None:
    # a strip of 5 triangles: the two large ones disagree with the three small ones
    verts = torch.tensor(
        [[0, 0], [10, 0], [0, 10], [10, 10], [10.1, 10], [10.1, 10.1], [10.2, 10.1]],
        dtype=torch.float64,
    )
    faces = torch.tensor([[0, 1, 2], [1, 3, 2], [3, 1, 4], [4, 5, 3], [5, 4, 6]])
    p = verts[faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    signed = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    messy = torch.where((torch.arange(5) < 2)[:, None], faces[:, [0, 2, 1]], faces)
    area = signed.abs() / 2
    by_area = orient(messy, weights=area)
    by_count = orient(messy)
    assert by_area.flips.tolist() == [False, False, True, True, True]
    assert by_count.flips.tolist() == [True, True, False, False, False]
