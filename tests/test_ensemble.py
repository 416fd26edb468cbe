"""The perturbed ensemble and its verdict (studies/ensemble/).

First on synthetic runs whose scatter is known (the verdict's false-fail rate is what its
design says, a shift of a few σ fails, identical members are refused), then on real small
runs (real YADE RVEs in real workers): the members diverge, a member left out and a member
kept out pass, a physics change fails with exit 1, and an ensemble of a material without
chaos (linear elastic) is refused.
"""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from coupled.scene import load_scene
from scenes import dem_scene, le_scene
from studies import ensemble as E


def synthetic(rng, n_steps=12, shift=0.0, scatter=2e3, peak_step=4):
    """A run's quantities: a hardening–softening σ_a curve plus path scatter growing past
    the peak (as measured: ~0 at step 1, a few % of the peak later), an ε_q field."""
    strain = 0.002 * np.arange(1, n_steps + 1)
    k = np.arange(n_steps)
    base = 1e5 + 2.6e5 * np.minimum(1.0, (k + 1) / (peak_step + 1)) - 1.5e4 * np.maximum(0, k - peak_step)
    grow = scatter * np.minimum(1.0, k / 3)
    sig = base * (1 + shift) + grow * rng.standard_normal(n_steps)
    ev = -0.001 * k + 1e-4 * np.minimum(1.0, k / 3) * rng.standard_normal(n_steps)
    eq = 0.02 + 0.01 * np.linspace(0, 1, 16) + 1e-3 * rng.standard_normal(16)
    return E.RunQuantities("synthetic", strain, sig, ev, np.full(n_steps, 0.002), eq, None)


def test_the_bound_is_a_student_t_prediction_bound():
    """Leave-one-out deviations of exchangeable scalar draws give σ̂ ≈ σ and T = t·σ̂·√(1+1/K)."""
    from scipy.stats import t as student
    rng = np.random.default_rng(0)
    runs = [synthetic(rng) for _ in range(6)]
    tol = E.tolerances(runs)
    peak = tol["peak"]
    k = len(runs)
    expected = student.ppf(1 - E.ALPHA / 2, k - 1) * peak.sigma * np.sqrt(1 + 1 / k)
    assert peak.bound == pytest.approx(expected)
    # the strain at the peak is quantised by the step: its σ̂ is at least that resolution
    assert tol["peak_strain"].sigma >= 0.2 / np.sqrt(12) - 1e-12


def test_the_band_geometry_is_known_to_one_gauss_point_more_or_less():
    """A planar band on a grid of points: band_geometry's resolution steps are half the change
    between the fits to one point more and one fewer, and the members' mean step enters the
    band's σ̂ as a quantisation (Δ²/12), so a band no run can resolve finer is not judged
    finer than the mesh places it."""
    from studies.report.analysis import fit_band
    rng = np.random.default_rng(3)
    g = np.stack(np.meshgrid(*[np.linspace(0, 1, 6)] * 2, np.linspace(0, 2, 10), indexing="ij"),
                 -1).reshape(-1, 3)
    dist = np.abs((g - [0.5, 0.5, 1.0]) @ np.array([0.6, 0.0, 0.8]))
    runs = []
    for _ in range(5):
        eq = 0.01 + 0.03 * np.exp(-(dist / 0.15) ** 2) + 1e-4 * rng.standard_normal(len(g))
        band = E.band_geometry(g, eq, "ctc")
        n = fit_band(g, eq, "ctc")["n_points"]
        a0, a1 = (fit_band(g, eq, "ctc", points=m)["angle_to_minor"] for m in (n - 1, n + 1))
        assert band["angle_step"] == pytest.approx(abs(a1 - a0) / 2)
        assert band["angle_step"] > 0 and band["width_step"] > 0
        r = synthetic(rng)
        runs.append(E.RunQuantities("synthetic", r.strain, r.sigma_a, r.eps_v, r.step_size,
                                    eq, band))
    tol = E.tolerances(runs)
    step = np.mean([r.band["angle_step"] for r in runs])
    assert tol["band_angle"].sigma >= step / np.sqrt(12) - 1e-12
    scatter = np.std([r.band["angle"] for r in runs])
    assert step / np.sqrt(12) > scatter   # the weights' scatter is below what the mesh resolves


def test_false_fail_rate_is_small_and_a_shift_fails():
    """Over many synthetic ensembles: an exchangeable candidate fails in few of them (all
    quantities together), a 5 % shift of the physics in nearly all."""
    rng = np.random.default_rng(1)
    trials, fails, caught = 200, 0, 0
    for _ in range(trials):
        runs = [synthetic(rng) for _ in range(6)]
        tol = E.tolerances(runs)
        for cand, shift in ((synthetic(rng), False), (synthetic(rng, shift=-0.05), True)):
            rows = E.judge_quantities(cand, runs, tol)
            failed = any(r["distance"] > 1 for r in rows)
            if shift:
                caught += failed
            else:
                fails += failed
    assert fails / trials <= 0.10, fails
    assert caught / trials >= 0.95, caught


def test_identical_members_are_refused():
    rng = np.random.default_rng(2)
    run = synthetic(rng)
    with pytest.raises(E.DegenerateEnsemble, match="did not diverge"):
        E.tolerances([run, run, run, run])


def test_too_few_members_and_a_run_that_stopped():
    rng = np.random.default_rng(3)
    runs = [synthetic(rng) for _ in range(4)]
    with pytest.raises(ValueError, match="at least 4 members"):
        E.tolerances(runs[:3])
    tol = E.tolerances(runs)
    short = synthetic(rng, n_steps=7)
    rows = E.judge_quantities(short, runs, tol)
    assert rows[0]["name"] == "completed" and rows[0]["distance"] == np.inf


def test_a_run_with_finer_load_steps_is_read_at_the_members_strains():
    """A run whose load steps end at every member strain and between them is judged at the
    members' strains: a maximum between their points moves neither its peak nor its strain
    at the peak."""
    rng = np.random.default_rng(4)
    runs = [synthetic(rng) for _ in range(6)]
    tol = E.tolerances(runs)
    cand = synthetic(rng)
    fine = np.column_stack([cand.strain - 0.001, cand.strain]).ravel()
    sig = np.interp(fine, cand.strain, cand.sigma_a)
    ev = np.interp(fine, cand.strain, cand.eps_v)
    sig[0::2] += 5e4                                # a spike between every pair of ends
    finer = E.RunQuantities("fine", fine, sig, ev, np.diff(np.r_[0.0, fine]), cand.eps_q, None)
    same = {r["name"]: r["deviation"] for r in E.judge_quantities(cand, runs, tol)}
    read = {r["name"]: r["deviation"] for r in E.judge_quantities(finer, runs, tol)}
    assert read == pytest.approx(same, rel=1e-12, abs=1e-12)


def test_members_are_the_scene_and_seeded_perturbations():
    assert E.member_overrides(None, 0)["solver.perturbation"] == 0.0
    a, b = E.member_overrides(None, 1), E.member_overrides(None, 2)
    assert a["solver.perturbation"] == b["solver.perturbation"] == E.PERTURBATION
    assert a["solver.perturbation_seed"] != b["solver.perturbation_seed"]
    assert a["rve.update"] == "restore"
    assert E.member_overrides(None, 3, 0.1)["solver.perturbation"] == 0.1
    assert E.member_overrides(None, 0, 0.1)["solver.perturbation"] == 0.0   # the scene itself


def test_the_perturbation_changes_the_first_iterate_only(tmp_path):
    """Linear elastic (no chaos, exact Newton): a perturbed first iterate converges to the
    same equilibrium within the tolerance, and the same seed gives the same numbers."""
    from coupled.run import run_scene
    (tmp_path / "le.toml").write_text(LE)
    sc = load_scene(tmp_path / "le.toml")
    ref = run_scene(sc, tmp_path / "a", log=lambda m: None)
    pert = {"solver.perturbation": 1e-3, "solver.perturbation_seed": 4}
    b = run_scene(load_scene(tmp_path / "le.toml", pert), tmp_path / "b", log=lambda m: None)
    c = run_scene(load_scene(tmp_path / "le.toml", pert), tmp_path / "c", log=lambda m: None)
    qa, qb, qc = (E.read_quantities(tmp_path / n) for n in "abc")
    assert np.allclose(qa.sigma_a, qb.sigma_a, rtol=1e-6) and not np.array_equal(qa.sigma_a, qb.sigma_a)
    assert np.array_equal(qb.sigma_a, qc.sigma_a)
    assert ref["completed"] and b["completed"] and c["completed"]


# ---------------------------------------------------------------- real runs (YADE, workers)
SMALL = dem_scene("ens-small", 0.01, 10, loading={"test": "ctc"}, size=(0.05, 0.05, 0.1),
                  elements=(1, 1, 2), rve={"particles": 100, "void_ratio": 0.55, "seed": 3},
                  parallel={"backend": "local", "workers": 2},
                  outputs={"every": 5, "figures": False})


@pytest.fixture(scope="module")
def real(tmp_path_factory, packing_cache):
    from conftest import femx
    d = tmp_path_factory.mktemp("ensemble")
    (d / "scene.toml").write_text(SMALL)
    r = femx("ensemble", d / "scene.toml", "--members", "4", "--extra", "1", "--out", d / "ens")
    return d, r.stdout


@pytest.mark.slow
def test_real_members_diverge_and_the_left_and_kept_out_pass(real):
    d, out = real
    ens = json.loads((d / "ens" / "ensemble.json").read_text())
    assert len(ens["members"]) == 4
    assert ens["divergence"][0] < ens["divergence"][-1] and ens["divergence"][-1] > 1e-3
    scenes = [(d / "ens" / f"member-0{k}" / "scene.toml").read_text().splitlines()
              for k in range(3)]
    changed = {a for k in (1, 2) for a, b in zip(scenes[0], scenes[k]) if a != b}
    assert changed and all(line.startswith("perturbation") for line in changed), changed
    assert "false fails: 0 of 5" in out, out
    # every verdict row carries its cost against the members' median, with their range
    row = next(line for line in out.splitlines() if line.startswith("| member-04 (kept out)"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert len(cells) == 9 and float(cells[4]) > 0, row
    assert all(re.fullmatch(r"\d+\.\d\d \(\d+\.\d\d–\d+\.\d\d\)", c) for c in cells[5:8]), row


@pytest.mark.slow
def test_a_physics_change_fails_with_exit_1(real):
    from conftest import femx
    d, _ = real
    femx("run", d / "scene.toml", "--set", "loading.confining=1.3e5", "--out", d / "other")
    r = femx("compare", d / "ens" / "member-00", d / "other", "--ensemble", d / "ens",
             "--out", d / "cmp", ok=False)
    assert r.returncode == 1 and r.stdout.startswith("FAIL: worst quantity"), r.stdout + r.stderr
    r = femx("compare", d / "ens" / "member-00", d / "ens" / "kept_out" / "member-04",
             "--ensemble", d / "ens", "--out", d / "cmp-pass")
    assert r.stdout.startswith("PASS"), r.stdout


@pytest.mark.slow
def test_an_archived_ensemble_is_judged_on_another_machine_without_dem(real):
    """The study's runs archived as records (no RVE log, no checkpoint) seed an empty folder:
    nothing runs again, and the report (tolerances, verdicts, costs) is the same; the archive
    is an ensemble folder for compare."""
    from conftest import femx
    d, _ = real
    femx("ensemble", d / "scene.toml", "--members", "4", "--extra", "1", "--out", d / "ens",
         "--archive", d / "arch")
    files = {p.relative_to(d / "arch").as_posix() for p in (d / "arch").rglob("*") if p.is_file()}
    assert "member-03/log_work.json" in files and "kept_out/member-04/results.nc" in files
    assert not any(f.endswith(("rve_log.h5", ".npz")) for f in files), files
    r = femx("ensemble", d / "scene.toml", "--members", "4", "--extra", "1",
             "--out", d / "elsewhere", "--archive", d / "arch")
    assert "5 finished run(s) taken from the archive" in r.stdout, r.stdout
    assert "running" not in r.stdout and "resuming" not in r.stdout, r.stdout
    assert (d / "elsewhere" / "ensemble.md").read_text() == (d / "ens" / "ensemble.md").read_text()
    r = femx("compare", d / "arch" / "member-00", d / "arch" / "kept_out" / "member-04",
             "--ensemble", d / "arch", "--out", d / "cmp-arch")
    assert r.stdout.startswith("PASS"), r.stdout
    # a command of another scene never runs over the archive's members (a --set left out,
    # a default changed since): refused before any DEM, the archive untouched
    before = {p: p.read_bytes() for p in (d / "arch").rglob("*") if p.is_file()}
    r = femx("ensemble", d / "scene.toml", "--set", "solver.rtol_force=0.029", "--members",
             "4", "--extra", "1", "--out", d / "other", "--archive", d / "arch", ok=False)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "the archived run is of another scene" in r.stderr, r.stderr
    assert "[solver].rtol_force" in r.stderr and "running" not in r.stdout, r.stdout
    assert before == {p: p.read_bytes() for p in (d / "arch").rglob("*") if p.is_file()}


LE = le_scene("le", 4, solver={"rtol_force": 1e-12},
              outputs={"every": 1, "figures": False, "vtk": False})


def test_a_material_without_chaos_is_refused(tmp_path):
    """Linear elastic members, Newton converged to round-off: the perturbed first iterates
    leave no trace, so the ensemble is refused, naming why (exit 2)."""
    from conftest import femx
    (tmp_path / "le.toml").write_text(LE)
    r = femx("ensemble", tmp_path / "le.toml", "--members", "4", "--extra", "0",
             "--out", tmp_path / "ens", ok=False)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "did not diverge" in r.stderr.splitlines()[-1], r.stderr


@pytest.mark.slow
def test_the_members_logs_give_each_committed_attempts_iterates(real):
    """The bench's reading of a restore run's log (studies.bench.coupled.attempts, the first
    iterate's distance of runs older than summary.json's record): every committed attempt is
    found in the log, its last iterate is the committed one, every failed round was above
    rtol_force."""
    from studies.bench.coupled import attempts
    d, _ = real
    for run in [d / "ens" / f"member-0{k}" for k in range(4)]:
        s = json.loads((run / "summary.json").read_text())
        rtol = load_scene(run / "scene.toml").solver.rtol_force
        a = attempts(run)
        assert [len(x["rf"]) for x in a] == s["newton_iterations"]
        assert all(x["distance"][-1] == 0 and min(x["distance"][:-1], default=1) > 0
                   and all(f > rtol for f in x["rf"][:-1]) for x in a)


def test_a_finished_run_of_older_code_is_the_same_scene(tmp_path):
    """A run folder whose scene.toml lacks keys added since (they take their defaults) is
    the same scene, for keeping a finished run and for resuming one; a changed value is not."""
    from coupled.run_folder import scene_differences
    (tmp_path / "le.toml").write_text(LE)
    sc = load_scene(tmp_path / "le.toml")
    text = sc.to_toml()
    older = "\n".join(line for line in text.splitlines()
                      if not line.startswith("min_jacobian_ratio"))
    assert older != text
    run = tmp_path / "run"
    run.mkdir()
    (run / "scene.toml").write_text(older + "\n")
    assert E._same_scene(run, sc)
    # a key whose default changed since reads at the default it ran with: another scene
    bounded = load_scene(tmp_path / "le.toml", {"solver.iterate_bound": 4.0})
    unbounded = "\n".join(line for line in bounded.to_toml().splitlines()
                          if not line.startswith("iterate_bound"))
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "scene.toml").write_text(unbounded + "\n")
    assert not E._same_scene(tmp_path / "old", bounded)
    assert E._same_scene(tmp_path / "old", load_scene(tmp_path / "le.toml",
                                                      {"solver.iterate_bound": 0.0}))
    assert scene_differences(older, text) == []
    other = load_scene(tmp_path / "le.toml", {"solver.rtol_force": 1e-6})
    assert not E._same_scene(run, other)
    assert scene_differences(older, other.to_toml())


@pytest.mark.slow
def test_accuracy_vs_time_judges_knobs_by_the_ensemble(real):
    """studies.oneoff.accuracy_vs_time on a real ensemble: a looser tolerance (numerical, the same
    packing) and another packing (realization) are run into the ensemble's folder, judged,
    costed against the members, drawn; a second sweep keeps the finished runs."""
    from studies.oneoff import accuracy_vs_time as A
    d, _ = real
    todo = [A.Knob("knob/rtol_force-0.2", "numerical", lambda sc: {"solver.rtol_force": 0.2}),
            A.Knob("realization/seed+1", "realization", A._seed(1))]
    said = []
    rows, members = A.sweep(d / "ens", todo=todo, log=said.append)
    assert [r["kind"] for r in rows] == ["numerical", "realization"]
    loose, other = rows
    assert loose["label"] == "solver.rtol_force = 0.2" and other["seed"] == 4
    assert loose["particle_steps_ratio"] < members["high"] and loose["distance"] > 0
    assert members["max"] <= 1.0 and members["low"] <= 1.0 <= members["high"]
    md = A.write(rows, members, d / "ens", None, "test")
    assert (d / "ens" / "accuracy_vs_time.png").stat().st_size > 10_000
    assert "solver.rtol_force = 0.2" in md and "| 100 | 2 |" in md
    said.clear()
    A.sweep(d / "ens", todo=todo, log=said.append)
    assert sum("finished, kept" in m for m in said) == 2, said


def test_only_names_a_run_of_the_chosen_tables(tmp_path):
    """--only with a name no chosen table has is refused before any run, naming the allowed."""
    from conftest import femx
    (tmp_path / "le.toml").write_text(LE)
    r = femx("ensemble", tmp_path / "le.toml", "--members", "4", "--variants", "--only",
             "secant", "--out", tmp_path / "ens", ok=False)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "--only: secant" in r.stderr and "substeps-2" in r.stderr, r.stderr
    assert not (tmp_path / "ens" / "member-00").exists()
