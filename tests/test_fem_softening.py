"""The solver on a softening material (the shape of a DEM packing's response: a reported
tangent ever stiffer than the path) through the constitutive interface: a restart continues
bit for bit, the cost of a run in full-solve equivalents; and on real 60-particle YADE RVEs,
a committed state is a straight solve of its committed increment, bit for bit. (Cheap rounds,
the rate correction and the secant predictor were measured and retired: tests/test_scene.py
checks the refusal.)"""
from __future__ import annotations

import hashlib

import numpy as np
import pytest

from coupled.constitutive import Material, Response
from coupled.fem import LinearElastic, Solver, SolverOptions, axial_loading, cube_mesh, platen_bc
from coupled.fem.records import record_dict, solve_equivalents
from coupled.scene import SceneError, validate_scene

P0 = 1e5


class Softening(Material):
    """Elastic (E, ν) tangent reported, as eq. 9; the stress follows f·C:ε, with the secant
    factor f = 1 / (1 + γ̄/γ_r) of the mean accumulated deviatoric strain over the step, so
    the material softens along its path and the reported tangent is ever stiffer than it.

    ``noise``: seeded noise of noise·p0 per stress component (a function of ∇Δu, as a
    restored RVE's repeatable answer)."""

    def __init__(self, n, noise=0.0, gamma_r=2e-3, seed=7):
        el = LinearElastic(1e8, 0.25, n, initial_stress=-P0 * np.eye(3))
        self._stress, self._tangent = el.stress.copy(), el.tangent.copy()
        self.mu = el.mu
        self.gamma, self.gamma_r = np.zeros(n), gamma_r
        self.noise, self.seed = noise, seed
        self._last = None

    def trial(self, grad_du):
        H = np.asarray(grad_du, float)
        e = 0.5 * (H + np.swapaxes(H, 1, 2))
        d = e - np.trace(e, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3
        g = self.gamma + np.sqrt(2 / 3 * np.einsum("nij,nij->n", d, d))
        f = 1 / (1 + 0.5 * (self.gamma + g) / self.gamma_r)
        s = self._stress + f[:, None, None] * np.einsum("nijkl,nkl->nij", self._tangent, e)
        if self.noise:
            h = hashlib.sha256(np.ascontiguousarray(H).tobytes()).digest()
            z = np.random.default_rng([self.seed, int.from_bytes(h[:8], "little")])
            z = z.standard_normal(s.shape)
            s = s + self.noise * P0 * 0.5 * (z + np.swapaxes(z, 1, 2))
        self._last = (s, g)
        return Response(s, self._tangent)

    def commit(self):
        self._stress, self.gamma = self._last


def _solver(material=None, elements=(1, 1, 2), **opt):
    spec = cube_mesh(size=(0.05, 0.05, 0.1), elements=elements)
    mat = material or Softening(spec.n_elements * 8)
    o = SolverOptions(**{"rtol_force": 1e-3, "max_iter": 30, "max_cuts": 2, "anderson": 4,
                         **opt})
    return Solver(spec, mat, platen_bc(spec), o, pressure=P0)


def _load(s, strain=0.006, steps=6, first_step=2e-4):
    return list(s.run_loading(axial_loading(s.height0, strain, steps, pressure=P0,
                                            first_step=first_step)))


# ---------------------------------------------------------------------------- analytic

def _checkpointed(s: Solver, mat: Softening) -> tuple[dict, tuple]:
    """Solver.state() through an npz file, as a checkpoint keeps it, and the material's."""
    import io
    buf = io.BytesIO()
    np.savez(buf, **s.state())
    buf.seek(0)
    with np.load(buf) as z:
        st = {k: z[k] for k in z.files}
    return st, (mat._stress.copy(), mat.gamma.copy())


def test_a_restarted_solver_continues_bit_for_bit():
    """state() / load_state() after four of the steps, the fourth cut, with the kept levers
    on (a bound on the iterates, a kept cut, a member's perturbation) on a noisy softening
    material: the same records and displacement, bit for bit, as the uninterrupted run."""
    keys = dict(rtol_force=2e-3, max_iter=2, max_cuts=3, iterate_bound=2.0, keep_cut=True,
                perturbation=1e-3, perturbation_seed=3)

    def incs():
        return axial_loading(0.1, 0.004, 4, pressure=P0, first_step=2e-4)
    full_mat = Softening(16, noise=2e-4)
    full = _solver(full_mat, **keys)
    list(full.run_loading(incs()))
    a_mat = Softening(16, noise=2e-4)
    a = _solver(a_mat, **keys)
    done = incs()[:4]                 # the graded steps 2e-4, 4e-4, 8e-4 and a cut one
    list(a.run_loading(done))
    st, (stress, gamma) = _checkpointed(a, a_mat)
    b_mat = Softening(16, noise=2e-4)
    b_mat._stress, b_mat.gamma, b_mat._tangent = stress, gamma, a_mat._tangent.copy()
    b = _solver(b_mat, **keys)
    b.load_state(st)
    list(b.run_loading(incs()[b.step_count:]))
    strip = [{k: v for k, v in record_dict(r).items() if k != "seconds"} for r in b.records]
    want = [{k: v for k, v in record_dict(r).items() if k != "seconds"} for r in full.records]
    assert strip == want and [r.cuts for r in b.records[3:5]] == [1, 1]
    assert b.kept_fraction == full.kept_fraction == 0.5 and len(want) == 9
    assert np.array_equal(b.u, full.u) and np.array_equal(b_mat._stress, full_mat._stress)


def test_a_checkpoint_of_older_code_with_the_cheap_rounds_fields_loads():
    """Records of older code carry cheap_rounds and confirm_residuals (retired with cheap
    rounds): they read, the fields dropped."""
    import json
    s = _solver()
    _load(s, steps=2, first_step=0.0)
    st, _ = _checkpointed(s, s.model)
    old = [{**d, "cheap_rounds": 0, "confirm_residuals": []} for d in json.loads(str(st["records"]))]
    b = _solver()
    b.load_state({**st, "records": np.array(json.dumps(old))})
    assert [record_dict(r) for r in b.records] == [record_dict(r) for r in s.records]


def test_cost_in_full_solve_equivalents():
    """solve_equivalents: the DEM steps of all of a step's solves over a straight solve's
    (None without DEM); failed attempts count."""
    class R:   # a record's cost fields
        def __init__(self, d, s):
            self.dem_steps, self.straight_dem_steps = d, s
    assert solve_equivalents([R(600, 200), R(300, 100)]) == 3.0
    assert solve_equivalents([R(0, 0)]) is None


def test_a_predictor_that_is_not_one_is_refused_by_name():
    with pytest.raises(SceneError, match=r"\[solver\]\.predictor must be one of "
                                         r"\['extrapolate', 'tangent'\]"):
        validate_scene({"solver": {"predictor": "secants"}})
    with pytest.raises(ValueError, match="predictor"):
        SolverOptions(predictor="secant")


# ---------------------------------------------------------------------------- real RVEs

def test_a_committed_state_is_a_straight_solve_bit_for_bit(tmp_path, packing_cache):
    """Two load steps on 16 real RVEs (serial backend): every point's committed stress and
    tangent equal, bit for bit, those of a fresh RVE that solves the committed increments
    from the packing in turn; the summary counts the full-solve equivalents."""
    from coupled.dem.increment import solve_steps
    from coupled.dem.rve import RVE
    from coupled.run import run_scene
    from coupled.scene import load_scene
    from data_schema import read_records
    from rve_sampling.packing import packing_provider, prepare_packing, spec_from_section
    from test_coupled_run import scene
    sc = load_scene(scene(tmp_path, strain=0.004, steps=2, backend="serial", workers=1))
    out = tmp_path / "run"
    lines = []
    summary = run_scene(sc, out, provide_packing=packing_provider(log=lines.append),
                        log=lines.append)
    assert summary["completed"], lines
    rec = read_records(out / "rve_log.h5", ["step", "gauss_point", "grad_du", "stress",
                                            "tangent", "committed", "dem_steps"])
    spp, nmin = sc.rve.steps_per_strain, sc.rve.min_steps
    path = prepare_packing(spec_from_section(sc.rve, sc.rve.void_ratio, sc.rve.seed,
                                             sc.effects)).path
    for gp in range(16):
        rve = RVE(path, steps_per_strain=spp, min_steps=nmin)
        for step in np.unique(rec["step"]):     # every committed (sub)step in turn
            mine = (rec["gauss_point"] == gp) & (rec["step"] == step)
            c = np.flatnonzero(mine & rec["committed"])
            assert len(c) == 1
            g = rec["grad_du"][c[0]]
            want = rve.solve(g)
            assert np.array_equal(rec["stress"][c[0]], want.stress), (gp, step)
            assert np.array_equal(rec["tangent"][c[0]], want.tangent), (gp, step)
            assert rec["dem_steps"][c[0]] == want.dem_steps == solve_steps(g, spp, nmin)
        rve.close()
    eq = summary["solve_equivalents"]
    assert len(eq) == 2 and all(e >= 1.0 for e in eq)   # the committed round costs 1
    assert summary["solve_equivalents_per_step"] == pytest.approx(sum(eq) / 2)
    # the log's count (all DEM steps over the committed solves') is the steps' weighted mean
    from studies.ensemble import solve_equivalents_of_log
    assert min(eq) - 1e-9 <= solve_equivalents_of_log(out) <= max(eq) + 1e-9
    assert summary["failed_attempt_rounds"] == 0
    assert any("cost=" in line for line in lines if line.startswith("step"))
