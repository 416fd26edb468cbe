"""Hard cases stay numerically stable (issue 7): real RVEs, each with its expected behaviour."""
from __future__ import annotations

import numpy as np
import xarray as xr

from coupled.run import run_scene
from coupled.scene import scene_from_text
from scenes import QUIET, scene_toml

LOW_STRESS_CTE = scene_toml(
    "low-stress-cte", specimen={"size": [0.05, 0.05, 0.05], "elements": [1, 1, 1]},
    rve={"particles": 100, "void_ratio": 0.56, "seed": 3},
    loading={"test": "cte", "platens": "smooth", "confining": 1e4, "axial_strain": 0.02,
             "steps": 4},
    solver={"max_cuts": 2, "tangent_floor": 0.05}, parallel={"backend": "serial"},
    outputs={"fields": ["stress", "coordination_number"], **QUIET})


def test_extension_at_low_mean_stress_never_gives_nan(packing_cache, tmp_path):
    """CTE at 10 kPa on packings made at 100 kPa: the RVEs unload until they lose their
    contact network (coordination number from 4.6 to ~2, below the isostatic 4), the eq. 9
    tangent is near zero, and the DEM stress is noise at the solver tolerance. Expected: the
    tangent floor keeps the Newton matrix regular and every committed number is finite.
    Measured (deterministic for this seed): the first quarter of step 1 commits, then Newton
    stalls above the tolerance on a packing with no contact network, and the run stops
    cleanly at that committed sub-step with a message saying so. A solver that gets further
    must change this expectation, not loosen it."""
    from rve_sampling.packing import packing_provider
    s = run_scene(scene_from_text(LOW_STRESS_CTE), tmp_path / "run",
                  packing_provider(log=lambda m: None), log=lambda m: None)
    with xr.open_dataset(tmp_path / "run" / "results.nc", engine="h5netcdf") as ds:
        assert np.isfinite(ds.axial_stress.values).all()
        assert np.isfinite(ds.gp_stress.values).all()
        z = ds.gp_coordination_number.values
        assert np.isfinite(z).all()
        assert z[0].min() > 4 and z[-1].max() < 3.0          # the contact network is gone
        assert ds.axial_stress.values[-1] < 0.5e4             # σ_a fell well below σ_r
    assert not s["completed"] and s["committed_substeps"] == 1
    assert s["failure"].startswith("step 1: Newton did not converge")
    assert "last committed state kept (step 1, axial strain -0.1250%)" in s["failure"]


def test_cylinder_stretched_until_elements_invert_stops_cleanly():
    """The cylinder under extension (rough platens) distorts until elements invert: the run
    stops with ElementInversion naming the elements, the last committed step kept and finite
    (linear elastic through the same constitutive interface as the RVEs)."""
    from coupled.fem import (ElementInversion, Increment, LinearElastic, Solver, SolverOptions,
                             cylinder_mesh, platen_bc)
    spec = cylinder_mesh(n_core=1, n_ring=1, n_z=2)
    mat = LinearElastic(50e6, 0.45, spec.n_elements * 8)
    s = Solver(spec, mat, platen_bc(spec), SolverOptions(max_cuts=12, min_step_fraction=1e-4,
                                                         max_iter=20, anderson=0,
                                                         predictor="tangent", rtol_force=1e-3))
    recs = list(s.run_loading([Increment(+3.0 * spec.height)], on_failure="stop"))
    assert isinstance(s.failure, ElementInversion)
    msg = str(s.failure)
    assert "inverted" in msg and "elements [" in msg and "last committed state kept" in msg
    assert recs and s.records == recs and recs[-1].axial_strain < -0.5   # extension: negative
    assert np.isfinite(s.u).all() and np.isfinite(s.stress).all()
