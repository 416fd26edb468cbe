"""The warm start's learned Newton matrix (surrogate/): features, the matrix's structure,
secant pairs, honest training, the model file and the guard.

Training data here is the analytic hypoplastic-like law of surrogate.synthetic, sampled with
a trial fan around each increment (its "eq. 9" tangent is the stiffer contact-like part, so
its secants are softer than eq. 9, as a DEM packing's are), and its linear variant, whose
eq. 9 tangent is the exact secant (no model can beat it). Real DEM logs: tests/test_warm_start.py.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from surrogate import MatrixPredictor, load_pairs, split_by_group, synthetic, train
from surrogate import features as F
from surrogate.cli import main_train
from surrogate.model import newton_matrix
from surrogate.modelfile import ModelFileError, read_model
from surrogate.train import ModelWorse

SMALL = dict(members=3, epochs=40, rotations=0, hidden=(32, 32), batch_size=256)


@pytest.fixture(scope="module")
def fan(tmp_path_factory):
    return synthetic.write_dataset(tmp_path_factory.mktemp("data") / "fan.h5", n_paths=24,
                                   steps=8, fan=4, fan_rel=0.05, seed=0)


@pytest.fixture(scope="module")
def trained(fan, tmp_path_factory):
    out = tmp_path_factory.mktemp("model") / "model.pt"
    return train([fan], out, log=lambda m: None, **SMALL)


def test_mandel_maps_make_the_double_contraction_a_matrix_product():
    rng = np.random.default_rng(0)
    eps = F.sym(rng.normal(size=(5, 3, 3)))
    d = synthetic.tangent(-1e5 * np.eye(3)[None] + 1e4 * eps)
    np.testing.assert_allclose(F.from_mandel(F.to_mandel(eps)), eps, atol=1e-15)
    np.testing.assert_allclose(F.mandel_to_tangent(F.tangent_to_mandel(d)), d, rtol=1e-12,
                               atol=1e-3)
    sig = np.einsum("nijkl,nkl->nij", d, eps)
    np.testing.assert_allclose(F.tangent_to_mandel(d) @ F.to_mandel(eps)[..., None],
                               F.to_mandel(sig)[..., None], rtol=1e-10, atol=1e-3)


def test_the_learned_matrix_lies_between_floor_times_eq9_and_eq9():
    """Whatever the network outputs: floor·D <= D_N <= D (relative eigenvalues), and along
    the increment h the energy is (1 − γ₁)·hᵀDh."""
    rng = np.random.default_rng(1)
    a = rng.normal(size=(50, 6, 6))
    D = torch.from_numpy(a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(6))
    h = torch.from_numpy(rng.normal(size=(50, 6)))
    out = torch.from_numpy(5 * rng.normal(size=(50, 8)))
    floor = 0.05
    DN = newton_matrix(out, D, h, floor).numpy()
    Dn = D.numpy()
    w, v = np.linalg.eigh(Dn)
    inv_sqrt = v @ (w[:, :, None] ** -0.5 * np.swapaxes(v, 1, 2))
    rel = np.linalg.eigvalsh(inv_sqrt @ DN @ inv_sqrt)
    assert rel.min() >= floor - 1e-9 and rel.max() <= 1 + 1e-9
    g1 = (1 - floor) / (1 + np.exp(-out.numpy()[:, 0]))
    hn = h.numpy()
    np.testing.assert_allclose(np.einsum("ni,nij,nj->n", hn, DN, hn),
                               (1 - g1) * np.einsum("ni,nij,nj->n", hn, Dn, hn), rtol=1e-9)


def test_pairs_from_a_trial_fan(fan):
    """Pairs: later trials of the same path, step and start state; small secants dropped;
    the previous committed increment attached from the step before."""
    every = load_pairs(fan, min_rel=0.0, ahead=3)
    # 4 fan trials and the committed increment per (path, step): 3 + 3 + 2 + 1 pairs
    assert len(every) == 9 * 24 * 8 and every.counts["trials"] == 5 * 24 * 8
    nxt = load_pairs(fan, min_rel=0.0, ahead=1)
    assert len(nxt) == 4 * 24 * 8
    size = lambda x: np.linalg.norm(F.to_mandel(x), axis=-1)  # noqa: E731
    strict = load_pairs(fan, min_rel=0.06, ahead=3)
    assert 0 < len(strict) < len(every)
    assert len(strict) + strict.counts["dropped_small"] == len(every)
    assert np.all(size(strict.s) >= 0.06 * size(strict.grad_du))
    # the pairs of a step's first iterate have the increment of the step before attached
    has = np.isfinite(every.prev_s).all(axis=(1, 2))
    assert has.sum() == 9 * 24 * 7          # all but the first step
    g = synthetic.strain_paths(24, 8, seed=0)
    prev = {tuple(np.round(F.to_mandel(F.sym(g[i, k])), 12)) for i in range(24) for k in range(7)}
    assert all(tuple(np.round(F.to_mandel(s), 12)) in prev for s in every.prev_s[has][:50])
    # D_N = D is the eq. 9 secant y ≈ D:s up to the law's N term: not exact
    r = np.einsum("nijkl,nkl->nij", every.tangent, every.s) - every.y
    assert np.linalg.norm(r) > 1e-3 * np.linalg.norm(every.y)


def test_committed_paths_alone_hold_no_pairs(tmp_path):
    path = synthetic.write_dataset(tmp_path / "paths.h5", n_paths=4, steps=3)
    with pytest.raises(ValueError, match="no secant pairs"):
        load_pairs(path)


def test_split_is_by_gauss_point(fan):
    d = load_pairs(fan)
    tr, va = split_by_group(d.groups, 0.25, seed=3)
    assert not set(d.groups[tr]) & set(d.groups[va]) and va.sum() > 0


def test_training_beats_eq9_on_held_out_paths(trained):
    """Measured: model 15.6 %, eq. 9 21.4 %, per-point secant 15.5 % (40 epochs)."""
    v = trained.validation
    print(v)
    assert v["beats_eq9"] and v["model"] < 0.85 * v["eq9"]
    assert v["trusted_fraction"] > 0.6
    content, _ = read_model(trained.model)
    assert content["validation"]["eq9"] == pytest.approx(v["eq9"])
    assert len(content["data_hash"]) == 64 and content["schema_version"].startswith("1.")
    assert content["x_min"].shape == (F.N_INPUTS,) and content["floor"] == 0.05
    metrics = json.loads(open(trained.metrics).read())
    assert metrics["validation"]["model"] == pytest.approx(v["model"])
    assert open(trained.curves, "rb").read(8) == b"\x89PNG\r\n\x1a\n"


def test_a_model_that_loses_to_eq9_is_refused(tmp_path, capsys):
    """On the linear law eq. 9 is the exact secant: no softening can beat it."""
    data = synthetic.write_dataset(tmp_path / "linear.h5", n_paths=16, steps=4, fan=3,
                                   linear=True)
    args = [data, "--out", str(tmp_path / "m.pt"), "--epochs", "5", "--members", "2",
            "--rotations", "0", "--hidden", "16"]
    assert main_train(args) == 1
    assert "does not beat the eq. 9 tangent" in capsys.readouterr().err
    assert not (tmp_path / "m.pt").exists()
    assert main_train(args + ["--allow-worse"]) == 0
    content, _ = read_model(tmp_path / "m.pt")
    assert content["validation"]["beats_eq9"] is False
    with pytest.raises(ValueError, match="epochs = 0: must be >= 1"):
        train([data], tmp_path / "z.pt", epochs=0)


def test_same_seed_same_model(fan, tmp_path):
    a = train([fan], tmp_path / "a.pt", log=lambda m: None, **{**SMALL, "epochs": 5})
    b = train([fan], tmp_path / "b.pt", log=lambda m: None, **{**SMALL, "epochs": 5})
    ca, _ = read_model(a.model)
    cb, _ = read_model(b.model)
    assert all(torch.equal(ca["state_dict"][k], cb["state_dict"][k]) for k in ca["state_dict"])


def test_refuses_the_retired_format_and_other_schema(trained, tmp_path):
    content, _ = read_model(trained.model)
    old = {**content, "format": "femxdem-surrogate", "format_version": 1}
    torch.save(old, tmp_path / "old.pt")
    with pytest.raises(ModelFileError, match="retired warm start"):
        read_model(tmp_path / "old.pt")
    pred = MatrixPredictor.load(trained.model)
    pred.check_schema(content["schema_version"])
    with pytest.raises(ValueError, match="not compatible"):
        pred.check_schema("2.0")


def test_guard_falls_back_outside_the_training_range(trained, fan):
    """States far outside the data (100x the pressure) are not trusted: the tangent given
    comes back unchanged there."""
    pred = MatrixPredictor.load(trained.model)
    d = load_pairs(fan)
    sel = slice(0, 20)
    D_N, ok = pred.matrix(d.stress[sel], d.tangent[sel], d.grad_du[sel])
    assert ok.all() and not np.allclose(D_N, d.tangent[sel])
    far = 100 * d.stress[sel]
    D_far, ok_far = pred.matrix(far, d.tangent[sel], d.grad_du[sel])
    assert not ok_far.any() and np.array_equal(D_far, d.tangent[sel])


def test_refuses_bad_settings_before_loading_data(tmp_path):
    for kw, msg in ((dict(members=1), "members = 1"), (dict(floor=0.0), "floor = 0.0"),
                    (dict(rotations=-1), "rotations = -1")):
        with pytest.raises(ValueError, match=msg):
            train([tmp_path / "nothere.h5"], tmp_path / "m.pt", **kw)
