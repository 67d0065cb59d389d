"""Inputs that used to pass silently or fail deep inside (a second adversarial review): files
that would name missing vertices, per-face lengths that describe no mesh, unsymmetric solves,
non-finite weights, a mesh report of other simplices, bad picture settings, and a mixed packed
batch asked for outputs per face."""

from __future__ import annotations

import contextlib
import dataclasses
import io
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import kuhn_mesh, load

import torchcotan as tc
from torchcotan.cli import main
from torchcotan.functional.robust import intrinsic_delaunay
from torchcotan.io import load_mesh, save_mesh
from torchcotan.quality import mesh_report

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def tri3() -> tuple[torch.Tensor, torch.Tensor]:
    verts, faces = kuhn_mesh(2, k=3)
    return torch.cat([verts, torch.zeros(verts.shape[0], 1, dtype=verts.dtype)], 1), faces


def test_save_mesh_refuses_what_it_cannot_write_faithfully(
    tri3: tuple[torch.Tensor, torch.Tensor], tmp_path: Path
) -> None:
    verts, faces = tri3
    V = verts.shape[0]
    with pytest.raises(ValueError, match=rf"vertex indices in \[0, {V}\), got {V + 4}"):
        save_mesh(tmp_path / "a.vtu", verts, faces + 5)
    with pytest.raises(ValueError, match=r"vertex indices in \[0, \d+\), got -1"):
        save_mesh(tmp_path / "a.obj", verts, faces - 1)
    with pytest.raises(TypeError, match="integer vertex indices, got float64"):
        save_mesh(tmp_path / "a.vtu", verts, faces.double() + 0.7)
    bad = verts.clone()
    bad[3, 1] = float("nan")
    with pytest.raises(ValueError, match="verts must be finite, got 1 vertices"):
        save_mesh(tmp_path / "a.vtu", bad, faces)
    field = torch.zeros(V)
    field[0] = float("inf")
    with pytest.raises(ValueError, match="field 'f' must be finite"):
        save_mesh(tmp_path / "a.vtu", verts, faces, {"f": field})
    (tmp_path / "dir.vtu").mkdir()
    with pytest.raises(ValueError, match="it is a folder"):
        save_mesh(tmp_path / "dir.vtu", verts, faces)
    with pytest.raises(ValueError, match="does not exist"):
        save_mesh(tmp_path / "missing" / "a.vtu", verts, faces)
    save_mesh(tmp_path / "a.vtu", verts, faces, {"f": torch.arange(V)})  # integer fields are fine
    assert (tmp_path / "a.vtu").stat().st_size > 0


def test_intrinsic_delaunay_refuses_lengths_of_no_mesh() -> None:
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    sq = torch.tensor([[1.0, 1.0, 1.0], [4.0, 1.0, 1.0]], dtype=torch.float64)
    # edge (0, 2) is the second edge of face 0 (length^2 1) and the first of face 1 (4)
    with pytest.raises(ValueError, match=r"disagree on 1 edges .*1 in face 0 and 4 in face 1"):
        intrinsic_delaunay(sq, faces, lengths=True)
    with pytest.raises(ValueError, match=r"1 faces have squared lengths that no triangle has"):
        intrinsic_delaunay(torch.tensor([[1.0, 1.0, 9.0]], dtype=torch.float64), faces[:1])
    good = torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]], dtype=torch.float64)
    with pytest.raises(ValueError, match=r"\(e\.g\. 1 in face 0 and 4 in face 1 of batch 1\)"):
        intrinsic_delaunay(torch.stack([good, sq]), faces, lengths=True)
    # lengths of a real mesh (a needle included) pass, in a batch too, and the same as alone
    verts = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 1e-9]], dtype=torch.float64)
    sq = tc.squared_edge_lengths(verts, faces)
    alone = intrinsic_delaunay(sq, faces, lengths=True)
    both = intrinsic_delaunay(torch.stack([sq, 4 * sq]), faces, lengths=True)
    torch.testing.assert_close(both.sq_lengths[0], alone.sq_lengths)
    torch.testing.assert_close(both.sq_lengths[1], 4 * alone.sq_lengths)
    # float32 collinear faces (zero area: the triangle inequality holds only to rounding)
    g = torch.Generator().manual_seed(0)
    for _ in range(50):
        p0, p1 = torch.randn(2, 3, generator=g)
        t = float(torch.rand(1, generator=g))
        flat = torch.stack([p0, p1, p0 + t * (p1 - p0)])
        sq32 = tc.squared_edge_lengths(flat, faces[:1])
        assert intrinsic_delaunay(sq32, faces[:1], lengths=True).sq_lengths.shape == (1, 3)


def test_solve_needs_symmetric_finite_values_of_the_pattern(
    tri3: tuple[torch.Tensor, torch.Tensor],
) -> None:
    verts, faces = tri3
    mesh = tc.SimplexMesh(faces, verts.shape[0])
    values = mesh.shifted_values(verts, 0.1)
    B = torch.ones(verts.shape[0], dtype=verts.dtype)
    x = mesh.solve(values, B)
    A = mesh.pattern.sparse(values).to_dense()
    torch.testing.assert_close(A @ x, B)
    skew = values.clone()
    skew[mesh.pattern.upper_pos] *= 3.0
    with pytest.raises(ValueError, match=r"symmetric matrix: entries \(i, j\) and \(j, i\) differ"):
        mesh.solve(skew, B)
    with pytest.raises(ValueError, match=r"values must have shape \(\d+,\)"):
        mesh.solve(values[:-1], B)
    nan = values.clone()
    nan[0] = float("nan")
    with pytest.raises(ValueError, match="values must be finite"):
        mesh.solve(nan, B)


def test_laplacian_from_weights_checks_its_weights(tri3: tuple[torch.Tensor, torch.Tensor]) -> None:
    verts, faces = tri3
    mesh = tc.SimplexMesh(faces, verts.shape[0])
    w = mesh.cotan_weights(verts)
    with pytest.raises(ValueError, match="weights must be finite"):
        mesh.laplacian_from_weights(w * float("nan"))
    with pytest.raises(TypeError, match="weights must be a floating point"):
        mesh.laplacian_from_weights(torch.ones(mesh.num_edges, dtype=torch.int64))
    torch.testing.assert_close(
        mesh.laplacian_from_weights(w).to_dense(), tc.cotan_laplacian(verts, faces).to_dense()
    )


def test_mesh_report_of_a_mesh_of_other_simplices(tri3: tuple[torch.Tensor, torch.Tensor]) -> None:
    verts, faces = tri3
    with pytest.raises(
        ValueError, match="mesh must be SimplexMesh\\(simplices, V\\) of the simplices"
    ):
        mesh_report(verts, faces, tc.SimplexMesh(faces[:5], verts.shape[0]))
    with pytest.raises(ValueError, match=r"one mesh's positions \(V, m\), got \(2, 16, 3\)"):
        mesh_report(torch.stack([verts, verts]), faces)
    r = mesh_report(verts, faces, tc.SimplexMesh(faces, verts.shape[0]))
    assert r.num_simplices == faces.shape[0]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--cut", "z:abc"], "optional ':fraction' in [0, 1], got 'z:abc'"),
        (["--cut", "z:1.5"], "got 'z:1.5'"),
        (["--elev", "nan"], "elev must be a finite angle"),
        (["--azim", "inf"], "azim must be a finite angle"),
    ],
)
def test_render_settings(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    mesh = str(DATA / "octopus-low.mesh")
    assert main(["render", mesh, "--out", str(tmp_path / "x.png"), "--k", "8", *argv]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_render_figure_defaults_and_numbers() -> None:
    from torchcotan.render import render_figure

    verts = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=torch.float64)
    faces = torch.tensor([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    fig = render_figure(
        verts, faces, field="evec:3", elev=torch.tensor([30.0]), azim=np.float32(10)
    )
    assert len(fig.axes) >= 2  # the field and the spectrum of the 4 eigenpairs the mesh has
    with pytest.raises(ValueError, match="k = 5 is more than the 4 vertices"):
        render_figure(verts, faces, k=5)


def test_render_out_below_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("")
    assert main(["render", "--out", str(tmp_path / "file" / "x.png"), "--k", "8"]) == 2
    assert "--out must be a file in a folder" in capsys.readouterr().err


def test_faces_of_a_mixed_batch_are_explained() -> None:
    sv, sf = load("spot.obj")
    tv, tt = load("octopus-low.mesh")
    surface = tc.compute_operators(sv, sf, k=8, gradients=False).to(torch.float32)
    volume = tc.compute_operators(tv, tt, k=8, gradients=False).to(torch.float32)
    net = tc.nn.DiffusionNet(
        2, 3, C_width=8, N_block=1, outputs_at="faces", with_gradient_features=False
    )
    x = torch.zeros(surface.num_verts + volume.num_verts, 2)
    with pytest.raises(ValueError, match=r"simplex dimensions differ .*batch them apart"):
        net(x, [surface, volume])
    assert net(x[: surface.num_verts], surface).shape == (sf.shape[0], 3)
    assert np.isfinite(net(x[surface.num_verts :], volume).detach().numpy()).all()


def test_settings_refused_when_built_and_coercions_refused(
    tri3: tuple[torch.Tensor, torch.Tensor],
) -> None:
    verts, faces = tri3
    with pytest.raises(TypeError, match="dropout must be a bool or a float"):
        tc.nn.DiffusionNet(4, 3, dropout="0.5")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"method must be one of \('explicit'"):
        tc.nn.LaplacianSmoothing(method="foo")
    ops = tc.compute_operators(verts, faces, k=4)
    with pytest.raises(TypeError, match=r"to\(\) takes one dtype"):
        ops.to(torch.float32, torch.float64)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"to\(\) takes one dtype"):
        tc.pack_operators([ops]).to(torch.float32, torch.float64)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"meshes\[1\] verts are torch.float32 .* all must match"):
        tc.pack([(verts, faces), (verts.float(), faces)])
    packed = tc.pack(m for m in [(verts, faces), (verts, faces)])  # any iterable of pairs
    assert packed.verts.shape == (2 * verts.shape[0], 3)
    block = tc.nn.DiffusionNetBlock(np.int64(6), mlp_hidden_dims=[np.int64(5)])
    assert block.mlp_hidden_dims == (5,) and block.C_width == 6


def test_fields_batched_over_one_mesh_and_split_and_solve_inputs(
    tri3: tuple[torch.Tensor, torch.Tensor],
) -> None:
    """X (B, V, C) over unbatched verts was refused ("batch size 3 but verts has batch size
    1") though the docstrings take it; split of a 0-d tensor raised IndexError, of a numpy
    array AttributeError; an integer B was said to be "Tensor"."""
    verts, faces = tri3
    g = torch.Generator().manual_seed(0)
    X = torch.randn(3, verts.shape[0], 2, generator=g, dtype=verts.dtype)
    Y = tc.apply_laplacian(verts, faces, X)
    E = tc.dirichlet_energy(verts, faces, X)
    G = tc.simplex_gradients(verts, faces, X)
    assert Y.shape == X.shape and E.shape == (3,) and G.shape[0] == 3
    for b in range(3):
        torch.testing.assert_close(Y[b], tc.apply_laplacian(verts, faces, X[b]))
        torch.testing.assert_close(E[b], tc.dirichlet_energy(verts, faces, X[b]))
        torch.testing.assert_close(G[b], tc.simplex_gradients(verts, faces, X[b]))
    two = torch.stack([verts, 2 * verts])
    with pytest.raises(ValueError, match=r"X has batch size 3 but verts has batch size 2"):
        tc.apply_laplacian(two, faces, X)
    packed = tc.pack([(verts, faces), (verts, faces)])
    with pytest.raises(ValueError, match=r"X must have \d+ rows .* got \(\)"):
        packed.split(torch.tensor(1.0))
    with pytest.raises(TypeError, match=r"X must be a torch.Tensor, got ndarray"):
        packed.split(np.zeros(2 * verts.shape[0]))  # type: ignore[arg-type]
    ints = torch.ones(verts.shape[0], dtype=torch.long)
    with pytest.raises(TypeError, match=r"B must be a floating point tensor .* got a torch.int64"):
        tc.solve_shifted(verts, faces, ints, 0.5)


def test_save_mesh_refuses_what_its_formats_cannot_hold(tmp_path: Path) -> None:
    """Vertices in R^4 lost a coordinate in .obj, kept it under a plain OFF header (read back as
    3), crashed meshio's PLY writer; fields as a list, or of bools, failed deep inside."""
    V = torch.tensor([[0, 0, 0, 1], [1, 0, 0, 2], [0, 1, 0, 3.0]])
    F = torch.tensor([[0, 1, 2]])
    for suffix in (".off", ".obj", ".ply", ".stl"):
        with pytest.raises(ValueError, match=rf"{suffix} files hold at most 3 coordinates"):
            save_mesh(tmp_path / f"x{suffix}", V, F)
    for suffix in (".vtk", ".msh"):  # written unreadable (m = 4) or read back as 3 (m = 1)
        for m in (1, 4):
            with pytest.raises(ValueError, match=rf"{suffix} files hold 2 or 3 coordinates"):
                save_mesh(tmp_path / f"x{suffix}", V[:, :m], F)
    for suffix in (".vtu", ".mesh", ".inp"):  # formats with m > 3 keep them
        save_mesh(tmp_path / f"x{suffix}", V, F)
        assert load_mesh(tmp_path / f"x{suffix}")[0].shape == (3, 4)
    h = torch.ones(3)
    with pytest.raises(TypeError, match=r"fields must be a mapping .*got list"):
        save_mesh(tmp_path / "f.vtu", V, F, fields=[h])  # type: ignore[arg-type]
    for bad in (h.bool(), h.half(), h.to(torch.complex64)):
        with pytest.raises(TypeError, match=r"field 'h' must hold integers, float32 or float64"):
            save_mesh(tmp_path / "f.vtu", V, F, fields={"h": bad})
    save_mesh(tmp_path / "f.vtu", V, F, fields={"h": h, "i": h.long()})
    with pytest.raises(ValueError, match=r"simplices must hold at least one simplex"):
        save_mesh(tmp_path / "none.off", V[:, :3], F[:0])  # load_mesh refused what it wrote
    # a space in a PLY property name wrote a header that no reader parses back
    V3, F3 = torch.rand(3, 3, dtype=torch.float64), torch.tensor([[0, 1, 2]])
    with pytest.raises(ValueError, match=r"field names in .ply files must be identifiers"):
        save_mesh(tmp_path / "f.ply", V3, F3, fields={"my field": h})
    save_mesh(tmp_path / "f.ply", V3, F3, fields={"my_field": h})
    assert load_mesh(tmp_path / "f.ply")[0].shape == (3, 3)


def test_layer_settings_picture_paths_and_feature_arguments(tmp_path: Path) -> None:
    """Each failed deep inside or said the wrong thing: SpectralFeatures("4", 1) compared a
    str, 2.5 waited for forward; init_time="a" said "invalid data type 'str'", a NaN time
    "got shape (2,)"; a picture path without a suffix was written under another name; a single
    path given to features_to_files was iterated character by character."""
    from torchcotan.examples.volumes.cli import main as volumes_main
    from torchcotan.features import features_to_files
    from torchcotan.render import check_picture_path

    for hks in ("4", None, 2.5, torch.tensor([0.1, 1.0])):
        with pytest.raises(TypeError, match=r"hks and wks must be ints"):
            tc.nn.SpectralFeatures(hks, 1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"wks_sigma must be positive and finite"):
        tc.nn.SpectralFeatures(2, 2, wks_sigma=float("nan"))
    assert tc.nn.SpectralFeatures(np.int64(3), 0).hks == 3
    with pytest.raises(TypeError, match=r"init_time must be a positive float or 2 positive"):
        tc.nn.LearnedDiffusion(2, init_time="a")  # type: ignore[arg-type]
    with pytest.raises(
        ValueError, match=r"init_time must be positive and finite, got \[1.0, nan\]"
    ):
        tc.nn.LearnedDiffusion(2, init_time=torch.tensor([1.0, float("nan")]))
    (tmp_path / "file").write_text("")
    for bad, message in (
        (tmp_path / "picture", r"must end in a picture format's suffix"),
        (tmp_path, r"must be a picture file, got the folder"),
        (tmp_path / "file" / "x.png", r"is a file, not a folder"),
    ):
        with pytest.raises(ValueError, match=message):
            check_picture_path(bad)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = volumes_main(
            [
                "picture",
                "model.pt",
                str(tmp_path),
                "--seg",
                str(tmp_path),
                "--out",
                str(tmp_path / "vp"),
            ]
        )
    assert rc == 2 and "out must end in a picture format's suffix" in err.getvalue()
    out, spot = tmp_path / "features", Path(tc.__file__).parent / "data" / "spot.obj"
    (result,) = features_to_files(str(spot), out, k=8, hks=2, wks=0, progress=False)
    assert result.error is None and (out / "spot.npz").is_file()
    with pytest.raises(TypeError, match=r"must each be an int, got workers='2'"):
        features_to_files([spot], out, workers="2")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"need k >= 1"):
        features_to_files([spot], out, k=0)


def test_pictures_cleaning_and_regularizer_arguments(
    tri3: tuple[torch.Tensor, torch.Tensor],
) -> None:
    """Third review: surface took out-of-range and negative indices (wrapped: wrong faces),
    crashed in einsum for tets in R^2; weyl_eigenvalues divided by zero at n = 0 and refused
    np.float32(1.0) as "not a positive number"; uniform_laplacian ignored num_verts beside a
    SimplexMesh; clean_mesh named rel_volume for its own settings; non-bool flags passed."""
    from torchcotan.cleaning import clean_mesh
    from torchcotan.render import (
        colour_limits,
        field_values,
        render_figure,
        surface,
        weyl_eigenvalues,
    )

    verts, faces = tri3
    V = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1.0]], dtype=torch.float64)
    tet = torch.tensor([[0, 1, 2, 3]])
    for bad in (torch.tensor([[0, 1, 2, -1]]), torch.tensor([[0, 1, 2, 30]]), tet[:, :3] + 10):
        with pytest.raises(ValueError, match=r"simplices"):
            surface(V, bad)
    with pytest.raises(ValueError, match=r"3-simplices need vertices in R\^3"):
        surface(V[:, :2], tet)
    with pytest.raises(TypeError, match=r"cut must be a string"):
        surface(V, tet, cut=0.5)  # type: ignore[arg-type]
    assert surface(V, tet).shape == (4, 3)
    with pytest.raises(ValueError, match=r"need count >= 0 and n >= 1"):
        weyl_eigenvalues(5, 1.0, 0)
    with pytest.raises(TypeError, match=r"boundary must be a number"):
        weyl_eigenvalues(5, 1.0, 2, None)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"count must be an int"):
        weyl_eigenvalues(2.5, 1.0, 2)  # type: ignore[arg-type]
    np.testing.assert_allclose(weyl_eigenvalues(5, np.float32(1.0), 2), weyl_eigenvalues(5, 1.0, 2))
    with pytest.raises(TypeError, match=r"field must be a string"):
        field_values(5, verts, faces)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"field 'x' takes no index"):
        field_values("x:3", verts, faces)
    with pytest.raises(TypeError, match=r"percentiles must be a pair"):
        colour_limits(np.arange(5.0), 5)  # type: ignore[arg-type]
    fig = render_figure(verts.numpy(), faces.numpy(), field="x", spectrum=False)  # numpy too
    assert fig.axes
    mesh = tc.SimplexMesh(faces)
    with pytest.raises(ValueError, match=r"num_verts is 3 but the SimplexMesh has"):
        tc.uniform_laplacian(mesh, 3)
    with pytest.raises(TypeError, match=r"small_simplices must be a float, got NoneType"):
        clean_mesh(verts, faces, small_simplices=None)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"small_pieces must be finite and >= 0, got -1"):
        clean_mesh(verts, faces, small_pieces=-1)
    with pytest.raises(TypeError, match=r"duplicates must be a bool, got 'no'"):
        clean_mesh(verts, faces, duplicates="no")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"rebuild must be a bool"):
        tc.laplacian_smoothing(verts, faces, rebuild="yes")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"mesh must be a SimplexMesh or None, got int"):
        mesh_report(verts, faces, mesh=5)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"verts must be a torch.Tensor \(V, m\), got list"):
        mesh_report([[0.0]], faces)  # type: ignore[arg-type]
    packed = tc.pack([(verts, faces), (verts, faces)])
    with pytest.raises(TypeError, match=r"vert_to_mesh must be an integer tensor \(V,\), got list"):
        tc.laplacian_smoothing_loss(
            packed.verts,
            packed.simplices,
            vert_to_mesh=packed.vert_to_mesh.tolist(),  # type: ignore[arg-type]
        )


# ----------------------------------------------------------------------------- flags and states
def test_flags_must_be_bools() -> None:
    """A string flag is truthy: robust="no" gave the robust operators, fused="no" ran fused."""
    verts, tris = kuhn_mesh(2, k=3, jitter=0.1)
    for flag, value in (("robust", "no"), ("gradients", "no"), ("gradients", 0)):
        with pytest.raises(TypeError, match=rf"{flag} must be True or False, got {value!r}"):
            tc.compute_operators(verts, tris, k=4, **{flag: value})
    for flag in ("fused", "with_gradient_features", "with_gradient_rotations"):
        with pytest.raises(TypeError, match=rf"{flag} must be True or False, got 'no'"):
            tc.nn.DiffusionNet(3, 4, **{flag: "no"})
    with pytest.raises(TypeError, match="with_rotations must be True or False"):
        tc.nn.SpatialGradientFeatures(4, with_rotations="yes")
    net = tc.nn.DiffusionNet(3, 4, fused=np.bool_(False))  # numpy's bools are bools
    assert net.blocks[0].fused is False


def test_bfloat16_positions_are_cached(tmp_path: Path) -> None:
    # numpy has no bfloat16: the cache key failed with "unsupported ScalarType BFloat16"
    verts, tris = kuhn_mesh(2, k=4, jitter=0.1)
    low = verts.to(torch.bfloat16)
    fresh = tc.compute_operators(low, tris, k=4)
    first = tc.compute_operators(low, tris, k=4, cache_dir=tmp_path)
    again = tc.compute_operators(low, tris, k=4, cache_dir=tmp_path)
    assert len(list(tmp_path.iterdir())) == 1 and first.evals.dtype == torch.bfloat16
    for name in ("mass", "L_values", "evals", "evecs"):
        assert torch.equal(getattr(first, name), getattr(fresh, name))
        assert torch.equal(getattr(again, name), getattr(fresh, name))


def test_operator_states_and_fields_must_be_tensors() -> None:
    verts, tris = kuhn_mesh(2, k=3, jitter=0.1)
    ops = tc.compute_operators(verts, tris, k=4, kind="full")
    state = ops.state()
    with pytest.raises(TypeError, match=r"state's entries must be tensors, got 'mass' \(list\)"):
        tc.Operators.from_state({**state, "mass": ops.mass.tolist()})  # was a KeyError
    with pytest.raises(TypeError, match=r"got 'grad_values' \(list\)"):
        tc.Operators.from_state({**state, "grad_values": [1, 2]})  # was dropped silently
    assert tc.Operators.from_state({**state, "unknown": 3}).num_verts == ops.num_verts
    assert ops.mass_values is not None
    with pytest.raises(TypeError, match=r"Operators\.mass_values must be a floating point"):
        dataclasses.replace(ops, mass_values=ops.mass_values.long())


def test_init_times_beyond_the_parameters_dtype() -> None:
    # 1e300 passed the float64 check and overflowed in the float32 parameter: the first
    # forward then blamed the learning rate
    for t in (1e300, 1e-300):
        with pytest.raises(ValueError, match="init_time must lie within the range"):
            tc.nn.LearnedDiffusion(4, init_time=t)
    assert torch.allclose(tc.nn.LearnedDiffusion(2, init_time=1e30).time, torch.tensor(1e30))
