"""Part labels carried from a labelled surface to the tetrahedra of its volume."""

from __future__ import annotations

import torch
from scipy.spatial import cKDTree
from torch import Tensor


def labels_from_faces(
    surface_verts: Tensor,
    surface_faces: Tensor,
    face_labels: Tensor,
    verts: Tensor,
    simplices: Tensor,
) -> Tensor:
    """Each simplex takes the label of the surface face whose centroid is nearest its centroid.

    The surface is the labelled one, as read (every face, repeated or degenerate ones too: each
    carries its label); the simplices are in the same coordinates (a volume meshed from it).

    Shape:
        surface_verts (V, 3), surface_faces (F, 3), face_labels (F,) integer, verts (V', 3),
        simplices (S, k) -> (S,) int64 labels.
    """
    if face_labels.shape != (surface_faces.shape[0],):
        raise ValueError(
            f"face_labels must have shape ({surface_faces.shape[0]},), one per face, got {tuple(face_labels.shape)}"
        )
    if surface_faces.shape[0] == 0:
        raise ValueError("the labelled surface has no faces")
    face_centroids = surface_verts.detach().double()[surface_faces].mean(1).cpu().numpy()
    centroids = verts.detach().double()[simplices].mean(1).cpu().numpy()
    _, nearest = cKDTree(face_centroids).query(centroids)
    return face_labels.to(torch.int64).cpu()[torch.from_numpy(nearest).to(torch.int64)]
