"""Per-vertex frames of triangle surfaces in R^3, compiled with numba (the numba backend's loops).

The same arithmetic as ``torch_ops.surface_normal_sums`` and ``torch_ops.tangent_frames``, in
one loop each instead of a dozen tensor passes (1.1 ms -> 0.05 ms on a 3,000-face mesh). Serial:
scatter-adds into vertices, and cheap next to everything around them.
"""

from __future__ import annotations

import math

import numba as nb


@nb.njit(cache=True, nogil=True, error_model="numpy")
def surface_normal_sums(verts, faces, sign, summed, total):  # type: ignore[no-untyped-def]
    """For every face f = (a, b, c): ``n_f = sign_f (x_b - x_a) x (x_c - x_a)`` (|n_f| = twice
    its area); ``summed[v] += n_f`` and ``total[v] += |n_f|`` for each of its three vertices
    (in that order); faces that repeat a vertex add nothing. verts (V, 3), faces (S, 3), sign
    (S,) float64; summed (V, 3) and total (V,) zeroed by the caller."""
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        if a in (b, c) or b == c:  # its normal is 0 (computed, u x u is rounding under FMA)
            continue
        ux = verts[b, 0] - verts[a, 0]
        uy = verts[b, 1] - verts[a, 1]
        uz = verts[b, 2] - verts[a, 2]
        vx = verts[c, 0] - verts[a, 0]
        vy = verts[c, 1] - verts[a, 1]
        vz = verts[c, 2] - verts[a, 2]
        nx = uy * vz - uz * vy
        ny = uz * vx - ux * vz
        nz = ux * vy - uy * vx
        norm = math.sqrt(nx * nx + ny * ny + nz * nz)
        s = sign[f]
        for j in range(3):
            v = faces[f, j]
            summed[v, 0] += s * nx
            summed[v, 1] += s * ny
            summed[v, 2] += s * nz
            total[v] += norm


@nb.njit(cache=True, nogil=True, error_model="numpy")
def tangent_frames(normals, used, frames):  # type: ignore[no-untyped-def]
    """``frames[v] = (e_1, N x e_1)`` for the unit normals N (V, 3): e_1 is the x axis (the y
    axis where |N_x| >= 0.9) made orthogonal to N and unit; unused vertices get the rows of the
    2 x 3 identity. frames (V, 2, 3)."""
    for v in range(normals.shape[0]):
        if not used[v]:
            for r in range(2):
                for c in range(3):
                    frames[v, r, c] = 1.0 if r == c else 0.0
            continue
        nx, ny, nz = normals[v, 0], normals[v, 1], normals[v, 2]
        if abs(nx) < 0.9:
            rx, ry, rz = 1.0, 0.0, 0.0
        else:
            rx, ry, rz = 0.0, 1.0, 0.0
        d = rx * nx + ry * ny + rz * nz
        ex = rx - d * nx
        ey = ry - d * ny
        ez = rz - d * nz
        norm = math.sqrt(ex * ex + ey * ey + ez * ez)
        ex, ey, ez = ex / norm, ey / norm, ez / norm
        frames[v, 0, 0], frames[v, 0, 1], frames[v, 0, 2] = ex, ey, ez
        frames[v, 1, 0] = ny * ez - nz * ey
        frames[v, 1, 1] = nz * ex - nx * ez
        frames[v, 1, 2] = nx * ey - ny * ex
