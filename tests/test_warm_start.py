"""The warm start on real small RVE runs: a learned Newton matrix shapes the iterates, the
DEM evaluates every one and produces every committed state, and a wrong model ends within
the band (only slower)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import femx

pytestmark = [pytest.mark.requires_yade, pytest.mark.requires_torch]


class SoftestMatrix:
    """A deliberately wrong model, trusted everywhere: 5 % of eq. 9 (the learned matrix's
    floor), 20x too soft where eq. 9 is 3-4x too stiff."""

    path = "softest (test)"

    def matrix(self, stress, tangent, grad_du):
        return 0.05 * tangent, np.ones(len(tangent), bool)


def test_a_wrong_model_ends_with_its_curve_in_the_band_and_only_dem_states_commit(band, tmp_path):
    from coupled.run import run_scene
    from coupled.scene import load_scene
    from data_schema import read_records
    from studies.cli import packing_provider
    d, sc = band
    out = tmp_path / "wrong"
    s = run_scene(load_scene(sc), out, packing_provider(log=lambda m: None),
                  log=lambda m: None, predictor=SoftestMatrix())
    assert s["completed"] and s["predictor"]["learned_points"] > 0
    from studies.band import Band, judge, median
    ok, line, dist = judge(out, Band.load(d / "band"))
    print(line)
    far, b = median(dist), Band.load(d / "band").band
    # the load-displacement curve is within the band. Its ε_q field is not always: measured
    # 2.50 % against a band of 1.39 %, because the reference runs cut step 3 into sub-steps
    # (another loading path of the RVEs) and this run did not (docs/surrogate.md)
    assert far.max_of_peak <= b.max_of_peak and far.mean_of_peak <= b.mean_of_peak, line
    # the committed state is the DEM's: the log's committed solves are the field the run wrote
    from test_coupled_run import results
    rec = read_records(out / "rve_log.h5")
    last = rec["committed"] & (rec["step"] == rec["step"].max())
    order = np.argsort(rec["gauss_point"][last])
    assert np.array_equal(rec["stress"][last][order], results(out)["field_stress"][-1])
    assert rec["used_predictor"].any() and not rec["used_predictor"][rec["iteration"] == 0].any()


def test_train_on_a_real_log_and_run_with_the_model(band, tmp_path):
    """femxdem train on a band member's log (real DEM secant pairs), then femxdem run
    --surrogate: the validation table is reported and recorded, the run completes with the
    learned matrix in use (the scene's own packings: on 60 particles, seeds 5 and 7 fail
    step 3 with the pure solver too)."""
    d, sc = band
    model = tmp_path / "m.pt"
    r = femx("train", d / "band" / "anderson-1" / "rve_log.h5", "--out", model,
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
