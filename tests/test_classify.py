"""The mesh classification example: labels, split, the train/evaluate round trip and its errors.

Most tests use small synthetic shapes (four kinds of closed surface, randomly stretched, rotated,
moved and scaled) written as OFF files; one runs the CLI on a subset of SHREC 2007 when
../shared/data/shrec07 (or $TORCHCOTAN_SHREC07) exists.
"""

from __future__ import annotations

import contextlib
import csv
import io
import itertools
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import torchcotan as tc
from torchcotan.examples import classify
from torchcotan.examples.classify import Config, Entry, main, read_labels, split_per_category
from torchcotan.io import save_mesh
from torchcotan.meshes import kuhn_grid

SHREC07 = Path(
    os.environ.get(
        "TORCHCOTAN_SHREC07", Path(__file__).resolve().parent.parent.parent / "shared/data/shrec07"
    )
)
SHAPES = ("sphere", "torus", "capsule", "disc")
QUICK = ["--k", "16", "--hks", "8", "--width", "16", "--blocks", "2", "--epochs", "25"]
QUICK += ["--batch-size", "2", "--lr", "0.005", "--no-progress"]


def _shape(kind: str, rng: np.random.Generator) -> trimesh.Trimesh:
    if kind == "sphere":
        mesh = trimesh.creation.icosphere(2)
    elif kind == "torus":
        mesh = trimesh.creation.torus(1.0, 0.35, major_sections=24, minor_sections=10)
    elif kind == "capsule":
        mesh = trimesh.creation.capsule(2.0, 0.5, count=[12, 12])
    else:  # a flattened sphere
        mesh = trimesh.creation.icosphere(2)
        mesh.vertices *= [1.0, 1.0, 0.3]
    verts = np.asarray(mesh.vertices) * rng.uniform(0.9, 1.1, size=3)
    verts = verts + rng.normal(scale=0.005, size=verts.shape)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    verts = rng.uniform(0.5, 20.0) * verts @ q + rng.normal(scale=5.0, size=3)
    return trimesh.Trimesh(verts, mesh.faces, process=False)


def _write_labels(path: Path, rows: list[tuple[str, str]], header: tuple[str, str]) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)


@pytest.fixture(scope="module")
def shapes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """4 categories x 6 meshes (OFF) with labels.csv."""
    root = tmp_path_factory.mktemp("shapes")
    rng = np.random.default_rng(0)
    rows = []
    for kind in SHAPES:
        for i in range(6):
            name = f"{kind}_{i}.off"
            _shape(kind, rng).export(root / name)
            rows.append((name, kind))
    _write_labels(root / "labels.csv", rows, ("file", "category"))
    return root


@pytest.fixture(scope="module")
def trained(shapes: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The CLI's train on the synthetic shapes: (model path, its stdout)."""
    out = tmp_path_factory.mktemp("model") / "model.pt"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(
            ["train", str(shapes), "--out", str(out), "--cache", str(shapes / "cache"), *QUICK]
        )
    assert rc == 0, buf.getvalue()
    return out, buf.getvalue()


def _accuracy(text: str) -> float:
    match = re.search(r"accuracy: (\d+)/(\d+)", text)
    assert match, text
    return int(match[1]) / int(match[2])


# ----------------------------------------------------------------------------- split and labels
def test_split_is_per_category_disjoint_and_seeded() -> None:
    entries = [Entry(f"a{i:02d}", "a") for i in range(15)]
    entries += [Entry(f"b{i}", "b") for i in range(7)] + [Entry("c0", "c"), Entry("c1", "c")]
    train, test = split_per_category(entries, 1 / 3, seed=0)
    assert {e.file for e in train}.isdisjoint({e.file for e in test})
    assert sorted(train + test, key=lambda e: e.file) == sorted(entries, key=lambda e: e.file)
    held = {c: sum(e.category == c for e in test) for c in "abc"}
    assert held == {"a": 5, "b": 2, "c": 1}  # round(n / 3), at least 1 and at most n - 1
    again, _ = split_per_category(list(reversed(entries)), 1 / 3, seed=0)
    assert again == train  # the order of the rows does not matter
    other, _ = split_per_category(entries, 1 / 3, seed=1)
    assert other != train
    with pytest.raises(ValueError, match="at least 2 meshes"):
        split_per_category([*entries, Entry("d0", "d")], 1 / 3, seed=0)
    with pytest.raises(ValueError, match="test_fraction"):
        split_per_category(entries, 1.0, seed=0)


def test_split_with_test_fraction_zero_holds_out_nothing() -> None:
    entries = [Entry(f"b{i}", "b") for i in range(3)] + [Entry("a1", "a"), Entry("a0", "a")]
    entries.append(Entry("c0", "c"))  # one mesh is enough when none is held out
    train, test = split_per_category(entries, 0.0, seed=0)
    assert test == []
    assert train == sorted(entries, key=lambda e: (e.category, e.file))
    assert Config(test_fraction=0).test_fraction == 0
    with pytest.raises(ValueError, match=r"test_fraction must be in \[0, 1\), got 1"):
        Config(test_fraction=1)
    with pytest.raises(ValueError, match=r"test_fraction must be in \[0, 1\), got -0.1"):
        split_per_category(entries, -0.1, seed=0)


def test_read_labels_errors(shapes: Path, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"labels file not found: .*'file' and 'category'"):
        read_labels(shapes, tmp_path / "nope.csv")
    with pytest.raises(FileNotFoundError, match="data directory not found"):
        read_labels(tmp_path / "nowhere")
    bad = tmp_path / "columns.csv"
    _write_labels(bad, [("sphere_0.off", "sphere")], ("file", "label"))
    with pytest.raises(
        ValueError, match=r"has columns \['file', 'label'\].*category column 'category'"
    ):
        read_labels(shapes, bad)
    assert read_labels(shapes, bad, category_column="label") == [Entry("sphere_0.off", "sphere")]
    missing = tmp_path / "missing.csv"
    _write_labels(
        missing, [("sphere_0.off", "sphere"), ("gone.off", "sphere")], ("file", "category")
    )
    with pytest.raises(FileNotFoundError, match=r"1 of the 2 meshes .* 'gone.off'"):
        read_labels(shapes, missing)
    twice = tmp_path / "twice.csv"
    _write_labels(twice, [("sphere_0.off", "sphere")] * 2, ("file", "category"))
    with pytest.raises(ValueError, match="listed twice"):
        read_labels(shapes, twice)
    with pytest.raises(ValueError, match=r"categories \['cube'\] are not in"):
        read_labels(shapes, categories=["cube"])
    subset = read_labels(shapes, categories=["torus", "disc"], max_per_category=2)
    assert [e.file for e in subset] == ["torus_0.off", "torus_1.off", "disc_0.off", "disc_1.off"]


def test_cli_reports_bad_inputs(
    shapes: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train", str(shapes), "--labels", str(tmp_path / "no.csv"), "--no-progress"]) == 2
    assert "labels file not found" in capsys.readouterr().err
    assert main(["evaluate", str(shapes), "--model", str(tmp_path / "no.pt"), "--no-progress"]) == 2
    assert "model file not found" in capsys.readouterr().err
    # one category: a classifier that learns nothing, trained without a word before
    one = ["train", str(shapes), "--categories", "torus", "--out", str(tmp_path / "m.pt")]
    assert main([*one, "--no-progress"]) == 2
    assert "at least 2 categories; the labels name only ['torus']" in capsys.readouterr().err
    assert main(["evaluate", str(shapes), "--model", str(tmp_path / "no.pt"), "--no-progress"]) == 2
    assert "model file not found" in capsys.readouterr().err
    junk = tmp_path / "junk.pt"
    torch.save({"something": 1}, junk)
    assert main(["evaluate", str(shapes), "--model", str(junk)]) == 2
    assert "not a classifier saved by train" in capsys.readouterr().err
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(np.random.default_rng(0).bytes(300))
    assert main(["evaluate", str(shapes), "--model", str(garbage), "--no-progress"]) == 2
    assert "is not a classifier saved by train (not a torch file" in capsys.readouterr().err
    # an --out that cannot be written is refused before any work (training used to end in it)
    for out in (tmp_path, junk / "model.pt"):
        assert main(["train", str(shapes), "--out", str(out), "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert "--out must be a file path" in err or "is a file, not a folder" in err
    with pytest.raises(ValueError, match="dropout"):
        Config(dropout=1.5)


# ----------------------------------------------------------------------------- cleaning
def test_normalize_mesh_drops_fins_degenerate_faces_and_their_vertices() -> None:
    sphere = trimesh.creation.icosphere(2)
    verts = torch.tensor(sphere.vertices) * 7.0 + torch.tensor([1.0, 2.0, 3.0])
    faces = torch.tensor(sphere.faces)
    a, b = (int(i) for i in faces[0, :2])
    tip = (verts[a] + verts[b]) / 2 + 1e-3 * torch.tensor([1.0, 0.0, 0.0])
    extra = torch.stack([tip, verts[a].clone()])  # a fin's tip, and a copy of vertex a
    V = verts.shape[0]
    bad = torch.tensor([[a, b, V], [a, V + 1, b]])  # the fin on edge ab (3 faces), a zero face
    clean_v, clean_f = classify.normalize_mesh(torch.cat([verts, extra]), torch.cat([faces, bad]))
    assert clean_f.shape == faces.shape and clean_v.shape == verts.shape
    torch.testing.assert_close(clean_f, faces)  # vertex order kept
    area = tc.simplex_volumes(clean_v, clean_f).sum()
    torch.testing.assert_close(float(area), 1.0)
    mass = tc.mass_matrix(clean_v, clean_f).values()
    torch.testing.assert_close(
        (mass[:, None] * clean_v).sum(0), torch.zeros(3, dtype=clean_v.dtype)
    )
    # a piece above PIECE_AREA stays, whatever it is attached to
    big = torch.cat([verts, verts + 20.0]), torch.cat([faces, faces + V])
    assert classify.normalize_mesh(*big)[1].shape[0] == 2 * faces.shape[0]
    with pytest.raises(ValueError, match="no faces of positive area"):
        classify.normalize_mesh(torch.zeros(3, 3, dtype=torch.float64), torch.tensor([[0, 1, 2]]))


def test_torch_threads_restores_threads() -> None:
    before = torch.get_num_threads()
    with classify.torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="threads must be >= 1"), classify.torch_threads(0):
        pass


def test_runs_as_a_module() -> None:
    cmd = [sys.executable, "-m", "torchcotan.examples.classify", "evaluate", "--help"]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "--all" in done.stdout and "not used for training" in done.stdout


# ----------------------------------------------------------------------------- round trip
def test_cli_train_evaluate_round_trip(
    trained: tuple[Path, str], shapes: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model, out = trained
    assert "24 meshes in 4 categories" in out and "16 to train on, 8 held out" in out
    assert main(["evaluate", str(shapes), "--model", str(model), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "evaluated on 8 meshes not used for training (16 training meshes left out" in text
    assert _accuracy(text) >= 0.75, text  # chance is 0.25
    for kind in SHAPES:
        assert re.search(rf"^  {kind}\s+\d+/2 ", text, re.MULTILINE), text  # per-class lines
    assert main(["evaluate", str(shapes), "--model", str(model), "--all", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "evaluated on all 24 meshes" in text and _accuracy(text) >= 0.75


def test_checkpoint_holds_split_and_evaluate_uses_it(
    trained: tuple[Path, str], shapes: Path, tmp_path: Path
) -> None:
    model, _ = trained
    ckpt = torch.load(model, weights_only=True)
    assert ckpt["categories"] == sorted(SHAPES)
    assert ckpt["config"]["k"] == 16 and ckpt["config"]["seed"] == 0
    split = ckpt["split"]
    assert set(split["train"]).isdisjoint(split["test"]) and len(split["test"]) == 8
    for kind in SHAPES:  # 2 of every 6 held out
        assert sum(f.startswith(kind) for f in split["test"]) == 2
    result = classify.evaluate(shapes, model, cache=shapes / "cache", progress=False)
    assert sorted(p[0] for p in result.predictions) == sorted(split["test"])
    assert len(result.excluded) == 16 and not result.copies and result.total == 8
    assert result.confusion.shape == (4, 4) and result.confusion.sum() == 8
    # a training mesh under another name is still recognised by its content
    copy = tmp_path / "renamed"
    shutil.copytree(shapes, copy, ignore=shutil.ignore_patterns("cache"))
    first = split["train"][0]
    (copy / first).rename(copy / "renamed.off")
    rows = [
        (("renamed.off" if e.file == first else e.file), e.category) for e in read_labels(shapes)
    ]
    _write_labels(copy / "labels.csv", rows, ("file", "category"))
    again = classify.evaluate(copy, model, cache=shapes / "cache", progress=False)
    assert "renamed.off" not in {p[0] for p in again.predictions}
    assert len(again.excluded) == 16 and again.copies == ["renamed.off"]
    assert "15 training meshes left out, and 1 identical copy of one: renamed.off" in again.report()
    # categories the model does not know
    _write_labels(copy / "other.csv", [("renamed.off", "cube")], ("file", "category"))
    with pytest.raises(ValueError, match=r"categories \['cube'\] .* unknown to the model"):
        classify.evaluate(copy, model, labels="other.csv", progress=False)


def test_train_on_every_mesh_then_evaluate_on_other_files(
    shapes: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows = [(e.file, e.category) for e in read_labels(shapes)]
    first, rest = [r for r in rows if int(r[0][-5]) < 4], [r for r in rows if int(r[0][-5]) >= 4]
    _write_labels(tmp_path / "train.csv", first, ("file", "category"))
    model = tmp_path / "model.pt"
    cache = ["--cache", str(shapes / "cache")]
    args = ["--labels", str(tmp_path / "train.csv"), "--out", str(model), *cache, *QUICK]
    assert main(["train", str(shapes), *args, "--test-fraction", "0"]) == 0
    assert "16 to train on, none held out" in capsys.readouterr().out
    split = torch.load(model, weights_only=True)["split"]
    assert split["test"] == [] and sorted(split["train"]) == sorted(f for f, _ in first)
    # the same folder, another labels file
    _write_labels(tmp_path / "rest.csv", rest, ("file", "category"))
    labels = ["--labels", str(tmp_path / "rest.csv")]
    assert (
        main(["evaluate", str(shapes), "--model", str(model), *labels, *cache, "--no-progress"])
        == 0
    )
    text = capsys.readouterr().out
    assert "evaluated on 8 meshes not used for training (0 training meshes left out" in text
    assert _accuracy(text) >= 0.75, text  # chance is 0.25
    # another folder: new shapes, and one training mesh under another name
    other = tmp_path / "other"
    other.mkdir()
    rng = np.random.default_rng(1)
    rows = []
    for kind in SHAPES:
        for i in range(2):
            _shape(kind, rng).export(other / f"new_{kind}_{i}.off")
            rows.append((f"new_{kind}_{i}.off", kind))
    shutil.copy(shapes / "torus_0.off", other / "copy.off")
    _write_labels(other / "labels.csv", [*rows, ("copy.off", "torus")], ("file", "category"))
    assert main(["evaluate", str(other), "--model", str(model), *cache, "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "evaluated on 8 meshes not used for training" in text
    assert "1 identical copy of one: copy.off" in text
    assert _accuracy(text) >= 0.75, text
    # the training labels file leaves nothing to evaluate
    labels = ["--labels", str(tmp_path / "train.csv")]
    assert main(["evaluate", str(shapes), "--model", str(model), *labels, *cache]) == 2
    assert "nothing to evaluate" in capsys.readouterr().err


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_default_cache_is_the_user_cache_not_the_data_folder(
    shapes: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = tmp_path / "data"
    data.mkdir()
    rows = [(e.file, e.category) for e in read_labels(shapes, max_per_category=3)]
    for name, _ in rows:
        shutil.copy(shapes / name, data / name)
    _write_labels(data / "labels.csv", rows, ("file", "category"))
    before = _snapshot(data)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.chdir(tmp_path)
    model = tmp_path / "out" / "model.pt"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["train", str(data), "--out", str(model), *QUICK, "--epochs", "2"]) == 0
        assert main(["evaluate", str(data), "--model", str(model), "--no-progress"]) == 0
    cache = tmp_path / "xdg" / "torchcotan" / "operators"
    assert f"cache {cache}" in buf.getvalue()
    assert len(list(cache.glob("*.pt"))) == len(rows)  # the training and the test meshes
    assert _snapshot(data) == before  # nothing written, nothing changed in DATA_DIR
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "out", "xdg"]


def test_training_is_deterministic(shapes: Path) -> None:
    config = Config(k=16, hks=8, width=8, blocks=1, epochs=3, batch_size=4)
    runs = [
        classify.train(
            shapes, out=None, config=config, cache=shapes / "cache", progress=False, verbose=False
        )
        for _ in range(2)
    ]
    a, b = (r.checkpoint["state_dict"] for r in runs)
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    other = classify.train(
        shapes,
        out=None,
        config=Config(**{**vars(config), "seed": 1}),
        cache=shapes / "cache",
        progress=False,
        verbose=False,
    )
    assert other.checkpoint["split"] != runs[0].checkpoint["split"]


def test_bad_mesh_is_reported_and_skipped(shapes: Path, tmp_path: Path) -> None:
    data = tmp_path / "data"
    shutil.copytree(shapes, data, ignore=shutil.ignore_patterns("cache"))
    (data / "broken.off").write_text("OFF\n3 1 0\n0 0 0\n1 1 1\n2 2 2\n3 0 1 2\n")  # zero area
    (data / "garbage.off").write_text("this is not a mesh\n")
    rows = [(e.file, e.category) for e in read_labels(data)]
    rows += [("broken.off", "sphere"), ("garbage.off", "torus")]
    _write_labels(data / "labels.csv", rows, ("file", "category"))
    config = Config(k=16, hks=8, width=8, blocks=1, epochs=2, test_fraction=0.4)
    result = classify.train(
        data, out=None, config=config, cache=tmp_path / "cache", progress=False, verbose=False
    )
    bad = {"broken.off", "garbage.off"} & set(result.checkpoint["split"]["train"])
    assert set(result.failures) == bad
    assert all(f not in result.checkpoint["train_digests"] for f in bad)
    evaluated = classify.evaluate(
        data, result.checkpoint, include_all=True, use_cache=False, progress=False
    )
    assert set(evaluated.failures) == {"broken.off", "garbage.off"}
    assert "broken.off" in evaluated.report() and evaluated.total == 24
    assert (
        "no area" in evaluated.failures["broken.off"]
        or "positive area" in evaluated.failures["broken.off"]
    )
    only_bad = data / "only_bad.csv"  # every listed mesh fails: "accuracy: 0/0 = nan%" before
    _write_labels(
        only_bad, [("broken.off", "sphere"), ("garbage.off", "torus")], ("file", "category")
    )
    with pytest.raises(ValueError, match=r"no mesh could be evaluated: all 2 failed: broken.off"):
        classify.evaluate(
            data,
            result.checkpoint,
            labels=only_bad,
            include_all=True,
            use_cache=False,
            progress=False,
        )


# ----------------------------------------------------------------------------- real data
@pytest.mark.skipif(
    not (SHREC07 / "labels.csv").is_file(),
    reason=f"SHREC 2007 data not found at {SHREC07} (set TORCHCOTAN_SHREC07)",
)
def test_cli_on_shrec07_subset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    subset = ["--categories", "airplane,cup,glasses,octopus", "--max-per-category", "6"]
    cache = ["--cache", str(tmp_path / "cache")]
    model = tmp_path / "model.pt"
    args = ["--k", "32", "--width", "16", "--blocks", "2", "--epochs", "15", "--lr", "0.005"]
    rc = main(["train", str(SHREC07), "--out", str(model), *subset, *cache, *args, "--no-progress"])
    assert rc == 0
    assert (
        main(["evaluate", str(SHREC07), "--model", str(model), *subset, *cache, "--no-progress"])
        == 0
    )
    text = capsys.readouterr().out
    assert "evaluated on 8 meshes not used for training" in text
    assert _accuracy(text) >= 0.6, text  # chance is 0.25


# ----------------------------------------------------------------------------- tetrahedral volumes
BOXES = {"cube": (1.0, 1.0, 1.0), "slab": (1.0, 1.0, 0.3), "rod": (1.0, 0.3, 0.3)}


def _moved(verts: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return rng.uniform(0.5, 20.0) * verts @ torch.tensor(q) + torch.tensor(rng.normal(size=3))


@pytest.fixture(scope="module")
def boxes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 kinds of box x 6 tetrahedral volumes (Medit .mesh, jittered Kuhn grids), labels.csv."""
    root = tmp_path_factory.mktemp("boxes")
    rng = np.random.default_rng(0)
    rows = []
    for kind, size in BOXES.items():
        for i in range(6):
            verts, tets = kuhn_grid(3, 4, jitter=0.2, seed=int(rng.integers(1 << 30)))
            verts = verts * torch.tensor(size) * torch.tensor(rng.uniform(0.9, 1.1, size=3))
            name = f"{kind}_{i}.mesh"
            save_mesh(root / name, _moved(verts, rng), tets)
            rows.append((name, kind))
    _write_labels(root / "labels.csv", rows, ("file", "category"))
    return root


def test_cli_train_evaluate_on_tet_volumes(boxes: Path, tmp_path: Path) -> None:
    model = tmp_path / "model.pt"
    cache = ["--cache", str(tmp_path / "cache")]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["train", str(boxes), "--out", str(model), *cache, *QUICK]) == 0
        assert main(["evaluate", str(boxes), "--model", str(model), *cache, "--no-progress"]) == 0
    text = buf.getvalue()
    assert "18 meshes in 3 categories" in text and "12 to train on, 6 held out" in text
    assert "skipped" not in text and "not evaluated" not in text
    assert _accuracy(text) >= 0.8, text  # chance is 1/3


def test_volume_features_are_rigid_motion_and_scale_invariant(tmp_path: Path) -> None:
    verts, tets = kuhn_grid(3, 4, jitter=0.2)
    verts = verts * torch.tensor([1.0, 0.7, 0.4])
    save_mesh(tmp_path / "a.mesh", verts, tets)
    save_mesh(tmp_path / "b.mesh", _moved(verts, np.random.default_rng(3)), tets)
    config = Config(k=16, hks=8)
    a, ops = classify.mesh_features(tmp_path / "a.mesh", config)
    b, _ = classify.mesh_features(tmp_path / "b.mesh", config)
    assert a.shape == (verts.shape[0], 8 + 2)
    torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(
        float(tc.simplex_volumes(*classify.normalize_mesh(verts, tets)).sum()), 1.0
    )
    assert ops.evecs.shape == (verts.shape[0], 16)


@pytest.mark.parametrize("n", [2, 3])
def test_extrinsic_features_of_full_dimensional_meshes_are_depths(n: int) -> None:
    verts, simplices = kuhn_grid(n, 4, jitter=0.2)
    verts, simplices = classify.normalize_mesh(verts, simplices)
    ops = tc.compute_operators(verts, simplices, k=8, gradients=False)
    features = classify.preprocess.extrinsic_features(verts, simplices, ops)
    torch.testing.assert_close(features[:, 0], verts.norm(dim=1).log())
    grid = kuhn_grid(n, 4)[0]  # the unjittered positions tell the boundary vertices
    on_boundary = ((grid == 0) | (grid == 1)).any(1)
    lengths = [
        float((verts[i] - verts[j]).norm())
        for s in simplices.tolist()
        for i, j in itertools.combinations(s, 2)
    ]
    h = sum(lengths) / len(lengths)  # over the edges of every simplex
    depth = torch.cdist(verts, verts[on_boundary]).min(1).values
    torch.testing.assert_close(features[:, 1], (depth + h).log())
    assert bool((features[on_boundary, 1] == features[on_boundary, 1][0]).all())


def test_a_labels_file_that_is_not_utf8_is_named(tmp_path: Path) -> None:
    bad = tmp_path / "labels.csv"
    bad.write_bytes(b"file,category\n\xff\xfe.off,cat\n")
    with pytest.raises(ValueError, match=r"labels file .*labels.csv' is not UTF-8 text"):
        read_labels(tmp_path, bad)
    bom = tmp_path / "bom.csv"  # a byte order mark (spreadsheet exports) is not a column name
    bom.write_bytes("\ufefffile,category\na.off,cat\n".encode())
    (tmp_path / "a.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    assert [e.category for e in read_labels(tmp_path, bom)] == ["cat"]


@pytest.mark.parametrize("tool", ["classify", "segment"])
def test_cli_default_labels_are_the_data_folders_not_the_current_ones(
    tool: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A labels.csv in the current folder (the training folder, say) was read before
    DATA_DIR/labels.csv: evaluating another folder scored against the wrong labels."""
    import importlib

    cli = importlib.import_module(f"torchcotan.examples.{tool}.cli")
    seen: list[object] = []

    def fake_evaluate(data_dir: str, **kwargs: object) -> object:
        seen.append(kwargs["labels"])
        raise ValueError("stop here")

    monkeypatch.setattr(cli, "evaluate", fake_evaluate)
    (tmp_path / "labels.csv").write_text("file,category\n")  # in the current folder
    monkeypatch.chdir(tmp_path)
    other = tmp_path / "other"
    extra = ["--seg", str(tmp_path)] if tool == "segment" else []
    assert cli.main(["evaluate", str(other), "--model", "m.pt", "--no-progress", *extra]) == 2
    assert Path(str(seen[-1])) == other.absolute() / "labels.csv"
    given = ["--labels", "labels.csv"]  # an explicit relative path is still the current folder's
    assert (
        cli.main(["evaluate", str(other), "--model", "m.pt", "--no-progress", *extra, *given]) == 2
    )
    assert str(seen[-1]) == "labels.csv"
