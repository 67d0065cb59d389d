"""Mesh statistics (``torchcotan info``): dihedral angles, components, counts."""

from __future__ import annotations

import math

import numpy as np
import torch
from conftest import load

from torchcotan.meshes import kuhn_grid
from torchcotan.quality import dihedral_angles, mesh_report
from torchcotan.simplex_mesh import SimplexMesh


def _naive_tet_dihedrals(p: np.ndarray) -> list[float]:
    """Angles between the faces of a tet from their outward normals (cross products)."""
    normals = []
    for i in range(4):
        a, b, c = (p[j] for j in range(4) if j != i)
        nrm = np.cross(b - a, c - a)
        if nrm @ (p[i] - a) > 0:
            nrm = -nrm
        normals.append(nrm / np.linalg.norm(nrm))
    return [
        math.pi - math.acos(float(normals[i] @ normals[j]))
        for i in range(4)
        for j in range(i + 1, 4)
    ]


def test_dihedral_angles_regular_and_kuhn() -> None:
    tet = torch.tensor([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=torch.float64)
    angles = dihedral_angles(tet, torch.tensor([[0, 1, 2, 3]]))
    torch.testing.assert_close(angles, torch.full((1, 6), math.acos(1 / 3), dtype=torch.float64))
    tri = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    got = sorted(torch.rad2deg(dihedral_angles(tri, torch.tensor([[0, 1, 2]])))[0].tolist())
    np.testing.assert_allclose(got, [45, 45, 90])
    verts, tets = kuhn_grid(3, 1)  # Kuhn tets have dihedral angles of 45, 60 and 90 degrees
    deg = torch.rad2deg(dihedral_angles(verts, tets))
    assert set(np.round(deg.numpy().ravel(), 9).tolist()) == {45.0, 60.0, 90.0}


def test_dihedral_angles_against_normals_on_octopus() -> None:
    verts, tets = load("octopus-low.mesh")
    got = dihedral_angles(verts, tets).numpy()
    P = verts.numpy()
    for s in range(0, len(tets), 37):
        np.testing.assert_allclose(got[s], _naive_tet_dihedrals(P[tets[s].numpy()]), atol=1e-9)


def test_mesh_report_counts() -> None:
    verts, tets = kuhn_grid(3, 2)
    r = mesh_report(verts, tets)
    assert (r.n, r.ambient_dim, r.num_verts, r.num_simplices) == (3, 3, 27, 48)
    assert r.boundary_faces == 6 * 2 * 4 and r.boundary_verts == 26 and r.components == 1
    assert r.nonmanifold_faces == 0 and r.degenerate == 0 and r.slivers == 0
    assert math.isclose(r.total_volume, 1.0) and (r.min_dihedral, r.max_dihedral) == (
        np.float64(r.min_dihedral),
        np.float64(r.max_dihedral),
    )
    assert math.isclose(r.min_dihedral, 45.0) and math.isclose(r.max_dihedral, 90.0)
    # two copies side by side, one vertex unreferenced, one simplex flattened
    v2 = torch.cat([verts, verts + 2.0, torch.zeros(1, 3)])
    t2 = torch.cat([tets, tets + 27])
    v2[27 + 13] = v2[27 + 12]  # the centre vertex of the second copy onto a neighbour
    r2 = mesh_report(v2, t2)
    assert r2.components == 2 and r2.unreferenced_verts == 1 and r2.degenerate > 0


def test_mesh_report_spot_matches_libigl_angles() -> None:
    import igl

    verts, faces = load("spot.obj")
    r = mesh_report(verts, faces)
    corner = igl.internal_angles(verts.numpy(), faces.numpy())
    assert math.isclose(r.min_dihedral, math.degrees(corner.min()), rel_tol=1e-9)
    assert math.isclose(r.max_dihedral, math.degrees(corner.max()), rel_tol=1e-9)
    assert r.components == 1 and r.boundary_faces == 0 and r.nonmanifold_faces == 0


def test_a_face_that_repeats_a_vertex_adds_no_boundary_or_non_manifold_edge() -> None:
    verts = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=torch.float64)
    square = torch.tensor([[0, 1, 2], [1, 3, 2]])
    with_loop = torch.cat([square, torch.tensor([[0, 0, 1]])])  # its edge 0-1 twice, a loop 0-0
    r = mesh_report(verts, with_loop, SimplexMesh(with_loop, 4))
    assert (r.boundary_faces, r.nonmanifold_faces) == (4, 0)
