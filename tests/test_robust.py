"""Robust operators: intrinsic mollification, intrinsic Delaunay, the tufted cover and
robust_laplacian against the C++ reference (robust-laplacian) on real and corrupted meshes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import kuhn_mesh, load

import torchcotan as tc
from torchcotan.functional.robust import (
    intrinsic_delaunay,
    intrinsic_mollification,
    operators_of,
    robust_laplacian,
    robust_triangulation,
    tufted_cover,
)

robust_laplacian_ref = pytest.importorskip("robust_laplacian")


def _ref(verts: torch.Tensor, faces: torch.Tensor, factor: float) -> tuple[np.ndarray, np.ndarray]:
    L, M = robust_laplacian_ref.mesh_laplacian(
        np.ascontiguousarray(verts.numpy()),
        np.ascontiguousarray(faces.numpy()),
        mollify_factor=factor,
    )
    return L.toarray(), M.diagonal()


def _close(verts: torch.Tensor, faces: torch.Tensor, factor: float = 1e-5) -> None:
    L, M = robust_laplacian(verts, faces, factor)
    Lr, Mr = _ref(verts, faces, factor)
    Ld = L.to_dense().numpy()
    assert np.abs(Ld - Lr).max() <= 1e-10 * np.abs(Lr).max()
    assert np.abs(M.to_dense().numpy().diagonal() - Mr).max() <= 1e-10 * Mr.max()


def _corrupt(
    kind: str, verts: torch.Tensor, faces: torch.Tensor, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """A damaged copy of a mesh (see the module docstring of the test)."""
    rng = np.random.default_rng(seed)
    v, f = verts.clone(), faces.clone()
    V, F = v.shape[0], f.shape[0]
    pick = torch.from_numpy(rng.choice(F, size=max(1, F // 50), replace=False))
    if kind == "needles":  # move a corner almost onto another: weights ~1e10
        a, b = f[pick, 0], f[pick, 1]
        v[a] = v[b] + 1e-9 * (v[a] - v[b])
    elif kind == "zero-area":  # a corner exactly on the opposite edge's midpoint
        a, b, c = f[pick, 0], f[pick, 1], f[pick, 2]
        v[a] = 0.5 * (v[b] + v[c])
    elif kind == "flipped-orientation":
        f[pick] = f[pick][:, [0, 2, 1]]
    elif kind == "fins":  # extra triangles on existing edges: non-manifold edges
        a, b, c = f[pick, 0], f[pick, 1], f[pick, 2]
        tip = (v[a] + v[b]) / 2 + 0.3 * (v[c] - v[a]).norm(dim=1, keepdim=True) * torch.tensor(
            [0.3, 0.9, 0.2], dtype=v.dtype
        )
        v = torch.cat([v, tip])
        f = torch.cat([f, torch.stack([a, b, V + torch.arange(pick.numel())], 1)])
    elif kind == "unreferenced":
        v = torch.cat([v, torch.from_numpy(rng.normal(size=(5, 3)))])
    elif kind == "split-vertices":  # coincident duplicates of some vertices, faces use either
        idx = torch.from_numpy(rng.choice(V, size=max(1, V // 20), replace=False))
        v = torch.cat([v, v[idx]])
        remap = torch.arange(V)
        remap[idx] = V + torch.arange(idx.numel())
        half = torch.from_numpy(rng.random(F) < 0.5)
        f = torch.where(half[:, None], remap[f], f)
    elif kind == "tiny-component":
        tri = torch.tensor([[0.0, 0, 0], [1e-4, 0, 0], [0, 1e-4, 0]], dtype=v.dtype) + 5.0
        f = torch.cat([f, torch.tensor([[V, V + 1, V + 2]])])
        v = torch.cat([v, tri])
    else:
        raise ValueError(kind)
    return v, f


SURFACES = ["spot.obj", "bunny.off", "3holes.off", "camelhead.off"]
CORRUPTIONS = [
    "needles",
    "zero-area",
    "flipped-orientation",
    "fins",
    "unreferenced",
    "split-vertices",
    "tiny-component",
]


@pytest.mark.parametrize("name", SURFACES)
@pytest.mark.parametrize("factor", [1e-5, 0.0])
def test_matches_the_reference(name: str, factor: float) -> None:
    _close(*load(name), factor)


@pytest.mark.parametrize("kind", CORRUPTIONS)
def test_matches_the_reference_on_corrupted_meshes(kind: str) -> None:
    verts, faces = _corrupt(kind, *load("bunny.off"))
    _close(verts, faces, 1e-5)


@pytest.mark.parametrize("kind", [*CORRUPTIONS, "duplicate-faces"])
def test_properties_and_finite_gradients(kind: str) -> None:
    verts, faces = load("spot.obj")
    if kind == "duplicate-faces":
        faces = torch.cat([faces, faces[:40], faces[100:120, [1, 2, 0]]])
    else:
        verts, faces = _corrupt(kind, verts, faces, seed=1)
    v = verts.clone().requires_grad_(True)
    L, M = robust_laplacian(v, faces)
    Ld = L.to_dense().detach()
    off = Ld - torch.diag(torch.diagonal(Ld))
    assert float(off.max()) <= 1e-6 * float(Ld.abs().max())  # no negative weights
    used = torch.zeros(verts.shape[0], dtype=torch.bool)
    used[faces.reshape(-1)] = True
    torch.testing.assert_close(
        Ld[used].sum(1),
        torch.zeros(int(used.sum()), dtype=Ld.dtype),
        rtol=0,
        atol=1e-9 * float(Ld.abs().max()),
    )
    # a vertex in no face: an identity row (the reference's convention), positive mass
    assert torch.equal(Ld[~used], torch.eye(verts.shape[0], dtype=Ld.dtype)[~used])
    assert bool((M.to_dense().diagonal() > 0).all())
    assert bool(torch.isfinite(Ld).all()) and bool(torch.isfinite(M.to_dense()).all())
    x = torch.randn(verts.shape[0], dtype=verts.dtype, generator=torch.Generator().manual_seed(0))
    loss = (L.values() ** 2).sum() + (M.values() * x.abs()).sum() + x @ (L @ x)
    loss.backward()
    assert v.grad is not None and bool(torch.isfinite(v.grad).all())


def test_gradients_through_mollification_and_flips() -> None:
    # a small non-Delaunay, non-manifold patch; the combinatorics stay put under gradcheck's steps
    verts, faces = kuhn_mesh(2, k=3, jitter=0.3, seed=2)
    verts = torch.cat([verts, 0.2 * torch.sin(3 * verts[:, :1])], 1)
    faces = torch.cat([faces, torch.tensor([[0, 1, verts.shape[0]]])])
    verts = torch.cat([verts, torch.tensor([[0.1, 0.05, 0.3]], dtype=verts.dtype)])
    tri = tc.functional.robust.robust_triangulation(verts, faces, 1e-3)
    assert tri.flips > 0
    v = verts.clone().requires_grad_(True)

    def values(x: torch.Tensor) -> torch.Tensor:
        L, M = robust_laplacian(x, faces, 1e-3)
        return torch.cat([L.coalesce().values(), M.coalesce().values()])

    assert torch.autograd.gradcheck(values, (v,), atol=1e-6)


def test_intrinsic_delaunay_makes_every_weight_nonnegative() -> None:
    verts, faces = load("spot.obj")
    plain = tc.cotan_weights(verts, faces)[1]
    assert int((plain < 0).sum()) > 0
    tri = intrinsic_delaunay(verts, faces)
    assert tri.flips > 0 and not tri.cover
    w, mass, _ = operators_of(tri)
    assert float(w.min()) >= -1e-6
    torch.testing.assert_close(
        mass.sum(), tc.simplex_volumes(verts, faces).sum()
    )  # flips keep area
    sq = tc.squared_edge_lengths(verts, faces)
    again = intrinsic_delaunay(sq, faces, lengths=True)  # from lengths alone: the same
    torch.testing.assert_close(again.sq_lengths, tri.sq_lengths)
    with pytest.raises(ValueError, match=r"non-manifold\): use tufted_cover"):
        intrinsic_delaunay(
            verts,
            torch.cat(
                [faces, faces[:1, [0, 1]].new_tensor([[faces[0, 0], faces[0, 1], faces[5, 2]]])]
            ),
        )


def test_intrinsic_delaunay_of_inconsistently_wound_faces() -> None:
    """Before, the flips walked halfedges whose twins ran the same way: a vertex vanished from
    two triangles, and on spot with every third face reversed weights stayed negative."""
    verts, faces = load("spot.obj")
    mixed = faces.clone()
    mixed[::3] = mixed[::3][:, [0, 2, 1]]
    good = intrinsic_delaunay(verts, faces)
    tri = intrinsic_delaunay(verts, mixed)
    w, mass, _ = operators_of(tri)
    assert float(w.min()) >= -1e-6
    torch.testing.assert_close(mass, operators_of(good)[1])
    want = tc.cotan_laplacian_intrinsic(good.sq_lengths, good.faces).to_dense()
    got = tc.cotan_laplacian_intrinsic(tri.sq_lengths, tri.faces).to_dense()
    torch.testing.assert_close(got, want)  # the Delaunay L is unique
    sq = tc.squared_edge_lengths(verts, mixed)  # from lengths alone, batched: the same
    again = intrinsic_delaunay(torch.stack([sq, sq]), mixed, lengths=True)
    for b in range(2):
        Lb = tc.cotan_laplacian_intrinsic(again.sq_lengths[b], again.faces).to_dense()
        torch.testing.assert_close(Lb, want)
    two = torch.tensor([[-1.0, 0, 0], [1, 0, 0], [0, 0.3, 0], [0, -0.3, 0]])
    flipped = intrinsic_delaunay(two, torch.tensor([[0, 1, 2], [0, 1, 3]])).faces
    assert set(flipped.reshape(-1).tolist()) == {0, 1, 2, 3}
    assert all(len(set(f)) == 3 for f in flipped.tolist())
    from test_topology import _moebius

    with pytest.raises(ValueError, match=r"non-orientable surface .* robust_laplacian"):
        intrinsic_delaunay(*_moebius())


def test_tufted_cover_is_closed_and_manifold() -> None:
    verts, faces = _corrupt("fins", *load("bunny.off"))
    cover, lengths, twin, eid = tufted_cover(verts, faces)
    assert cover.shape == (2 * faces.shape[0], 3) and (twin >= 0).all()
    assert np.array_equal(twin[twin], np.arange(twin.shape[0]))
    assert np.bincount(eid).max() == 2 and np.bincount(eid).min() == 2
    assert lengths.shape == (1, eid.max() + 1)


def test_mollification_rules() -> None:
    verts, faces = load("spot.obj")
    sq = tc.squared_edge_lengths(verts, faces)
    # a mesh with the margin already is left alone
    torch.testing.assert_close(intrinsic_mollification(sq, faces, 1e-5), sq, rtol=0, atol=0)
    # Sharp & Crane's rule on a needle: every triangle inequality then has the margin
    bad_v, bad_f = _corrupt("zero-area", verts, faces)
    bsq = tc.squared_edge_lengths(bad_v, bad_f)
    out = intrinsic_mollification(bsq, bad_f, 1e-3).sqrt()
    mean = tc.cotan_weights(bad_v, bad_f)[0]
    lengths = (bad_v[mean[:, 0]] - bad_v[mean[:, 1]]).norm(dim=1).mean()
    l01, l02, l12 = out.unbind(-1)
    margin = torch.stack([l01 + l02 - l12, l01 + l12 - l02, l02 + l12 - l01]).min()
    assert float(margin) >= 1e-3 * float(lengths) * (1 - 1e-9)
    # any n: after the change every simplex's Gram matrix has lambda_min >= delta^2
    tv, tets = load("octopus-low.mesh")
    tv = tv.clone()
    a, b, c = tv[tets[0, 1]], tv[tets[0, 2]], tv[tets[0, 3]]
    normal = torch.linalg.cross(b - a, c - a)
    tv[tets[0, 0]] = (a + b + c) / 3 + 1e-4 * normal / normal.norm().sqrt()  # a sliver
    tsq = tc.squared_edge_lengths(tv, tets)
    moll = intrinsic_mollification(tsq, tets, 1e-2)
    from torchcotan.functional.robust import _mean_edge, _smallest_gram_eigenvalues

    delta = 1e-2 * _mean_edge(tsq.sqrt()[None], tc.SimplexMesh(tets))
    assert float(_smallest_gram_eigenvalues(moll[None], 3).min()) >= float(delta**2) * (1 - 1e-9)
    assert float(_smallest_gram_eigenvalues(tsq[None], 3).min()) < float(delta**2)
    v = tsq[:20].clone().requires_grad_(True)
    # the sliver's lambda_min (about 4e-11) is far below gradcheck's default step of 1e-6
    assert torch.autograd.gradcheck(
        lambda s: intrinsic_mollification(s, tets[:20], 1e-2), (v,), eps=1e-9, atol=1e-5
    )
    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match=r"factor must be a finite float >= 0"):
            intrinsic_mollification(tsq, tets, bad)


def test_flip_tolerance_and_mollification_factor_are_checked() -> None:
    """eps = -1 made 13000 flips that changed spot's area, NaN none; an infinite
    mollification made L the identity; a curve's positions were said to have too few rows."""
    verts, faces = load("spot.obj")
    for bad in (-1.0, float("nan"), float("-inf")):
        with pytest.raises(ValueError, match=r"eps \(the flip tolerance .* finite float >= 0"):
            intrinsic_delaunay(verts, faces, eps=bad)
        with pytest.raises(ValueError, match=r"eps \(the flip tolerance"):
            robust_triangulation(verts, faces, eps=bad)
    with pytest.raises(TypeError, match=r"eps \(the flip tolerance .* must be a float, got '0.1'"):
        intrinsic_delaunay(verts, faces, eps="0.1")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"factor must be a finite float >= 0"):
        tc.robust_laplacian(verts, faces, mollify_factor=float("inf"))
    with pytest.raises(ValueError, match=r"need m >= 2 coordinates, got shape \(\d+, 1\)"):
        tc.robust_laplacian(verts[:, :1], faces)
    tri = intrinsic_delaunay(verts, faces, eps=0)  # an int is a float here
    assert tri.flips > 0


def test_ambiguous_inputs_need_a_word() -> None:
    verts = torch.rand(4, 3, dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
    with pytest.raises(ValueError, match=r"pass lengths=True or lengths=False"):
        intrinsic_delaunay(verts, faces)
    assert intrinsic_delaunay(verts, faces, lengths=False).faces.shape == (4, 3)


def test_voronoi_mass_against_libigl() -> None:
    igl = pytest.importorskip("igl")
    for name in ("spot.obj", "camelhead.off"):
        verts, faces = load(name)
        ours = tc.mass_matrix(verts, faces, kind="voronoi").to_dense().diagonal().numpy()
        ref = igl.massmatrix(verts.numpy(), faces.numpy(), igl.MASSMATRIX_TYPE_VORONOI).diagonal()
        np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=1e-14 * ref.max())
        torch.testing.assert_close(float(ours.sum()), float(tc.simplex_volumes(verts, faces).sum()))
    v = load("bunny.off")[0][:60].clone().requires_grad_(True)
    small = load("bunny.off")[1]
    small = small[(small < 60).all(1)]
    assert torch.autograd.gradcheck(
        lambda x: tc.mass_matrix(x, small, "voronoi", num_verts=60).to_dense().diagonal(), (v,)
    )
    with pytest.raises(
        ValueError, match=r'kind="voronoi" is defined for triangle meshes \(n = 2\), got n = 3'
    ):
        tc.mass_matrix(*load("octopus-low.mesh"), kind="voronoi")


def test_uniform_laplacian() -> None:
    _, faces = load("bunny.off")
    L = tc.uniform_laplacian(faces).to_dense()
    edges = tc.SimplexMesh(faces).edges
    ref = torch.zeros_like(L)
    ref[edges[:, 0], edges[:, 1]] = ref[edges[:, 1], edges[:, 0]] = -1.0
    ref -= torch.diag(ref.sum(1))
    assert torch.equal(L, ref)


def test_compute_operators_robust() -> None:
    verts, faces = _corrupt("fins", *load("bunny.off"), seed=5)
    ops = tc.compute_operators(verts, faces, k=16, robust=True)
    L, M = robust_laplacian(verts, faces)
    torch.testing.assert_close(ops.L.to_dense(), L.to_dense(), rtol=0, atol=0)
    torch.testing.assert_close(ops.mass, M.to_dense().diagonal(), rtol=0, atol=0)
    ref = tc.functional.spectral.pattern_eigs(
        ops.pattern, ops.L_values, ops.pattern.diagonal_values(ops.mass), 16
    )
    torch.testing.assert_close(ops.evals, ref.evals)
    # the gradient operator shares the (union) pattern and is still exact on linear fields
    flat, tris = kuhn_mesh(2, k=4, jitter=0.3, seed=1)
    flat3 = torch.cat([flat, torch.zeros(flat.shape[0], 1, dtype=flat.dtype)], 1)
    rops = tc.compute_operators(flat3, tris, k=8, robust=True)
    x = flat3 @ torch.tensor([[1.0], [2.0], [0.0]], dtype=torch.float64)
    g = tc.functional.gradients.apply_vertex_gradient(rops.pattern, rops.grad_values, x)
    ambient = torch.einsum(
        "vdm,m->vd", rops.frames, torch.tensor([1.0, 2.0, 0.0], dtype=torch.float64)
    )
    torch.testing.assert_close(g[..., 0], ambient)
    # tets: the mollified cotan operators
    tv, tets = load("octopus-low.mesh")
    tops = tc.compute_operators(tv, tets, k=8, robust=True)
    torch.testing.assert_close(
        tops.L_values, tc.compute_operators(tv, tets, k=8).L_values
    )  # no change needed
    with pytest.raises(ValueError, match=r'robust=True uses lumped masses: kind must be "lumped"'):
        tc.compute_operators(verts, faces, k=8, robust=True, kind="full")


def test_quality_counts_what_the_robust_path_repairs() -> None:
    from torchcotan.functional.robust import robust_triangulation, unmargined_simplices
    from torchcotan.quality import mesh_report

    verts, faces = _corrupt("fins", *load("bunny.off"), seed=5)
    verts, faces = _corrupt("zero-area", verts, faces, seed=6)
    r = mesh_report(verts, faces)
    e = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).sort(1).values
    _, counts = torch.unique(e, dim=0, return_counts=True)
    assert r.nonmanifold_faces == int((counts > 2).sum()) > 0
    assert (
        r.unmargined
        == int(unmargined_simplices(tc.squared_edge_lengths(verts, faces), faces).sum())
        > 0
    )
    assert r.robust_flips == robust_triangulation(verts, faces).flips > 0


def test_robust_laplacian_of_a_fin_in_the_plane_and_beyond_r3() -> None:
    # three triangles on one edge: the tufted cover orders them by angle around the edge, which
    # needs a plane orthogonal to it (2-D positions crashed in a cross product)
    faces = torch.tensor([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    flat = torch.tensor([[0, 0], [1, 0], [0.5, 1], [0.5, -1], [0.5, 0.5]], dtype=torch.float64)
    in_3d = torch.cat([flat, torch.zeros(5, 1, dtype=torch.float64)], 1)
    L2, M2 = tc.robust_laplacian(flat, faces)
    L3, M3 = tc.robust_laplacian(in_3d, faces)
    torch.testing.assert_close(L2.to_dense(), L3.to_dense())
    torch.testing.assert_close(M2.to_dense(), M3.to_dense())
    q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(5, 5)))
    in_5d = torch.cat([in_3d, torch.zeros(5, 2, dtype=torch.float64)], 1) @ torch.from_numpy(q)
    L5 = tc.robust_laplacian(in_5d, faces)[0].to_dense()
    assert bool(torch.isfinite(L5).all())
    torch.testing.assert_close(L5, L5.T)
    torch.testing.assert_close(L5.sum(1), torch.zeros(5, dtype=torch.float64), atol=1e-12, rtol=0)
    assert float(torch.linalg.eigvalsh(L5).min()) > -1e-12
    ops = tc.compute_operators(flat, faces, k=3, robust=True)
    assert abs(float(ops.evals[0])) < 1e-10 and bool((ops.evals[1:] > 0).all())


def test_exactly_degenerate_faces_get_zero_weight_and_mass() -> None:
    # side lengths (1, 4, 1) violate the triangle inequality, a collinear face has zero area:
    # the docstring's zero weight and mass (the clamped square root gave 1e-154 and weights 1e153)
    tri = intrinsic_delaunay(
        torch.tensor([[1.0, 4.0, 1.0]], dtype=torch.float64),
        torch.tensor([[0, 1, 2]]),
        lengths=True,
    )
    w, m, _ = operators_of(tri)
    assert bool((w == 0).all()) and bool((m == 0).all())
    collinear = torch.tensor([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=torch.float64)
    L, M = tc.robust_laplacian(collinear, torch.tensor([[0, 1, 2]]), mollify_factor=0)
    assert bool(torch.isfinite(L.to_dense()).all()) and float(M.to_dense().diagonal().min()) > 1e-6


def test_robust_laplacian_refuses_a_batch() -> None:
    verts, faces = load("spot.obj")
    with pytest.raises(ValueError, match=r"robust_laplacian takes verts of shape \(V, m\)"):
        tc.robust_laplacian(torch.stack([verts, verts]), faces)  # returned the first mesh's only
