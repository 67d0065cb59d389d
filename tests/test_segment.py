"""The part segmentation example: labels, the train/evaluate round trip, its report and errors.

Synthetic data: capsules (randomly stretched, rotated, moved, scaled) whose faces are labelled
"cap" or "body" by their position along the axis, and discs labelled "rim" / "face" by their
normal; one test runs the CLI on a subset of SHREC 2007 with the Labeled PSB parts when
../shared/data is there.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import torchcotan as tc
from torchcotan.examples.classify import read_labels
from torchcotan.examples.segment import SegConfig, area_accuracy, read_face_labels, read_parts
from torchcotan.examples.segment.cli import main
from torchcotan.examples.segment.preprocess import prepare
from torchcotan.examples.volumes.cli import main as volumes_main
from torchcotan.io import load_mesh, save_mesh
from torchcotan.meshes import kuhn_grid

SHARED = Path(
    os.environ.get(
        "TORCHCOTAN_SHARED_DATA", Path(__file__).resolve().parent.parent.parent / "shared/data"
    )
)
QUICK = ["--k", "16", "--hks", "8", "--wks", "0", "--width", "12", "--blocks", "2"]
QUICK += ["--epochs", "30", "--lr", "0.01", "--batch-size", "2", "--no-progress"]
QUICK += ["--augment", "1"]  # the default, 4 stretched copies, prepares 5 times the meshes


def _capsule(rng: np.random.Generator) -> tuple[trimesh.Trimesh, np.ndarray]:
    mesh = trimesh.creation.capsule(2.0 * rng.uniform(0.8, 1.2), 0.5, count=[12, 12])
    centroids = mesh.triangles_center
    labels = (np.abs(centroids[:, 2]) > 1.0).astype(int)  # 1: the caps, 0: the body
    return mesh, labels


def _disc(rng: np.random.Generator) -> tuple[trimesh.Trimesh, np.ndarray]:
    mesh = trimesh.creation.cylinder(1.0, 0.2 * rng.uniform(0.8, 1.2), sections=24)
    mesh = mesh.subdivide().subdivide()
    labels = (np.abs(mesh.face_normals[:, 2]) < 0.5).astype(int)  # 1: the rim, 0: the faces
    return mesh, labels


def _place(mesh: trimesh.Trimesh, rng: np.random.Generator) -> trimesh.Trimesh:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    verts = rng.uniform(0.5, 5.0) * np.asarray(mesh.vertices) @ q + rng.normal(size=3)
    return trimesh.Trimesh(verts, mesh.faces, process=False)


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("seg")
    (root / "meshes").mkdir()
    (root / "seg").mkdir()
    rng = np.random.default_rng(0)
    rows = []
    for kind, make in (("capsule", _capsule), ("disc", _disc)):
        for i in range(6):
            mesh, labels = make(rng)
            name = f"{kind}_{i}"
            _place(mesh, rng).export(root / "meshes" / f"{name}.off")
            (root / "seg" / f"{name}.seg").write_text("\n".join(map(str, labels)) + "\n")
            rows.append((f"{name}.off", kind))
    with open(root / "meshes" / "labels.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([("file", "category"), *rows])
    with open(root / "seg" / "parts.csv", "w", newline="") as fh:
        csv.writer(fh).writerows(
            [
                ("category", "part", "name"),
                ("capsule", 0, "body"),
                ("capsule", 1, "cap"),
                ("disc", 0, "face"),
                ("disc", 1, "rim"),
            ]
        )
    return root


def _run(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(args))
    return rc, out.getvalue(), err.getvalue()


def _accuracy(text: str) -> float:
    first = text.splitlines()[0]
    match = re.fullmatch(r"accuracy: (\d+\.\d+)%", first)
    assert match, text
    return float(match.group(1)) / 100


def test_train_evaluate_round_trip(data: Path, tmp_path: Path) -> None:
    model = tmp_path / "model.pt"
    meshes, seg = str(data / "meshes"), str(data / "seg")
    cache = ["--cache", str(tmp_path / "cache")]
    rc, out, err = _run("train", meshes, "--seg", seg, "--out", str(model), *cache, *QUICK)
    assert rc == 0, err
    assert "12 meshes in 2 categories; 8 to train on, 4 held out" in out
    rc, out, err = _run(
        "evaluate", meshes, "--seg", seg, "--model", str(model), *cache, "--no-progress"
    )
    assert rc == 0, err
    lines = out.splitlines()
    assert _accuracy(out) > 0.8, out  # chance is about 0.5
    per = {line.split()[0]: float(line.split()[1].rstrip("%")) for line in lines[1:3]}
    assert set(per) == {"capsule", "disc"}
    assert abs(sum(per.values()) / 2 - 100 * _accuracy(out)) < 0.01  # the mean over categories
    assert "left out 8 training meshes" in out


def test_unreadable_meshes_and_labels_are_listed(data: Path, tmp_path: Path) -> None:
    meshes = tmp_path / "meshes"
    shutil.copytree(data / "meshes", meshes)
    seg = tmp_path / "seg"
    shutil.copytree(data / "seg", seg)
    (meshes / "disc_5.off").write_text("OFF\n3 1 0\n0 0 0\n")  # truncated
    (seg / "capsule_5.seg").write_text("0\n1\n")  # too few labels
    model = tmp_path / "model.pt"
    rc, _, err = _run(
        "train",
        str(meshes),
        "--seg",
        str(seg),
        "--out",
        str(model),
        "--test-fraction",
        "0",
        *QUICK,
        "--epochs",
        "2",
        "--no-cache",
    )
    assert rc == 0, err
    rc, out, _ = _run(
        "evaluate",
        str(meshes),
        "--seg",
        str(seg),
        "--model",
        str(model),
        "--all",
        "--no-cache",
        "--no-progress",
    )
    assert rc == 0
    assert "not evaluated (2 could not be read):" in out
    assert re.search(r"disc_5.off: ValueError: .*declares", out)
    assert re.search(r"capsule_5.off: ValueError: .*holds 2 labels for a mesh of", out)


def test_test_fraction_zero_and_another_folder(data: Path, tmp_path: Path) -> None:
    model = tmp_path / "model.pt"
    rc, out, err = _run(
        "train",
        str(data / "meshes"),
        "--seg",
        str(data / "seg"),
        "--out",
        str(model),
        "--test-fraction",
        "0",
        *QUICK,
        "--epochs",
        "2",
        "--no-cache",
    )
    assert rc == 0, err
    assert "12 to train on, 0 held out" in out
    ckpt = torch.load(model, weights_only=True)
    assert ckpt["split"]["test"] == []
    other = tmp_path / "other"
    other.mkdir()
    shutil.copy(data / "meshes" / "capsule_0.off", other / "renamed.off")  # a training mesh
    rng = np.random.default_rng(7)
    mesh, labels = _capsule(rng)
    _place(mesh, rng).export(other / "new.off")
    (tmp_path / "seg2").mkdir()
    shutil.copy(data / "seg" / "parts.csv", tmp_path / "seg2")
    shutil.copy(data / "seg" / "capsule_0.seg", tmp_path / "seg2" / "renamed.seg")
    (tmp_path / "seg2" / "new.seg").write_text("\n".join(map(str, labels)))
    (other / "labels.csv").write_text("file,category\nrenamed.off,capsule\nnew.off,capsule\n")
    rc, out, err = _run(
        "evaluate",
        str(other),
        "--seg",
        str(tmp_path / "seg2"),
        "--model",
        str(model),
        "--no-cache",
        "--no-progress",
    )
    assert rc == 0, err
    assert "(1 meshes)" in out and "left out 1 training meshes" in out


def test_bad_input_exits_2(data: Path, tmp_path: Path) -> None:
    rc, _, err = _run("train", str(data / "meshes"), "--seg", str(tmp_path), "--no-progress")
    assert rc == 2 and "parts file not found" in err
    rc, _, err = _run(
        "evaluate",
        str(data / "meshes"),
        "--seg",
        str(data / "seg"),
        "--model",
        str(tmp_path / "none.pt"),
    )
    assert rc == 2 and "model file not found" in err
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(bytes(range(256)) * 2)
    rc, _, err = _run(
        "evaluate", str(data / "meshes"), "--seg", str(data / "seg"), "--model", str(garbage)
    )
    assert rc == 2 and "(not a torch file of tensors" in err and "weights_only" not in err
    rc, _, err = _run(
        "train", str(data / "meshes"), "--seg", str(data / "seg"), "--out", str(tmp_path)
    )
    assert rc == 2 and "--out must be a file path" in err
    with pytest.raises(ValueError, match=r"wks must be >= 0"):
        SegConfig(wks=-1)


def test_label_files_are_checked(tmp_path: Path) -> None:
    (tmp_path / "a.seg").write_text("0\n1\n2\n")
    assert read_face_labels(tmp_path / "a.seg", 3, 3).tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match=r"part ids in \[0, 2\], expected 0..1"):
        read_face_labels(tmp_path / "a.seg", 3, 2)
    with pytest.raises(ValueError, match=r"holds 3 labels for a mesh of 4 faces"):
        read_face_labels(tmp_path / "a.seg", 4, 3)
    (tmp_path / "parts.csv").write_text("category,part,name\ncup,0,body\ncup,2,handle\n")
    with pytest.raises(ValueError, match=r"parts of 'cup' must be numbered 0..1, got \[0, 2\]"):
        read_parts(tmp_path)


def test_area_accuracy_weights_by_area() -> None:
    class _S:
        area = torch.tensor([1.0, 3.0])
        labels = torch.tensor([0, 1])

    assert area_accuracy(torch.tensor([0, 0]), _S()) == 0.25  # type: ignore[arg-type]
    assert area_accuracy(torch.tensor([1, 1]), _S()) == 0.75  # type: ignore[arg-type]


@pytest.mark.skipif(not (SHARED / "psb_seg").is_dir(), reason="no ../shared/data/psb_seg")
def test_cli_on_a_psb_subset(tmp_path: Path) -> None:
    subset = ["--categories", "cup,glasses,table", "--max-per-category", "6"]
    common = ["--seg", str(SHARED / "psb_seg"), "--cache", str(tmp_path / "cache"), *subset]
    model = tmp_path / "model.pt"
    args = [
        "--k",
        "32",
        "--width",
        "16",
        "--blocks",
        "2",
        "--epochs",
        "15",
        "--lr",
        "0.005",
        "--augment",
        "1",
        "--no-progress",
    ]
    rc, _, err = _run("train", str(SHARED / "shrec07"), "--out", str(model), *common, *args)
    assert rc == 0, err
    rc, out, err = _run(
        "evaluate", str(SHARED / "shrec07"), "--model", str(model), *common, "--no-progress"
    )
    assert rc == 0, err
    assert _accuracy(out) > 0.7, out


# ----------------------------------------------------------------------------- tetrahedral volumes
@pytest.fixture(scope="module")
def rods(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """6 tetrahedral rods (jittered Kuhn grids, moved and scaled), each tet labelled "end" or
    "middle" by its position along the rod; one ``.seg`` line per tet."""
    root = tmp_path_factory.mktemp("rods")
    (root / "meshes").mkdir()
    (root / "seg").mkdir()
    rng = np.random.default_rng(0)
    rows = []
    for i in range(6):
        verts, tets = kuhn_grid(3, 4, jitter=0.2, seed=i)
        verts = verts * torch.tensor([3.0 * rng.uniform(0.9, 1.1), 1.0, 1.0])
        x = verts[tets].mean(1)[:, 0]
        labels = ((x - x.mean()).abs() > 0.25 * (x.max() - x.min())).long()  # 1: the two ends
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        moved = rng.uniform(0.5, 5.0) * verts @ torch.tensor(q) + torch.tensor(rng.normal(size=3))
        save_mesh(root / "meshes" / f"rod_{i}.mesh", moved, tets)
        (root / "seg" / f"rod_{i}.seg").write_text("\n".join(map(str, labels.tolist())) + "\n")
        rows.append((f"rod_{i}.mesh", "rod"))
    with open(root / "meshes" / "labels.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([("file", "category"), *rows])
    (root / "seg" / "parts.csv").write_text("category,part,name\nrod,0,middle\nrod,1,end\n")
    return root


def test_train_evaluate_on_tet_volumes_weights_by_volume(rods: Path, tmp_path: Path) -> None:
    model = tmp_path / "model.pt"
    meshes, seg = str(rods / "meshes"), str(rods / "seg")
    cache = ["--cache", str(tmp_path / "cache")]
    rc, out, err = _run("train", meshes, "--seg", seg, "--out", str(model), *cache, *QUICK)
    assert rc == 0, err
    assert "6 meshes in 1 categories; 4 to train on, 2 held out" in out and "skipped" not in out
    rc, out, err = _run("evaluate", meshes, "--seg", seg, "--model", str(model), *cache)
    assert rc == 0, err
    assert _accuracy(out) > 0.8, out  # the ends are 40% of the volume
    config = SegConfig(k=16, hks=8, wks=0)
    entries = read_labels(rods / "meshes")[:1]
    (sample,), failures = prepare(entries, rods / "meshes", rods / "seg", read_parts(seg), config)
    assert not failures
    verts, tets = load_mesh(rods / "meshes" / "rod_0.mesh")
    assert sample.labels.shape == (tets.shape[0],) and sample.ops.simplices.shape == tets.shape
    torch.testing.assert_close(sample.area, tc.simplex_volumes(verts, tets))  # the tet volumes
    # the picture of a held-out volume and its prediction, cut open
    png = tmp_path / "parts.png"
    picture = ["picture", str(model), meshes, "--seg", seg, "--cut", "x:0.5", "--out", str(png)]
    with contextlib.redirect_stdout(io.StringIO()):
        assert volumes_main(picture) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_tet_label_files_are_checked(rods: Path, tmp_path: Path) -> None:
    seg = tmp_path / "seg"
    shutil.copytree(rods / "seg", seg)
    (seg / "rod_0.seg").write_text("0\n1\n")
    config = SegConfig(k=16, hks=8, wks=0)
    entries = read_labels(rods / "meshes")[:1]
    samples, failures = prepare(entries, rods / "meshes", seg, read_parts(seg), config)
    assert not samples
    assert re.search(r"holds 2 labels for a mesh of 384 faces", failures["rod_0.mesh"])


def test_robust_keeps_every_face_as_given(data: Path, tmp_path: Path) -> None:
    # a mesh with a repeated face and a needle: --robust keeps both (no cleaning, no face map)
    verts, faces = load_mesh(data / "meshes" / "capsule_0.off")
    F = faces.shape[0]
    needle = torch.tensor([[faces[0, 0], faces[0, 1], verts.shape[0]]])
    tip = (0.5 * (verts[faces[0, 0]] + verts[faces[0, 1]]) + 1e-9)[None]
    bad = tmp_path / "meshes"
    bad.mkdir()
    save_mesh(bad / "bad.off", torch.cat([verts, tip]), torch.cat([faces, faces[:1], needle]))
    labels = (data / "seg" / "capsule_0.seg").read_text().split()
    seg = tmp_path / "seg"
    shutil.copytree(data / "seg", seg)
    (seg / "bad.seg").write_text("\n".join([*labels, labels[0], labels[0]]) + "\n")
    (bad / "labels.csv").write_text("file,category\nbad.off,capsule\n")
    entries = read_labels(bad, "labels.csv")
    parts = read_parts(seg)
    for robust, kept_all in ((True, True), (False, False)):
        config = SegConfig(k=8, hks=4, wks=0, robust=robust)
        with pytest.warns(tc.io.MeshFileWarning):
            samples, failures = prepare(entries, bad, seg, parts, config, None, False)
        assert not failures
        (s,) = samples
        assert s.labels.shape == (F + 2,)
        assert bool(s.kept.all()) == kept_all
        if robust:
            assert torch.equal(s.source, torch.arange(F + 2))
            assert s.ops.simplices.shape[0] == F + 2
            assert bool(torch.isfinite(s.features).all())


def test_evaluations_of_nothing_or_of_untrained_categories_exit_2(
    data: Path, tmp_path: Path
) -> None:
    """An evaluation where every mesh failed printed "accuracy: nan%" with exit 0; categories
    the model never trained were scored by untrained heads (13% "accuracy")."""
    meshes, seg, model = tmp_path / "meshes", str(data / "seg"), tmp_path / "model.pt"
    shutil.copytree(data / "meshes", meshes)
    common = ["--seg", seg, "--no-cache"]
    rc, _, err = _run(
        "train", str(meshes), *common, "--out", str(model), "--categories", "capsule", *QUICK
    )
    assert rc == 0, err
    rc, _, err = _run("evaluate", str(meshes), *common, "--model", str(model), "--no-progress")
    assert rc == 2 and "categories ['disc'] of the labels file were not trained" in err
    for i in range(6):
        (meshes / f"capsule_{i}.off").write_text("OFF\n3 1 0\n0 0 0\n")  # truncated
    rc, out, err = _run(
        "evaluate",
        str(meshes),
        *common,
        "--model",
        str(model),
        "--categories",
        "capsule",
        "--all",
        "--no-progress",
    )
    assert rc == 2 and "no mesh could be evaluated: all 6 failed: capsule_0.off" in err, out


def test_settings_and_part_tables_are_checked(data: Path, tmp_path: Path) -> None:
    """--lr inf trained a model of NaN parameters and saved it; 1e300 crashed inside Adam;
    short rows of parts.csv raised AttributeError, repeated part ids were merged; a .seg line
    of two ids counted as two lines."""
    meshes, seg = str(data / "meshes"), str(data / "seg")
    for lr in ("inf", "nan", "1e300"):
        rc, _, err = _run(
            "train", meshes, "--seg", seg, "--out", str(tmp_path / "m.pt"), "--lr", lr
        )
        assert rc == 2 and re.search(r"lr must be (finite|> 0 and below)", err), err
    assert not (tmp_path / "m.pt").exists()
    with pytest.raises(ValueError, match=r"label_smoothing must be finite"):
        SegConfig(label_smoothing=float("nan"))
    from torchcotan.examples.classify.training import check_converging

    with pytest.raises(ValueError, match=r"training diverged in epoch 3 \(mean loss nan\)"):
        check_converging(float("nan"), 3)
    for body, message in (
        ("cup,2\n", r"line 2: the row has no name"),
        ("cup\n", r"line 2: the row has no part, name"),
        ("cup,0,body\ncup,0,handle\n", r"line 3: part 0 of 'cup' is listed twice \('body', then"),
    ):
        (tmp_path / "parts.csv").write_text("category,part,name\n" + body)
        with pytest.raises(ValueError, match=message):
            read_parts(tmp_path)
    (tmp_path / "parts.csv").write_text("category,part,name\ncup,0,left,arm\n")
    with pytest.raises(ValueError, match=r"line 2: the row has more fields .*\['arm'\]"):
        read_parts(tmp_path)
    (tmp_path / "bom.seg").write_bytes(b"\xef\xbb\xbf0\r\n1\r\n2 \r\n\r\n")  # BOM, CRLF
    assert read_face_labels(tmp_path / "bom.seg", 3, 3).tolist() == [0, 1, 2]
    (tmp_path / "b.seg").write_text("0\n1 2\n")
    with pytest.raises(ValueError, match=r"one integer part id per line, got '1 2' on line 2"):
        read_face_labels(tmp_path / "b.seg", 3, 3)
