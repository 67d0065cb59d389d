"""The segmentation's stretch augmentation: the stretches, the copies of the training meshes and
their use in training."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from torchcotan.examples.classify import read_labels
from torchcotan.examples.segment import SegConfig, evaluate, fit, read_parts, train
from torchcotan.examples.segment.augment import random_stretch
from torchcotan.examples.segment.preprocess import prepare


@pytest.mark.parametrize("m", [2, 3, 4])
def test_random_stretch_is_a_stretch_along_orthogonal_axes(m: int) -> None:
    for strength in (0.0, 0.4, 2.0):
        A = random_stretch(m, strength, torch.Generator().manual_seed(1))
        assert A.shape == (m, m) and A.dtype == torch.float64
        torch.testing.assert_close(A, A.T, rtol=0, atol=1e-14)
        d = torch.linalg.eigvalsh(A)
        assert bool((d.log().abs() <= strength + 1e-12).all()), (strength, d)
        if strength == 0.0:
            torch.testing.assert_close(A, torch.eye(m, dtype=torch.float64))
    # seeded: the same generator state gives the same stretch, another seed another one
    a = random_stretch(m, 0.4, torch.Generator().manual_seed(7))
    assert torch.equal(a, random_stretch(m, 0.4, torch.Generator().manual_seed(7)))
    assert not torch.allclose(a, random_stretch(m, 0.4, torch.Generator().manual_seed(8)))


def test_random_stretch_axes_are_uniform() -> None:
    """The axis of the largest factor is spread over the sphere, not along coordinate axes:
    for a uniform unit vector in R^3 the sum of the fourth powers of its components averages
    3/5 (1 for a coordinate axis), and |u_1| is uniform on [0, 1]."""
    gen = torch.Generator().manual_seed(0)
    u = torch.stack([torch.linalg.eigh(random_stretch(3, 1.0, gen))[1][:, -1] for _ in range(2000)])
    assert abs(float((u**4).sum(1).mean()) - 0.6) < 0.02
    quartiles = torch.quantile(u[:, 0].abs(), torch.tensor([0.25, 0.5, 0.75], dtype=u.dtype))
    torch.testing.assert_close(
        quartiles, torch.tensor([0.25, 0.5, 0.75], dtype=u.dtype), atol=0.04, rtol=0
    )


def test_random_stretch_refuses_bad_settings() -> None:
    gen = torch.Generator()
    with pytest.raises(ValueError, match=r"strength must be >= 0, got nan"):
        random_stretch(3, float("nan"), gen)
    with pytest.raises(ValueError, match=r"strength must be >= 0, got -1"):
        random_stretch(3, -1.0, gen)
    with pytest.raises(ValueError, match=r"m must be an int >= 1, got 0"):
        random_stretch(0, 0.1, gen)
    with pytest.raises(ValueError, match=r"augment must be >= 0, got -1"):
        SegConfig(augment=-1)
    with pytest.raises(ValueError, match=r"stretch must be in \[0, 3.0\].*got 4.0"):
        SegConfig(stretch=4.0)
    with pytest.raises(ValueError, match=r"stretch must be finite"):
        SegConfig(stretch=float("inf"))
    with pytest.raises(TypeError, match=r"augment must be an int, got 1.5"):
        SegConfig(augment=1.5)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def capsules(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """4 capsules of different lengths, faces labelled "cap" / "body" by their height."""
    root = tmp_path_factory.mktemp("stretch")
    rows = []
    for i in range(4):
        mesh = trimesh.creation.capsule(1.5 + 0.3 * i, 0.5, count=[10, 10])
        labels = (np.abs(mesh.triangles_center[:, 2]) > 0.75 + 0.15 * i).astype(int)
        mesh.export(root / f"c{i}.off")
        (root / f"c{i}.seg").write_text("\n".join(map(str, labels)) + "\n")
        rows.append((f"c{i}.off", "capsule"))
    with open(root / "labels.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([("file", "category"), *rows])
    (root / "parts.csv").write_text("category,part,name\ncapsule,0,body\ncapsule,1,cap\n")
    return root


def test_stretched_copies_keep_labels_and_change_features(capsules: Path) -> None:
    config = SegConfig(k=12, hks=4, wks=0)
    entries = read_labels(capsules)
    parts = read_parts(capsules)
    plain, failed = prepare(entries, capsules, capsules, parts, config, None, False)
    assert not failed
    copy, _ = prepare(entries, capsules, capsules, parts, config, None, False, stretch_seed=3)
    again, _ = prepare(entries, capsules, capsules, parts, config, None, False, stretch_seed=3)
    for p, c, a in zip(plain, copy, again, strict=True):
        assert torch.equal(p.labels, c.labels) and c.features.shape == p.features.shape
        assert not torch.allclose(p.features, c.features, atol=1e-3)  # another shape
        assert torch.equal(c.features, a.features)  # seeded
        # the unit-area normalisation: the stretched copy has unit area too
        assert abs(float(c.ops.mass.sum()) - 1.0) < 1e-4


def test_training_draws_from_the_copies(capsules: Path, tmp_path: Path) -> None:
    config = SegConfig(k=12, hks=4, wks=0, width=8, blocks=1, epochs=2, augment=2, test_fraction=0)
    result = train(
        capsules,
        "labels.csv",
        capsules,
        tmp_path / "m.pt",
        config,
        use_cache=False,
        progress=False,
        verbose=False,
    )
    assert result.checkpoint["config"]["augment"] == 2
    entries = read_labels(capsules)
    parts = read_parts(capsules)
    samples, _ = prepare(entries, capsules, capsules, parts, config, None, False)
    # variants of the wrong length are refused; variants whose features differ change the
    # training (so they are used), the same ones give the same model (seeded draws)
    with pytest.raises(ValueError, match=r"variants must have one sequence per sample \(4\)"):
        fit(samples, parts, config, False, [[]])
    copies, _ = prepare(entries, capsules, capsules, parts, config, None, False, stretch_seed=5)
    variants = [[c] for c in copies]
    m1, *_ = fit(samples, parts, config, False, variants)
    m2, *_ = fit(samples, parts, config, False, variants)
    # the same draws from the generator, with each "copy" the sample itself: only the content
    # of the variants differs from m1's run
    m0, *_ = fit(samples, parts, config, False, [[s] for s in samples])
    w = [dict(m.state_dict()) for m in (m0, m1, m2)]
    assert all(torch.equal(w[1][k], w[2][k]) for k in w[1])
    assert not all(torch.equal(w[0][k], w[1][k]) for k in w[0])


def test_meshes_in_subfolders(capsules: Path, tmp_path: Path) -> None:
    """Paths of the labels file are relative to the mesh folder: meshes in subfolders train
    and evaluate (the samples were keyed by basename, so the model's training digests looked
    for the files in the wrong place)."""
    root = tmp_path / "data"
    (root / "a").mkdir(parents=True)
    (root / "b").mkdir()
    rows = [("file", "category")]
    for i in range(4):
        sub = "a" if i < 2 else "b"
        (root / sub / f"c{i}.off").write_bytes((capsules / f"c{i}.off").read_bytes())
        rows.append((f"{sub}/c{i}.off", "capsule"))
    with open(root / "labels.csv", "w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    config = SegConfig(k=12, hks=4, wks=0, width=8, blocks=1, epochs=1, augment=1)
    result = train(
        root, "labels.csv", capsules, None, config, use_cache=False, progress=False, verbose=False
    )
    trained = set(result.checkpoint["train_digests"])
    assert trained and trained <= {r[0] for r in rows[1:]}
    scored = evaluate(
        root, result.checkpoint, "labels.csv", capsules, use_cache=False, progress=False
    )
    assert set(scored.per_mesh) == {r[0] for r in rows[1:]} - trained
    assert set(scored.predictions) == set(scored.per_mesh)
