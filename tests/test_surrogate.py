"""The warm-start surrogate: training, accuracy, symmetries, determinism, provenance, guards.

Data: real rve_solve files written by data_schema.RecordWriter from the analytic
hypoplastic-like law of surrogate.synthetic (pressure dependent, direction dependent, with
spin), random strain paths from an isotropic -100 kPa state.
"""
from __future__ import annotations

import json
import re
import shutil

import h5py
import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytestmark = pytest.mark.requires_torch

import data_schema as S
from surrogate import (Predictor, evaluate, features as F, load_training_data,
                       split_by_group, synthetic, train)
from surrogate.cli import main_train

torch.set_num_threads(1)
FAST = dict(members=2, epochs=5, rotations=1, log=lambda *a: None)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return synthetic.write_dataset(tmp_path_factory.mktemp("data") / "paths.h5",
                                   n_paths=40, steps=20, seed=0)


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("model") / "model.pt"
    lines = []
    report = train([dataset], out, members=5, epochs=200, lr=1e-2, batch_size=256,
                   rotations=4, seed=0, log=lines.append)
    return report, Predictor.load(out), lines


def _rows(path, n=None):
    d = load_training_data([path])
    sl = slice(None) if n is None else slice(0, n)
    return d.stress_before[sl], d.tangent_before[sl], d.grad_du[sl], d


# ---------------------------------------------------------------- accuracy
def test_predicts_held_out_paths(trained, tmp_path):
    report, pred, lines = trained
    e, b = report.errors, report.baseline
    print(f"validation: dsigma {100 * e['stress_increment_rel_rmse']:.2f} % (baseline "
          f"{100 * b['stress_increment_rel_rmse']:.1f} %), D {100 * e['tangent_rel_rmse']:.2f} %"
          f" (baseline {100 * b['tangent_rel_rmse']:.2f} %), trusted {report.trusted_fraction:.3f}")
    assert report.groups_val == 8 and report.rows_val == 160
    assert e["stress_increment_rel_rmse"] < 0.05
    assert e["tangent_rel_rmse"] < 0.02
    # the eq. 9 tangent alone misses the incremental nonlinearity; the model does not
    assert b["stress_increment_rel_rmse"] > 0.3
    assert e["stress_increment_rel_rmse"] < b["stress_increment_rel_rmse"] / 10
    assert report.trusted_fraction > 0.9
    # fresh paths from another seed, never seen in training
    fresh = synthetic.write_dataset(tmp_path / "fresh.h5", n_paths=10, steps=20, seed=1)
    ev = evaluate(pred, [fresh])
    print("fresh paths:", {k: round(100 * v, 2) for k, v in ev["model"].items()
                           if k.endswith("rmse")}, "trusted", ev["trusted_fraction"])
    assert not ev["same_data"]
    assert ev["model"]["stress_increment_rel_rmse"] < 0.06
    assert ev["model"]["tangent_rel_rmse"] < 0.02
    assert ev["model_trusted"]["stress_increment_rel_rmse"] < 0.06


def test_learning_curves_logged(trained):
    report, _, lines = trained
    assert any(line.startswith("epoch   200") for line in lines)
    h = report.history
    assert h["epoch"][-1] == 200 and len(h["train_loss"]) == len(h["val_loss"]) > 50
    assert h["val_loss"][-1] < 0.2 * h["val_loss"][0]
    assert any("validation (160 rows, 8 paths)" in line for line in lines)


def test_split_is_by_path(dataset):
    d = load_training_data([dataset])
    tr, va = split_by_group(d.groups, 0.2, seed=0)
    assert not set(d.groups[tr]) & set(d.groups[va])
    assert len(set(d.groups[va])) == 8 and len(set(d.groups)) == 40
    with pytest.raises(ValueError, match="at least 2"):
        split_by_group(np.zeros(10, int), 0.2, 0)


def test_coupled_log_rows(tmp_path):
    """Coupled-log layout: groups are Gauss points, uncommitted Newton trials skipped."""
    g = synthetic.strain_paths(4, 3, seed=5)
    s = np.repeat(-1e5 * np.eye(3)[None], 4, axis=0)
    d = synthetic.tangent(s)
    path = tmp_path / "rve_log.h5"
    with S.RecordWriter(path, "rve_solve", diagnostics=("tangent_before",), mode="w") as w:
        for step in range(3):
            for it, scale in enumerate((1.3, 1.0)):  # a Newton trial, then the converged one
                after, d_after = synthetic.response(s, scale * g[:, step])
                w.append(dict(run_id="r1", path_id=-1, step=step, iteration=it,
                              gauss_point=np.arange(4), gauss_xyz=np.zeros(3), rve_id="a",
                              grad_du=scale * g[:, step], stress_before=s, tangent_before=d,
                              stress=after, tangent=d_after, dem_steps=1, seconds=0.0,
                              worker=0, committed=it == 1, used_predictor=False))
            s, d = synthetic.response(s, g[:, step])
    committed = load_training_data([path])
    everything = load_training_data([path], committed_only=False)
    assert len(committed) == 12 and len(everything) == 24
    assert len(np.unique(committed.groups)) == 4
    assert committed.data_hash != everything.data_hash


# ---------------------------------------------------------------- outputs
def test_outputs_exactly_symmetric(trained, dataset):
    _, pred, _ = trained
    s, d, g, _ = _rows(dataset, 50)
    rng = np.random.default_rng(3)
    q = F.random_rotations(50, rng)
    s, d, g = F.rotate(q, s, d, g)
    s = s + 1e-3 * np.abs(s).max() * rng.normal(size=s.shape)  # Love stress: not symmetric
    stress, tangent, trusted = pred.predict(s, d, g)
    assert stress.shape == (50, 3, 3) and tangent.shape == (50, 3, 3, 3, 3)
    assert trusted.shape == (50,) and trusted.dtype == bool
    assert stress.dtype == np.float64 and tangent.dtype == np.float64
    assert np.array_equal(stress, stress.transpose(0, 2, 1))
    assert np.array_equal(tangent, tangent.transpose(0, 3, 4, 1, 2))   # major
    assert np.array_equal(tangent, tangent.transpose(0, 2, 1, 3, 4))   # minor ij
    assert np.array_equal(tangent, tangent.transpose(0, 1, 2, 4, 3))   # minor kl


def test_voigt_round_trip():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(4, 21))
    assert np.array_equal(F.tangent_to_voigt21(F.voigt21_to_tangent(v)), v)
    x = rng.normal(size=(4, 6))
    assert np.array_equal(F.stress_to_voigt(F.voigt_to_stress(x)), x)
    t = F.voigt_to_stress(np.arange(6.0)[None])[0]
    assert t[1, 2] == 3 and t[0, 2] == 4 and t[0, 1] == 5  # xx yy zz yz xz xy


def test_prediction_of_a_paper_size_batch_equals_pointwise(trained, dataset):
    """8192 Gauss points in one call (the paper's mesh) answer as the points one by one
    (its speed is measured in studies/bench_surrogate.py, not here)."""
    _, pred, _ = trained
    s, d, g, _ = _rows(dataset)
    idx = np.arange(8192) % len(s)
    batch = pred.predict(s[idx], d[idx], g[idx])
    for k in (0, 1, len(s) - 1, 8191):
        one = pred.predict(s[idx[k:k + 1]], d[idx[k:k + 1]], g[idx[k:k + 1]])
        for a, b in zip(batch, one):
            np.testing.assert_allclose(np.asarray(a)[k], np.asarray(b)[0], rtol=1e-5,
                                       atol=1e-6 * float(np.abs(np.asarray(a)).max()))


# ---------------------------------------------------------------- determinism, provenance
def test_same_seed_same_model(dataset, tmp_path):
    a = train([dataset], tmp_path / "a.pt", seed=3, **FAST)
    b = train([dataset], tmp_path / "b.pt", seed=3, **FAST)
    c = train([dataset], tmp_path / "c.pt", seed=4, **FAST)
    s, d, g, _ = _rows(dataset, 40)
    pa, pb, pc = (Predictor.load(r.model).predict(s, d, g) for r in (a, b, c))
    for x, y in zip(pa, pb):
        assert np.array_equal(x, y)
    assert a.history == b.history
    wa, wb = (torch.load(r.model, weights_only=True)["state_dict"] for r in (a, b))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert not np.array_equal(pa[0], pc[0])


def test_model_records_schema_and_hash(dataset, tmp_path):
    r = train([dataset], tmp_path / "m.pt", seed=0, **FAST)
    pred = Predictor.load(r.model)
    assert pred.schema_version == S.SCHEMA_VERSION
    assert pred.data_hash == load_training_data([dataset]).data_hash == r.data_hash
    assert len(pred.data_hash) == 64
    # the hash is of the data, not of the file: a copy under another name, made at another
    # time, hashes the same; different paths do not
    same = synthetic.write_dataset(tmp_path / "same.h5", n_paths=40, steps=20, seed=0)
    other = synthetic.write_dataset(tmp_path / "other.h5", n_paths=40, steps=20, seed=9)
    assert load_training_data([same]).data_hash == pred.data_hash
    assert load_training_data([other]).data_hash != pred.data_hash
    assert load_training_data([dataset, other]).data_hash != pred.data_hash
    content = torch.load(r.model, weights_only=True)
    assert content["schema_version"] == S.SCHEMA_VERSION and content["data_hash"] == pred.data_hash
    assert content["training"]["files"] and content["validation"]["model"]
    pred.check_schema("1.0")
    with pytest.raises(ValueError, match=r"2\.0.*" + re.escape(S.SCHEMA_VERSION)):
        pred.check_schema("2.0")


# ---------------------------------------------------------------- refusals
def test_refuses_other_schema_version(dataset, tmp_path, capsys):
    bad = tmp_path / "v2.h5"
    shutil.copy(dataset, bad)
    with h5py.File(bad, "r+") as f:
        f.attrs["schema_version"] = "2.0"
    with pytest.raises(ValueError, match=r"v2\.h5: schema_version 2\.0 is not supported.*"
                       + re.escape(S.SCHEMA_VERSION)):
        load_training_data([dataset, bad])
    with pytest.raises(ValueError, match="schema_version 2.0"):
        train([bad], tmp_path / "m.pt", **FAST)
    assert not (tmp_path / "m.pt").exists()
    assert main_train([str(bad), "--out", str(tmp_path / "m.pt")]) == 2
    assert "schema_version 2.0 is not supported" in capsys.readouterr().err
    # a trained model refuses data of another major, and loading a model of another major
    pred = Predictor.load(train([dataset], tmp_path / "ok.pt", **FAST).model)
    with pytest.raises(ValueError, match="schema_version 2.0 is not supported"):
        evaluate(pred, [bad])
    content = torch.load(tmp_path / "ok.pt", weights_only=True)
    content["schema_version"] = "2.0"
    torch.save(content, tmp_path / "v2.pt")
    with pytest.raises(ValueError, match=re.escape(S.SCHEMA_VERSION) + r" is not compatible.*schema 2\.0"):
        Predictor.load(tmp_path / "v2.pt")


def test_refuses_file_without_tangent_before(tmp_path):
    path = synthetic.write_dataset(tmp_path / "old.h5", n_paths=3, steps=2,
                                   tangent_before=False)
    with pytest.raises(ValueError, match="old.h5: no 'tangent_before' variable"):
        load_training_data([path])


def test_refuses_other_kind_and_malformed_model(tmp_path, dataset):
    ds = S.history_dataset({"stress": np.repeat(-1e5 * np.eye(3)[None], 2, 0),
                            "strain": np.zeros((2, 3, 3))})
    ds.to_netcdf(tmp_path / "h.nc", engine="h5netcdf")
    with pytest.raises(ValueError, match="kind is 'rve_history'"):
        load_training_data([tmp_path / "h.nc"])
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="not a femxdem surrogate model file"):
        Predictor.load(tmp_path / "junk.pt")
    good = torch.load(train([dataset], tmp_path / "m.pt", **FAST).model, weights_only=True)
    for key, value in (("x_std", torch.zeros(3)), ("network", None),
                       ("input_names", ["a"]), ("format_version", 99)):
        torch.save({**good, key: value}, tmp_path / "bad.pt")
        with pytest.raises(ValueError, match="malformed surrogate model file"):
            Predictor.load(tmp_path / "bad.pt")
    state = dict(good["state_dict"])
    state.pop(next(iter(state)))
    torch.save({**good, "state_dict": state}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="state_dict"):
        Predictor.load(tmp_path / "bad.pt")


# ---------------------------------------------------------------- the guard
def test_guard(trained, dataset):
    _, pred, _ = trained
    s, d, g, _ = _rows(dataset, 20)
    det = pred.predict_details(s, d, g)
    assert det.trusted.mean() >= 0.9
    assert np.array_equal(det.trusted, det.in_range & (det.spread <= pred.spread_threshold))
    cases = {"huge increment": (s, d, 100 * g),
             "pressure 1000x": (1e3 * s, 1e3 * d, g),
             "stiffness 30x": (s, 30 * d, g),
             "stress ratio 5": (s + 5 * F.mean_pressure(s)[:, None, None]
                                * np.diag([1.0, 0.0, -1.0]), d, g)}
    for name, args in cases.items():
        out = pred.predict_details(*args)
        assert not out.trusted.any(), name
        assert np.isfinite(out.stress).all() and np.isfinite(out.tangent).all(), name
    assert (pred.predict_details(s, d, 100 * g).spread > pred.spread_threshold).all()
    # a tensile state cannot be scaled: not trusted, the baseline D_before : grad_du returned
    stress, tangent, trusted = pred.predict(-s, d, g)
    assert not trusted.any()
    ds, db = F.baseline(-s, d, g)
    assert np.allclose(stress, F.sym(-s) + ds) and np.allclose(tangent, db)
    with pytest.raises(ValueError, match="expected stress_before"):
        pred.predict(s, d[:3], g)


# ---------------------------------------------------------------- the command
def test_main_train_writes_model_curves_metrics(dataset, tmp_path, capsys):
    out = tmp_path / "run" / "model.pt"
    out.parent.mkdir()          # train creates no folders outside the current directory
    rc = main_train([str(dataset), "--out", str(out), "--members", "2", "--epochs", "30",
                     "--seed", "1", "--rotations", "1"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "epoch    30" in printed and "val loss" in printed
    assert "validation error per output" in printed
    assert "stress increment" in printed and "tangent" in printed
    curves, metrics = out.parent / "model_curves.png", out.parent / "model_metrics.json"
    assert Predictor.load(out).data_hash                     # a model file that loads
    assert curves.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and curves.stat().st_size > 10_000
    m = json.loads(metrics.read_text())
    assert {"stress_increment_rel_rmse", "tangent_rel_rmse"} <= set(m["errors"])
    assert len(m["errors"]["per_component"]) == 27
    assert m["settings"]["seed"] == 1 and m["data_hash"] == Predictor.load(out).data_hash
