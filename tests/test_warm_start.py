"""The warm start on real small RVE runs: a learned Newton matrix shapes the iterates, the
DEM evaluates every one and produces every committed state, and a wrong model ends with its
curve within the Newton tolerance of the reference's perturbed ensemble (only slower)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import femx

pytestmark = [pytest.mark.requires_yade, pytest.mark.requires_torch]


class SoftestMatrix:
    """A deliberately wrong model, trusted everywhere: 5 % of eq. 9 (the learned matrix's
    floor), 20x too soft where eq. 9 is 3-4x too stiff."""

    path, kind = "softest (test)", "secant"

    def matrix(self, stress, tangent, grad_du):
        return 0.05 * tangent, np.ones(len(tangent), bool)


def test_a_wrong_model_ends_with_its_curve_within_rtol_and_only_dem_states_commit(
        ensemble, tmp_path):
    from coupled.run import run_scene
    from coupled.scene import load_scene
    from data_schema import read_records
    from studies.cli import packing_provider
    d, sc = ensemble
    out = tmp_path / "wrong"
    s = run_scene(load_scene(sc), out, packing_provider(log=lambda m: None),
                  log=lambda m: None, predictor=SoftestMatrix())
    assert s["completed"] and s["predictor"]["learned_points"] > 0
    from studies.ensemble.compare import load_ensemble
    from studies.ensemble import judge
    v = judge(out, load_ensemble(d / "ens"))
    print(v.line(), v.rows)
    # the load-displacement curve stays within what the Newton tolerance leaves free: the
    # converged state may lie anywhere in the rtol_force ball, a soft matrix reaching it from
    # one side. The verdict need not pass: measured, the σ_a curve 1.21 % of the peak off
    # the members' mean, 1.16 × the ensemble's tolerance (FAIL); the old band (the worst pair
    # of three runs of the scene's 3 steps) let its curve pass, not its ε_q field (2.50 %
    # against 1.39 %).
    rtol = json.loads((out / "summary.json").read_text())["scheme"]["solver"]["rtol_force"]
    curve = [r for r in v.rows if r["name"] in ("sigma_a_pre", "sigma_a_post", "peak", "post_mean")]
    assert curve and all(abs(r["deviation"]) <= 100 * rtol for r in curve), v.rows
    # the committed state is the DEM's: the log's committed solves are the field the run wrote
    from test_coupled_run import results
    rec = read_records(out / "rve_log.h5")
    last = rec["committed"] & (rec["step"] == rec["step"].max())
    order = np.argsort(rec["gauss_point"][last])
    assert np.array_equal(rec["stress"][last][order], results(out)["field_stress"][-1])
    assert rec["used_predictor"].any() and not rec["used_predictor"][rec["iteration"] == 0].any()


def test_train_on_a_real_log_and_run_with_the_model(ensemble, tmp_path):
    """femxdem train on an ensemble member's log (real DEM secant pairs), then femxdem run
    --surrogate: the validation table is reported and recorded, the run completes with the
    learned matrix in use (the scene's own packings: on 60 particles, seeds 5 and 7 fail
    step 3 with the pure solver too)."""
    d, sc = ensemble
    model = tmp_path / "m.pt"
    r = femx("train", d / "ens" / "member-01" / "rve_log.h5", "--out", model,
             "--epochs", "30", "--members", "3", "--rotations", "1", "--allow-worse")
    assert "eq. 9 tangent" in r.stdout and "per-point secant" in r.stdout, r.stdout
    metrics = json.loads((tmp_path / "m_metrics.json").read_text())
    v = metrics["validation"]
    print(v)
    assert v["pairs"] > 50 and v["eq9"] > 0 and v["model"] > 0
    out = tmp_path / "run"
    femx("run", sc, "--surrogate", model, "--out", out)
    s = json.loads((out / "summary.json").read_text())
    p = s["predictor"]
    assert s["completed"] and p["learned_points"] + p["fallback_points"] > 0
    assert p["model"] == str(model)


def test_a_response_model_from_a_real_log_gives_the_first_iterates_of_a_run(ensemble, tmp_path):
    """femxdem train --kind response on a member's log (every solve against its committed
    start state), then femxdem run --surrogate: the model gives each step's first iterate
    (not the Newton matrix), the run completes, and summary.json holds per step the first
    iterate's distance to the committed increment beside the non-ML one's."""
    d, sc = ensemble
    model = tmp_path / "r.pt"
    r = femx("train", d / "ens" / "member-01" / "rve_log.h5", "--out", model, "--kind",
             "response", "--epochs", "30", "--members", "3", "--rotations", "1",
             "--allow-worse")
    assert "response pairs" in r.stdout + r.stderr, r.stdout + r.stderr
    out = tmp_path / "run"
    r = femx("run", sc, "--surrogate", model, "--out", out)
    assert "each step's first iterate" in r.stdout, r.stdout
    s = json.loads((out / "summary.json").read_text())
    f = s["first_iterate"]
    assert s["completed"] and s["predictor"] is None
    assert len(f["distance"]) == len(s["newton_iterations"])
    used = [k for k, v in enumerate(f["nonml_distance"]) if v is not None]
    assert used and all(f["distance"][k] >= 0 and 0 <= f["learned_trusted"][k] <= 1
                        for k in used)
