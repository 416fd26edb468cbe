"""Coupled FEM×DEM runs with real YADE RVEs in real worker processes and MPI ranks:
identical numbers for any backend and worker count, resume after SIGKILL, a valid log."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from scenes import TINY_RVE, scene_toml

EXE = str(Path(sys.executable).with_name("femxdem"))

SMALL_OUTPUTS = {"fields": ["displacement", "eps_q", "stress", "void_ratio", "mean_rotation"],
                 "every": 2, "checkpoint_every": 2, "figures": False}


def scene(tmp_path, name="scene.toml", test="ctc", strain=0.006, steps=3, backend="local",
          workers=2):
    p = tmp_path / name
    p.write_text(scene_toml("small", specimen={"size": [0.05, 0.05, 0.1], "elements": [1, 1, 2]},
                            rve=dict(TINY_RVE),
                            loading={"test": test, "axial_strain": strain, "steps": steps},
                            parallel={"backend": backend, "workers": workers},
                            outputs=SMALL_OUTPUTS))
    return p


def worker_pids(line: str) -> list[int]:
    """The worker pids a run prints on its "RVE pool: … (pids P0 P1 …)" line."""
    return [int(x) for x in line.split("(pids ")[1].split(")")[0].split()]


def femxdem(*args, mpi_ranks=0, timeout=900):
    cmd = [EXE, *map(str, args)]
    if mpi_ranks:
        cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", str(mpi_ranks), *cmd]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r.stdout


# provenance that differs between two runs of the same numbers (the scene text differs in
# its [parallel] section between backends: compared on its own below)
VOLATILE_ATTRS = ("created", "host", "wall_seconds", "femxdem_version", "scene")


def results(run_dir) -> xr.Dataset:
    with xr.open_dataset(Path(run_dir) / "results.nc", engine="h5netcdf") as ds:
        ds = ds.load()
    for k in VOLATILE_ATTRS:
        ds.attrs.pop(k, None)
    return ds


def assert_same_numbers(a: xr.Dataset, b: xr.Dataset):
    """The same results: every variable, coordinate, dimension and attribute."""
    xr.testing.assert_identical(a, b)


@pytest.fixture(scope="module")
def reference(tmp_path_factory, packing_cache):
    """The small scene on 2 local worker processes."""
    d = tmp_path_factory.mktemp("ref")
    out = femxdem("run", scene(d), "--out", d / "run")
    # measured: the third step of this scene is cut once (two sub-steps)
    assert "all 3 load steps done in 4 committed (sub)steps" in out, out
    return d / "run"


def test_results_and_outputs_of_a_run(reference):
    summary = json.loads((reference / "summary.json").read_text())
    assert summary["cut_steps"] == 1 and summary["committed_substeps"] == 4
    code = summary["code"]
    head = subprocess.run(["git", "-C", str(Path(__file__).parents[1]), "rev-parse", "HEAD"],
                          capture_output=True, text=True)
    assert code["commit"] == (head.stdout.strip() if head.returncode == 0 else None)
    r = results(reference)
    assert r["axial_strain"][-1] == pytest.approx(0.006)
    assert np.all(r["axial_stress"][1:] > 1.2e5)      # CTC loads the top beyond p0
    assert r["field_stress"].shape[1:] == (16, 3, 3)  # 2 elements x 8 Gauss points
    # the VTK of the last step holds the mesh (27-node hexahedra, filled from the 20-node
    # solution) and that step's displacement
    import meshio
    from coupled.run import build_specimen
    from coupled.scene import load_scene
    spec = build_specimen(load_scene(reference / "scene.toml"))
    m = meshio.read(reference / "vtk" / "step_00003.vtu")
    assert sum(len(c.data) for c in m.cells) == spec.n_elements == 2
    np.testing.assert_allclose(m.point_data["displacement"],
                               spec.fill_quadratic(r["node_displacement"].values[-1]))
    # the run folder keeps the scene it ran, as the scene parser reads it back
    from coupled.scene import load_scene
    assert load_scene(reference / "scene.toml").to_toml() == (reference / "scene.toml").read_text()
    s = json.loads((reference / "summary.json").read_text())
    assert s["completed"] and s["dem_solves"] > 0 and s["dem_steps"] > 0
    assert set(s["time_breakdown"]) >= {"dem", "fem", "transport", "logging", "other"}
    assert len(s["newton_iterations"]) == s["committed_substeps"]


@pytest.mark.parametrize("backend,workers,ranks", [
    ("serial", 1, 0), ("local", 1, 0),
    pytest.param("mpi", 0, 3, marks=pytest.mark.requires_mpi)])
def test_same_numbers_for_any_backend_and_worker_count(reference, tmp_path, backend, workers,
                                                       ranks):
    out = tmp_path / "run"
    femxdem("run", scene(tmp_path, backend=backend, workers=workers), "--out", out,
            mpi_ranks=ranks)
    assert_same_numbers(results(out), results(reference))
    from coupled.scene import load_scene
    a, b = (load_scene(d / "scene.toml").data for d in (out, reference))
    assert {k: v for k, v in a.items() if k != "parallel"} == \
        {k: v for k, v in b.items() if k != "parallel"}


def test_log_holds_every_solve_and_validates(reference):
    from data_schema import read_records, validate
    assert validate(reference / "rve_log.h5") == []
    rec = read_records(reference / "rve_log.h5")
    r = results(reference)
    committed = rec["committed"]
    # one committed solve per Gauss point and committed step, equal to the results' stress
    assert committed.sum() == 16 * (len(r["axial_strain"]) - 1)
    last = (rec["step"] == rec["step"].max()) & committed
    order = np.argsort(rec["gauss_point"][last])
    assert np.array_equal(rec["stress"][last][order], r["field_stress"][-1])
    # diagnostics: of committed states only; everywhere at output steps (the last one)
    assert np.all(np.isfinite(rec["void_ratio"][last]))
    assert np.all(np.isnan(rec["void_ratio"][~committed]))


def _run_and_kill(scene_file, out, after_line):
    """Start a run and SIGKILL it once it printed ``after_line``; returns what it printed."""
    p = subprocess.Popen([EXE, "run", str(scene_file), "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         start_new_session=True)
    seen = []
    for line in p.stdout:
        seen.append(line)
        if line.startswith(after_line):
            os.killpg(p.pid, signal.SIGKILL)  # the master and its workers, at once
            break
    p.wait(timeout=60)
    assert p.returncode == -signal.SIGKILL, "".join(seen)
    return seen


def test_resume_after_sigkill_equals_uninterrupted_run(tmp_path, packing_cache):
    sc = scene(tmp_path, steps=6)
    full = tmp_path / "full"
    femxdem("run", sc, "--out", full)
    killed = tmp_path / "killed"
    _run_and_kill(sc, killed, "step    5/6")
    # the log of a killed run is valid and holds every step committed before the kill
    from data_schema import read_records, validate
    assert validate(killed / "rve_log.h5") == []
    steps = read_records(killed / "rve_log.h5", ["step", "committed"])
    assert steps["committed"].sum() >= 16 * 4
    assert (killed / "checkpoint" / "state.npz").exists()
    femxdem("run", sc, "--out", killed, "--resume")
    assert_same_numbers(results(killed), results(full))
    a = read_records(full / "rve_log.h5", ["stress", "grad_du", "committed"])
    b = read_records(killed / "rve_log.h5", ["stress", "grad_du", "committed"])
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_resume_without_checkpoint_is_refused(tmp_path, packing_cache):
    r = subprocess.run([EXE, "run", str(scene(tmp_path)), "--out", str(tmp_path / "none"),
                        "--resume"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "no checkpoint" in r.stderr


def test_bad_scene_is_refused_before_any_dem(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[loading]\ntest = "ctx"\n')
    r = subprocess.run([EXE, "run", str(p), "--out", str(tmp_path / "o")], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2 and "[loading].test must be one of" in r.stderr
    assert not (tmp_path / "o" / "rve_log.h5").exists()


# one 20-node element, smooth platens, all 8 Gauss points the same packing (issue 4's check;
# studies/single_element.py, removed in 33a4350, ran it over rates and load steps: docs/results.md)
SINGLE_ELEMENT = """
[specimen]
size = [0.05, 0.05, 0.05]
elements = [1, 1, 1]
[rve]
particles = {particles}
void_ratio = 0.528
seed = {seed}
update = "{update}"
steps_per_strain = {spe}
[loading]
platens = "smooth"
axial_strain = {strain}
steps = {steps}
[parallel]
backend = "serial"
[outputs]
fields = ["stress"]
track = [0, 1, 2, 3, 4, 5, 6, 7]
vtk = false
figures = false
log = false
checkpoint_every = 0
"""


def single_element_against_rve(work, spe: float, steps: int, strain: float,
                                update: str = "restore", particles: int = 300,
                                seed: int = 1) -> dict:
    """Coupled single element vs pure RVE: mean/max |Δq| and peaks, relative to the RVE peak."""
    from coupled.dem.element_tests import ElementTest, run_element_test
    from coupled.dem.rve import RVE
    from coupled.run import run_scene
    from coupled.scene import scene_from_text
    from rve_sampling.packing import packing_provider, prepare_packing, spec_from_section
    provide = packing_provider(log=lambda m: None)
    sc = scene_from_text(SINGLE_ELEMENT.format(particles=particles, seed=seed, update=update,
                                               spe=spe, strain=strain, steps=steps))
    work = Path(work)
    run_scene(sc, work, provide, log=lambda m: None, overwrite=True)
    with xr.open_dataset(work / "results.nc", engine="h5netcdf") as ds:
        ea, q_fem = ds.axial_strain.values.copy(), ds.gp_q.values.mean(axis=1)
    packing = prepare_packing(spec_from_section(sc.rve, sc.rve.void_ratio, sc.rve.seed))
    rve = RVE(packing.path, steps_per_strain=spe)
    h = run_element_test(rve, ElementTest(path="ctc", axial_strain=strain, steps_per_strain=spe))
    rve.close()
    q_rve = np.interp(ea, h["axial_strain"], h["q"])
    peak = float(h["q"].max())
    d = np.abs(q_fem - q_rve)[1:]   # step 0 is the common initial state
    return dict(spe=spe, steps=steps, update=update, mean=float(d.mean() / peak),
                max=float(d.max() / peak), peak_rve=peak, peak_fem=float(q_fem.max()),
                peak_diff=float(abs(q_fem.max() - peak) / peak))


@pytest.mark.slow
def test_single_element_follows_the_pure_rve_test(packing_cache, tmp_path):
    """One element, smooth platens, all RVEs the same packing: a homogeneous CTC whose
    Gauss points must follow the pure-DEM drained CTC of that packing (Fig. 6 open circles),
    both at 3e5 DEM steps per unit strain (at the authors' 1e5 both are rate-dependent and the
    coupled peak is 3.4 % low; docs/results.md, "One element against one RVE"). Measured: peak q
    within 0.6 %, mean |Δq| 2.5 % of the peak over 1 % strain (the fluctuation of a
    300-particle RVE; 2.1 % at 1e6 steps per unit strain)."""
    r = single_element_against_rve(tmp_path / "run", spe=3e5, steps=10, strain=0.01)
    print(r)
    assert r["peak_diff"] < 0.02
    assert r["mean"] < 0.03


def test_killed_worker_is_restarted_and_nothing_is_lost(reference, tmp_path):
    """SIGKILL one worker process mid-run: the master restarts it, replays its RVEs from the
    states on disk through every trial and commit since, repeats the round, and the run ends
    with the numbers of the uninterrupted run."""
    out = tmp_path / "run"
    p = subprocess.Popen([EXE, "run", str(scene(tmp_path)), "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines, victim = [], None
    for line in p.stdout:
        lines.append(line)
        if line.startswith("RVE pool:"):
            victim = worker_pids(line)[1]
        if line.startswith("step    1/3") and victim:
            os.kill(victim, signal.SIGKILL)
            victim = 0
    p.wait(timeout=600)
    text = "".join(lines)
    assert p.returncode == 0, text
    assert "worker 1 died" in text and "replaying" in text
    assert_same_numbers(results(out), results(reference))


def test_sparse_rve_checkpoints_replay_to_the_same_state(dense300):
    """update = incremental with an in-memory checkpoint only every 10 commits: a step cut
    restores the older checkpoint and replays the committed increments since, landing where a
    checkpoint at every commit would have restored (to round-off: replayed DEM steps)."""
    from coupled.pool import Assignment, RVEHost, RVEOptions
    g = np.zeros((3, 3))
    g[2, 2], g[0, 0], g[1, 1] = -0.002, 0.0007, 0.0007
    g2 = g.copy()
    g2[0, 0] = 0.0009
    out = {}
    for k in (1, 10):
        h = RVEHost(0)
        h.cmd_load((RVEOptions(update="incremental", checkpoint_every=k),
                    [Assignment(0, str(dense300.path), "dense300")]))
        for _ in range(3):
            h.cmd_trial(({0: g}, 0.002))
            h.cmd_trial(({0: g2}, 0.002))
            h.cmd_commit(set())
        h.cmd_trial(({0: g}, 0.002))
        cut = h.cmd_trial(({0: 0.5 * g}, 0.001))[0]   # shrunk: back to the start of the step
        out[k] = (cut.stress, cut.dem_steps, h.restores)
        h.cmd_close(None)
    assert out[1][2] == out[10][2] == 1
    np.testing.assert_allclose(out[10][0], out[1][0], rtol=0, atol=1e-9 * np.abs(out[1][0]).max())
    assert out[10][1] > out[1][1]          # the replayed steps are counted as DEM work
