"""The noise-aware Newton (issue 12) on real RVEs: σ̂ measured on a real DEM scene (the
analytic tests are in tests/test_fem_noise.py)."""
from __future__ import annotations

import json

import pytest

from conftest import femx
from test_coupled_run import scene

pytestmark = pytest.mark.requires_yade


def test_noise_of_a_real_rve_scene_is_positive_finite_and_below_the_tolerance(tmp_path,
                                                                              packing_cache):
    """σ̂ measured on real 60-particle RVEs (restore updates) at the stalled Newton tails,
    at most once a step; a stagnation exit commits no state outside rtol + k·σ̂."""
    out = tmp_path / "run"
    femx("run", scene(tmp_path, steps=3, strain=0.006), "--set", "solver.noise_every=1",
         "--set", "rve.update=restore", "--out", out)
    s = json.loads((out / "summary.json").read_text())
    hist = s["noise"]["history"]
    assert hist and len({k for k, _ in hist}) == len(hist), hist
    sv = s["scheme"]["solver"]
    rtol = sv["rtol_force"]
    assert all(0 < v < rtol for _, v in hist), hist
    band = rtol + min(sv["noise_k"] * max(v for _, v in hist), sv["noise_cap"] * rtol)
    assert all(r[-1] <= band for r in s["newton_residuals"]), (band, s["newton_residuals"])
