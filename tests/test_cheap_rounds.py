"""Cheap rounds (issue 22): the cost of a run in full-solve equivalents, cheap Newton rounds
with a straight full-rate commit (solver.trial_rate) and the rate correction, the secant
predictor. Analytic materials through the constitutive interface, and real 60-particle YADE
RVEs: a committed state is a straight full-rate solve of its committed increment, bit for
bit, and a resumed run with every new key equals an uninterrupted one. (solver.two_pass and
solver.stall_cut were measured and deleted: tests/test_scene.py checks their retirement.)"""
from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from coupled.constitutive import Material, Response
from coupled.fem import (LinearElastic, NotConverged, Solver, SolverOptions, axial_loading,
                         cube_mesh, platen_bc)
from coupled.fem.records import solve_equivalents
from coupled.scene import SceneError, validate_scene

P0 = 1e5


class Softening(Material):
    """Elastic (E, ν) tangent reported, as eq. 9; the stress follows f·C:ε, with the secant
    factor f = 1 / (1 + γ̄/γ_r) of the mean accumulated deviatoric strain over the step, so
    the material softens along its path and the reported tangent is ever stiffer than it.

    ``noise``: seeded noise of noise·p0 per stress component (a function of ∇Δu and the
    rate, as a restored RVE's repeatable answer). ``bias``: a cheap trial (rate < 1) is
    stiffer by bias·(1 − rate), as a faster DEM loading is. Every trial's rate is kept; a
    commit of a cheap trial is refused."""

    def __init__(self, n, noise=0.0, bias=0.0, gamma_r=2e-3, seed=7):
        el = LinearElastic(1e8, 0.25, n, initial_stress=-P0 * np.eye(3))
        self._stress, self._tangent = el.stress.copy(), el.tangent.copy()
        self.mu = el.mu
        self.gamma, self.gamma_r = np.zeros(n), gamma_r
        self.noise, self.bias, self.seed = noise, bias, seed
        self.rates, self._last = [], None

    def _answer(self, H, rate):
        H = np.asarray(H, float)
        e = 0.5 * (H + np.swapaxes(H, 1, 2))
        d = e - np.trace(e, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3
        g = self.gamma + np.sqrt(2 / 3 * np.einsum("nij,nij->n", d, d))
        f = 1 / (1 + 0.5 * (self.gamma + g) / self.gamma_r)
        ds = (np.einsum("nijkl,nkl->nij", self._tangent, e)
              + self.bias * (1 - rate) * 2 * self.mu * d)
        s = self._stress + f[:, None, None] * ds
        if self.noise:
            h = hashlib.sha256(np.ascontiguousarray(H).tobytes() + repr(rate).encode()).digest()
            z = np.random.default_rng([self.seed, int.from_bytes(h[:8], "little")])
            z = z.standard_normal(s.shape)
            s = s + self.noise * P0 * 0.5 * (z + np.swapaxes(z, 1, 2))
        self.rates.append(rate)
        self._last = (s, g, rate)
        return Response(s, self._tangent)

    def trial(self, grad_du):
        return self._answer(grad_du, 1.0)

    def cheap_trial(self, grad_du, rate=1.0):
        return self._answer(grad_du, rate)

    def commit(self):
        s, g, rate = self._last
        assert rate == 1.0, "a cheap trial was committed"
        self._stress, self.gamma = s, g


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

def test_cheap_rounds_commit_only_full_rate_trials():
    """trial_rate = 0.3 on a material whose cheap answers are 20 % too stiff: rounds run
    cheap until one converges, its iterate is solved at the full rate, which does not pass
    at once here (the bias), so Newton goes on at the full rate. Every commit is a full-rate
    trial (the material refuses others); the equilibrium is the full-rate one."""
    ref = _solver()
    ref_recs = _load(ref)
    mat = Softening(16, bias=0.2)
    s = _solver(mat, trial_rate=0.3)
    recs = _load(s)
    assert len(recs) == len(ref_recs) and all(r.fraction == 1 for r in recs)
    assert all(r.force_residuals[-1] <= s.opt.rtol_force for r in recs)
    assert sum(r.cheap_rounds for r in recs) > 0 and 0.3 in mat.rates
    confirms = [c for r in recs for c in r.confirm_residuals]
    assert confirms and max(confirms) > s.opt.rtol_force   # a re-solve that did not pass
    for r in recs:   # the cheap rounds are the attempt's, and counted apart
        assert r.cheap_rounds < r.iterations
    a, b = recs[-1].nominal_axial_stress, ref_recs[-1].nominal_axial_stress
    assert abs(a - b) < 5e-3 * abs(b)


def test_rate_correction_brings_the_cheap_rounds_to_the_full_rate_equilibrium():
    """The same 20 %-too-stiff cheap answers with rate_correction = 2: after a missed
    re-solve the cheap rounds carry the rate's error measured there, so the next re-solve
    lands near the full-rate equilibrium. Fewer full-rate rounds than going on at the full
    rate, every commit a full-rate trial, the same equilibrium."""
    plain_mat, mat = Softening(16, bias=0.2), Softening(16, bias=0.2)
    plain = _load(_solver(plain_mat, trial_rate=0.3))
    s = _solver(mat, trial_rate=0.3, rate_correction=2)
    recs = _load(s)
    assert all(r.fraction == 1 and r.force_residuals[-1] <= s.opt.rtol_force for r in recs)
    assert plain_mat.rates.count(1.0) > mat.rates.count(1.0)
    # a correction happened: more than one re-solve in some step
    assert max(len(r.confirm_residuals) for r in recs) > 1
    a, b = recs[-1].nominal_axial_stress, plain[-1].nominal_axial_stress
    assert abs(a - b) < 5e-3 * abs(b)


def test_rate_correction_needs_cheap_rounds():
    with pytest.raises(SceneError, match=r"\[solver\]\.rate_correction needs "
                                         r"solver.trial_rate < 1"):
        validate_scene({"solver": {"rate_correction": 1}})
    validate_scene({"solver": {"rate_correction": 1, "trial_rate": 0.3}})
    with pytest.raises(ValueError, match="rate_correction"):
        SolverOptions(rate_correction=-1)


def test_cheap_rounds_of_a_rateless_material_commit_after_one_more_round():
    """A material without a rate (LinearElastic) answers a cheap round as a full one: the
    re-solve of the converged iterate passes at once (one round more, same state)."""
    spec = cube_mesh(size=(0.05, 0.05, 0.1), elements=(1, 1, 2))
    out = {}
    for rate in (1.0, 0.5):
        m = LinearElastic(1e8, 0.25, 16, initial_stress=-P0 * np.eye(3))
        s = Solver(spec, m, platen_bc(spec), SolverOptions(rtol_force=1e-8, trial_rate=rate),
                   pressure=P0)
        out[rate] = _load(s, steps=2, first_step=0.0)
    for a, b in zip(out[1.0], out[0.5]):
        assert b.iterations == a.iterations + 1 and b.confirm_residuals == [b.force_residuals[-1]]
        assert b.force_residuals[-1] == b.force_residuals[-2]
        assert abs(a.nominal_axial_stress - b.nominal_axial_stress) < 1e-9 * abs(a.nominal_axial_stress)


def test_secant_predictor_starts_closer_than_extrapolation_on_a_softening_material():
    """Graded steps (2e-4, 4e-4, 8e-4, then 1e-3) of a softening material: extrapolation
    scales the last pattern to a step twice its size, the secant predictor solves the step
    once with every point's tangent softened along its last increment. Its first residuals
    are below extrapolation's (measured 1.7e-3, 4.6e-3 against 2.6e-3, 5.3e-3 at the graded
    steps; over all steps after the first 16.2e-3 against 18.2e-3), far below the tangent's;
    the first step (no committed pair yet) is extrapolation's fall-back, the tangent."""
    first = {}
    for pred in ("tangent", "extrapolate", "secant"):
        s = _solver(predictor=pred)
        recs = _load(s)
        first[pred] = [r.force_residuals[0] for r in recs]
        assert all(r.force_residuals[-1] <= s.opt.rtol_force for r in recs)
    assert first["secant"][0] == first["extrapolate"][0] == first["tangent"][0]
    assert all(a < b for a, b in zip(first["secant"][1:3], first["extrapolate"][1:3]))
    assert sum(first["secant"][1:]) < 0.95 * sum(first["extrapolate"][1:])
    assert sum(first["secant"][1:]) < 0.6 * sum(first["tangent"][1:])


@pytest.mark.parametrize("levers", [
    {}, {"trial_rate": 0.5}, {"predictor": "secant"}, {"trial_rate": 0.5, "rate_correction": 2},
    {"trial_rate": 0.5, "predictor": "secant"},
    {"trial_rate": 0.5, "predictor": "secant", "rate_correction": 2}],
    ids=["base", "trial_rate", "secant", "rate_correction", "trial_rate+secant", "all"])
def test_each_lever_converges_on_a_noisy_material(levers):
    """Noise at the tolerance (3e-3 p0 per component, rtol 2e-3) and the noise-aware rule:
    every lever, alone and together, loads the four steps without a failure, commits only
    within the band, and ends within the noise of the base run's stress."""
    s = _solver(Softening(16, noise=3e-3, bias=0.2), rtol_force=2e-3, max_iter=12,
                max_cuts=3, noise_every=2, **levers)
    recs = _load(s, strain=0.004, steps=4, first_step=0.0)
    assert [r.step for r in recs if r.completes_step] == [1, 2, 3, 4]
    o = s.opt
    band = o.rtol_force + o.noise_cap * o.rtol_force
    assert all(r.force_residuals[-1] <= band for r in recs)
    assert abs(recs[-1].nominal_axial_stress - _NOISY_BASE()) < 0.02 * abs(_NOISY_BASE())


def _NOISY_BASE(cache={}):
    if "v" not in cache:
        s = _solver(Softening(16), rtol_force=1e-6, max_iter=40)
        cache["v"] = _load(s, strain=0.004, steps=4, first_step=0.0)[-1].nominal_axial_stress
    return cache["v"]


def _checkpointed(s: Solver, mat: Softening) -> tuple[dict, tuple]:
    """Solver.state() through an npz file, as a checkpoint keeps it, and the material's."""
    import io
    buf = io.BytesIO()
    np.savez(buf, **s.state())
    buf.seek(0)
    with np.load(buf) as z:
        st = {k: z[k] for k in z.files}
    return st, (mat._stress.copy(), mat.gamma.copy())


def test_a_restarted_solver_with_the_new_keys_continues_bit_for_bit():
    """state() / load_state() after two of four steps, with every new lever on (the secant
    predictor's pairs are part of the state): the same records and displacement, bit for
    bit, as the uninterrupted run."""
    keys = dict(trial_rate=0.5, predictor="secant", rate_correction=2, noise_every=1,
                rtol_force=2e-3, max_iter=12, max_cuts=3)

    def incs():
        return axial_loading(0.1, 0.004, 4, pressure=P0, first_step=2e-4)
    full_mat = Softening(16, noise=3e-3, bias=0.2)
    full = _solver(full_mat, **keys)
    list(full.run_loading(incs()))
    a_mat = Softening(16, noise=3e-3, bias=0.2)
    a = _solver(a_mat, **keys)
    done = incs()[:3]                 # the graded steps 2e-4, 4e-4 and the first uniform
    list(a.run_loading(done))
    st, (stress, gamma) = _checkpointed(a, a_mat)
    b_mat = Softening(16, noise=3e-3, bias=0.2)
    b_mat._stress, b_mat.gamma, b_mat._tangent = stress, gamma, a_mat._tangent.copy()
    b = _solver(b_mat, **keys)
    b.load_state(st)
    list(b.run_loading(incs()[b.step_count:]))
    from coupled.fem.records import record_dict
    strip = [{k: v for k, v in record_dict(r).items() if k != "seconds"} for r in b.records]
    want = [{k: v for k, v in record_dict(r).items() if k != "seconds"} for r in full.records]
    assert strip == want
    assert np.array_equal(b.u, full.u) and np.array_equal(b_mat._stress, full_mat._stress)


def test_cost_in_full_solve_equivalents():
    """solve_equivalents: the DEM steps of all of a step's solves over a straight solve's
    (None without DEM); failed attempts count."""
    class R:   # a record's cost fields
        def __init__(self, d, s):
            self.dem_steps, self.straight_dem_steps = d, s
    assert solve_equivalents([R(600, 200), R(300, 100)]) == 3.0
    assert solve_equivalents([R(0, 0)]) is None


@pytest.mark.parametrize("key,value,words", [
    ("trial_rate", 0.0, r"\[solver\]\.trial_rate must be > 0"),
    ("trial_rate", 1.5, r"\[solver\]\.trial_rate must be <= 1.0"),
    ("trial_rate", "fast", r"\[solver\]\.trial_rate must be a finite number"),
    ("predictor", "secants", r"\[solver\]\.predictor must be one of \['extrapolate', "
                             r"'tangent', 'secant'\]"),
])
def test_the_new_keys_are_refused_by_name(key, value, words):
    with pytest.raises(SceneError, match=words):
        validate_scene({"solver": {key: value}})


def test_solver_options_refuse_a_rate_out_of_range():
    with pytest.raises(ValueError, match="trial_rate"):
        SolverOptions(trial_rate=0.0)
    with pytest.raises(ValueError, match="predictor"):
        SolverOptions(predictor="secants")


def test_the_new_keys_are_off_by_default():
    sv = validate_scene({}).solver
    assert sv.trial_rate == 1.0 and sv.rate_correction == 0 and sv.predictor == "extrapolate"


# ---------------------------------------------------------------------------- real RVEs

SOLVER = """
[solver]
trial_rate = {rate}
predictor = "{predictor}"
"""


def _scene_file(tmp_path, strain=0.004, steps=2, rate=0.3, predictor="extrapolate"):
    """The small scene of tests/test_coupled_run.py (16 RVEs of 60 particles) on the serial
    backend, with the new [solver] keys."""
    from test_coupled_run import scene
    p = scene(tmp_path, strain=strain, steps=steps, backend="serial", workers=1)
    p.write_text(p.read_text() + SOLVER.format(rate=rate, predictor=predictor))
    return p


def test_a_committed_state_is_a_straight_full_rate_solve_bit_for_bit(tmp_path, packing_cache):
    """Two load steps on 16 real RVEs (fork restores), cheap rounds at trial_rate 0.3: every
    point's committed stress and tangent equal, bit for bit, those of a fresh RVE that
    solves the committed increments from the packing in turn at the scene's rate; the cheap
    rounds cost fewer DEM steps than straight ones; the summary counts the full-solve
    equivalents."""
    from coupled.dem.increment import solve_steps
    from coupled.dem.rve import RVE
    from coupled.run import run_scene
    from coupled.scene import load_scene
    from data_schema import read_records
    from rve_sampling.packing import prepare_packing, spec_from_section
    sc = load_scene(_scene_file(tmp_path, rate=0.3))
    out = tmp_path / "run"
    from rve_sampling.packing import packing_provider
    lines = []
    summary = run_scene(sc, out, provide_packing=packing_provider(log=lines.append),
                        log=lines.append)
    assert summary["completed"], lines
    rec = read_records(out / "rve_log.h5", ["step", "gauss_point", "grad_du", "stress",
                                            "tangent", "committed", "dem_steps"])
    spp, nmin = sc.rve.steps_per_strain, sc.rve.min_steps
    path = prepare_packing(spec_from_section(sc.rve, sc.rve.void_ratio, sc.rve.seed,
                                             sc.effects)).path
    cheap = 0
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
            straight = np.array([solve_steps(x, spp, nmin) for x in rec["grad_du"][mine]])
            cheap += int(np.sum(rec["dem_steps"][mine] < straight))
        rve.close()
    assert cheap > 0 and summary["cheap_rounds"] > 0
    eq = summary["solve_equivalents"]
    assert len(eq) == 2 and all(1.0 <= e < max(summary["newton_iterations"]) for e in eq)
    assert summary["solve_equivalents_per_step"] == pytest.approx(sum(eq) / 2)
    # the log's count (all DEM steps over the committed solves') is the steps' weighted mean
    from studies.ensemble import solve_equivalents_of_log
    assert min(eq) - 1e-9 <= solve_equivalents_of_log(out) <= max(eq) + 1e-9
    assert summary["failed_attempt_rounds"] == 0
    assert any("cost=" in line for line in lines if line.startswith("step"))


@pytest.mark.slow
def test_a_resumed_run_with_the_new_keys_equals_an_uninterrupted_one(tmp_path, packing_cache):
    """trial_rate and the secant predictor on: a run killed after its step-2 checkpoint and
    resumed gives the uninterrupted run's results, log and costs."""
    from data_schema import read_records
    from test_coupled_run import _run_and_kill, assert_same_numbers, femxdem, results
    sc = _scene_file(tmp_path, strain=0.004, steps=4, rate=0.5, predictor="secant")
    full = tmp_path / "full"
    femxdem("run", sc, "--out", full)
    killed = tmp_path / "killed"
    _run_and_kill(sc, killed, "step    3/4")
    assert (killed / "checkpoint" / "state.npz").exists()
    femxdem("run", sc, "--out", killed, "--resume")
    assert_same_numbers(results(killed), results(full))
    a = read_records(full / "rve_log.h5", ["stress", "grad_du", "committed", "dem_steps"])
    b = read_records(killed / "rve_log.h5", ["stress", "grad_du", "committed", "dem_steps"])
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (full, killed))
    for k in ("solve_equivalents", "newton_residuals", "confirm_residuals",
              "failed_attempt_rounds", "cheap_rounds", "dem_steps", "dem_solves", "restores"):
        assert sa[k] == sb[k], k
    assert sb["resumed_after_step"] == 2 and sa["resumed_after_step"] is None


def _packing60():
    from rve_sampling.packing import prepare_packing, spec_from_section
    sc = validate_scene({"rve": {"particles": 60, "void_ratio": 0.62, "seed": 4}})
    return str(prepare_packing(spec_from_section(sc.rve, 0.62, 4, sc.effects)).path)


def _grad(k):
    g = np.zeros((3, 3))
    g[2, 2], g[0, 0], g[1, 1], g[0, 2] = -2e-3 * k, 7e-4 * k, 7e-4 * k, 2e-4 * k
    return g


@pytest.mark.parametrize("restore", ["fork", "checkpoint"])
def test_a_worker_solves_a_cheap_trial_at_its_rate_and_the_next_full_one_straight(
        restore, packing_cache):
    """A worker's rounds at rate 0.3 cost 0.3 of the DEM steps; the same increment again at
    the same rate is a repetition, at the scene's rate a restore and a straight solve,
    equal bit for bit to a fresh RVE's from the committed state (fork restores; checkpoint
    restores from the packing file's state too, later ones to round-off: loadTmp
    deserializes, docs/dem.md)."""
    from coupled.dem.increment import solve_steps
    from coupled.dem.rve import RVE
    from coupled.pool import Assignment, RVEHost, RVEOptions
    from coupled.pool.snapshot import ShardHost, fork_available
    if restore == "fork" and not fork_available():
        pytest.skip("fork restores need Linux")
    path = _packing60()
    host = ShardHost(0) if restore == "fork" else RVEHost(0)
    opts = RVEOptions(restore=restore)
    host.handle("load", (opts, [Assignment(0, path, "p60")]))
    ref = RVE(path)
    for step in range(2):
        g = _grad(1.0 + step)
        cheap = host.handle("trial", ({0: g}, 2e-3, 0.3))[0]
        assert cheap.dem_steps == solve_steps(g, 0.3 * opts.steps_per_strain, opts.min_steps)
        assert host.handle("trial", ({0: g}, 2e-3, 0.3))[0].repeated
        full = host.handle("trial", ({0: g}, 2e-3))[0]
        assert not full.repeated and full.restored
        want = ref.solve(g)
        assert full.dem_steps == want.dem_steps
        if restore == "fork" or step == 0:
            assert np.array_equal(full.stress, want.stress)
            assert np.array_equal(full.tangent, want.tangent)
        else:
            np.testing.assert_allclose(full.stress, want.stress, rtol=0,
                                       atol=1e-9 * np.abs(want.stress).max())
        host.handle("commit", None)
    host.handle("close", None)
    ref.close()


def test_sparse_checkpoints_replay_cheap_increments_at_their_rate(packing_cache):
    """update = incremental with a checkpoint every 10 commits: committed steps that mixed
    rates (a cheap trial, then the full-rate restore) are replayed at their rates after a
    cut, landing where a checkpoint at every commit restores (to the round-off of
    replayed DEM steps)."""
    from coupled.pool import Assignment, RVEHost, RVEOptions
    path = _packing60()
    out = {}
    for k in (1, 10):
        h = RVEHost(0)
        h.handle("load", (RVEOptions(update="incremental", checkpoint_every=k),
                          [Assignment(0, path, "p60")]))
        for step in range(2):
            h.handle("trial", ({0: _grad(1.0)}, 2e-3, 0.3))
            h.handle("trial", ({0: _grad(1.1)}, 2e-3, 0.3))        # a cheap correction
            h.handle("trial", ({0: _grad(1.1)}, 2e-3))             # full rate: restored
            h.handle("commit", set())
        h.handle("trial", ({0: _grad(1.0)}, 2e-3))
        cut = h.handle("trial", ({0: _grad(0.5)}, 1e-3))[0]       # shrunk: restored
        out[k] = (cut.stress, h.restores)
        h.handle("close", None)
    assert out[1][1] == 3 and out[10][1] == 3
    np.testing.assert_allclose(out[10][0], out[1][0], rtol=0,
                               atol=1e-9 * np.abs(out[1][0]).max())
