"""Load-step schedules ([loading] steps, first_step, growth, strain_targets): uniform, graded
and listed steps, their validation before any DEM runs, and a graded linear-elastic run
(no DEM: seconds) killed twice and resumed that ends with the uninterrupted run's results."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from coupled.fem import axial_loading, load_schedule
from coupled.scene import SceneError, bounds, check_value, load_scene, validate_scene
from scenes import le_scene
from test_coupled_run import results

ROOT = Path(__file__).resolve().parents[1]
EXE = str(Path(sys.executable).with_name("femxdem"))


# --------------------------------------------------------------------------- the schedule

def test_uniform_steps_are_the_old_equal_increments_bit_for_bit():
    for a, h, n in [(0.04, 0.1, 20), (0.006, 0.1, 3), (0.1, 0.05, 50), (-0.03, 0.2, 12)]:
        assert load_schedule(a, n) == [abs(a) / n] * n
        # what axial_loading gave before graded steps existed: -a·h/n, n times
        assert [i.top_uz for i in axial_loading(h, a, n, pressure=1e5)] == [-a * h / n] * n


def test_graded_steps_start_small_grow_geometrically_and_end_at_the_strain():
    a, n, first, growth = 0.04, 20, 2e-4, 2.0
    uniform = a / n
    s = load_schedule(a, n, first_step=first, growth=growth)
    assert s[:4] == pytest.approx([2e-4, 4e-4, 8e-4, 1.6e-3], rel=1e-15)   # 3.2e-3 > uniform
    # the strain left, 3.7 %, in ceil(3.7 / 0.2) = 19 equal steps no larger than the uniform
    assert len(s) == 4 + 19 and s[4:] == [(a - sum(s[:4])) / 19] * 19
    assert max(s) <= uniform and all(x > 0 for x in s)
    assert all(y >= x for x, y in zip(s[:5], s[1:5]))              # growing, then constant
    assert math.fsum(s) == pytest.approx(a, rel=1e-14)
    assert np.all(np.diff(np.cumsum(s)) > 0)


@pytest.mark.parametrize("a,n,first,growth", [
    (0.04, 20, 2e-4, 1.8), (0.01, 5, 1e-4, 3.0), (0.1, 50, 1e-5, 1.1), (0.02, 1, 1e-3, 1.5),
    (0.003, 3, 9.99e-4, 2.0)])
def test_graded_steps_are_capped_at_the_uniform_step(a, n, first, growth):
    s = load_schedule(a, n, first_step=first, growth=growth)
    uniform = a / n
    assert s[0] == first and max(s) <= uniform * (1 + 1e-9)
    graded = [first * growth ** k for k in range(100) if first * growth ** k < uniform]
    graded = [g for k, g in enumerate(graded) if sum(graded[:k + 1]) < a]
    assert s[:len(graded)] == pytest.approx(graded, rel=1e-12)
    tail = s[len(graded):]
    rest = a - sum(graded)
    # the rest in ceil(rest / uniform) equal steps (each <= uniform; when the rest is just
    # above a whole number of uniform steps they are smaller than the last graded one)
    assert len(tail) == math.ceil(rest / uniform - 1e-9) and len(set(tail)) == 1
    assert tail[0] == pytest.approx(rest / len(tail), rel=1e-12)
    assert math.fsum(s) == pytest.approx(a, rel=1e-13)
    assert n <= len(s) <= n + len(graded)     # only the graded steps are more


def test_listed_steps_are_the_differences_of_the_targets():
    s = load_schedule(0.01, 99, targets=[0.001, 0.003, 0.006, 0.01])
    assert s == pytest.approx([0.001, 0.002, 0.003, 0.004], rel=1e-12)
    incs = axial_loading(0.1, -0.01, 99, pressure=1e5, targets=[0.001, 0.003, 0.006, 0.01])
    assert [i.top_uz for i in incs] == pytest.approx([1e-4, 2e-4, 3e-4, 4e-4], rel=1e-12)  # CTE


def test_axial_loading_follows_the_schedule_in_both_directions():
    for sign in (1.0, -1.0):
        incs = axial_loading(0.1, sign * 0.04, 20, pressure=7.0, first_step=2e-4, growth=2.0)
        s = load_schedule(0.04, 20, first_step=2e-4, growth=2.0)
        assert len(incs) == len(s) and all(i.pressure == 7.0 for i in incs)
        assert [-i.top_uz / 0.1 for i in incs] == pytest.approx([sign * x for x in s], rel=1e-12)


# --------------------------------------------------------------------------- the scene

def test_the_scene_gives_the_schedule_its_length_and_strains():
    sc = validate_scene({"loading": {"axial_strain": 0.04, "steps": 20, "first_step": 2e-4}})
    assert sc.load_schedule == load_schedule(0.04, 20, first_step=2e-4, growth=2.0)
    assert sc.load_steps == 23 and sc.loading.steps == 20
    assert sc.load_strains[-1] == 0.04 and sc.load_strains[:4] == pytest.approx(
        [2e-4, 6e-4, 1.4e-3, 3e-3], rel=1e-14)
    assert validate_scene({}).load_steps == 50
    listed = validate_scene({"loading": {"axial_strain": 0.01,
                                         "strain_targets": [0.002, 0.005, 0.01 * (1 + 1e-13)]}})
    assert listed.load_steps == 3 and listed.load_strains[-1] == 0.01


def test_the_default_scene_has_four_points_below_the_peak():
    sc = load_scene(ROOT / "studies" / "scenes" / "default.toml")
    strains = sc.load_strains
    assert sum(e <= 0.0035 for e in strains) >= 4       # the peak is at ~0.4 %
    assert strains[-1] == sc.loading.axial_strain == 0.04
    assert sc.load_steps <= sc.loading.steps + 4        # few steps added
    assert max(sc.load_schedule) <= sc.loading.axial_strain / sc.loading.steps


def test_the_first_steps_of_a_graded_scene_are_its_own():
    base = load_scene(ROOT / "studies" / "scenes" / "default.toml")
    first = load_scene(ROOT / "studies" / "scenes" / "default.toml", base.first_steps_loading(6))
    assert first.load_steps == 6
    assert first.load_schedule == pytest.approx(base.load_schedule[:6], rel=1e-12)
    uniform = validate_scene({"loading": {"axial_strain": 0.04, "steps": 20}})
    assert uniform.first_steps_loading(5) == {"loading.steps": 5, "loading.axial_strain": 0.01}


@pytest.mark.parametrize("loading,words", [
    ({"growth": 1.0, "first_step": 1e-4}, r"\[loading\]\.growth must be > 1\.0, got 1\.0$"),
    ({"growth": 0.5}, r"\[loading\]\.growth must be > 1\.0, got 0\.5$"),
    ({"first_step": -1e-4}, r"\[loading\]\.first_step must be >= 0\.0, got -0\.0001$"),
    ({"axial_strain": 0.04, "steps": 20, "first_step": 0.002},
     r"\[loading\]\.first_step must be < loading\.axial_strain / loading\.steps \(the "
     r"uniform step, 0\.002\), got 0\.002$"),
    ({"axial_strain": 0.04, "steps": 20, "first_step": 0.003}, r"\[loading\]\.first_step must be <"),
    ({"first_step": 1e-300, "growth": 1.000001},
     r"\[loading\]\.first_step with loading\.growth = 1\.000001 gives \d+ graded steps .*more "
     r"than 100000 load steps"),
    ({"axial_strain": 0.01, "strain_targets": [0.002, 0.002, 0.01]},
     r"\[loading\]\.strain_targets must be strictly increasing, got 0\.002 then 0\.002$"),
    ({"axial_strain": 0.01, "strain_targets": [0.005, 0.003, 0.01]},
     r"\[loading\]\.strain_targets must be strictly increasing, got 0\.005 then 0\.003$"),
    ({"axial_strain": 0.01, "strain_targets": [-0.001, 0.01]},
     r"\[loading\]\.strain_targets must be > 0, got -0\.001$"),
    ({"axial_strain": 0.01, "strain_targets": [0, 0.01]},
     r"\[loading\]\.strain_targets must be > 0, got 0$"),
    ({"axial_strain": 0.01, "strain_targets": [0.005, 0.6]},
     r"\[loading\]\.strain_targets must be <= 0\.5, got 0\.6$"),
    ({"axial_strain": 0.01, "strain_targets": [0.005, 0.009]},
     r"\[loading\]\.strain_targets must end at loading\.axial_strain \(0\.01\), got 0\.009 last$"),
    ({"axial_strain": 0.01, "strain_targets": [0.005, 0.01 * (1 + 1e-11)]},
     r"\[loading\]\.strain_targets must end at loading\.axial_strain"),
    ({"axial_strain": 0.01, "strain_targets": [0.005, 0.01], "first_step": 1e-4},
     r"\[loading\]\.strain_targets cannot be combined with loading\.first_step \(got "
     r"first_step = 0\.0001\)"),
    ({"strain_targets": "0.01"}, r"\[loading\]\.strain_targets must be a list"),
])
def test_bad_schedules_are_refused_naming_the_key(loading, words):
    with pytest.raises(SceneError, match=r"^scene: " + words):
        validate_scene({"loading": loading})


def test_growth_bound_comes_from_the_table():
    assert bounds("loading", "growth") == (1.0, None)      # above 1: 1 itself is refused
    assert check_value("loading", "growth", 3) == 3.0
    with pytest.raises(SceneError, match=r"^scene: \[loading\]\.growth must be > 1\.0, got 1$"):
        check_value("loading", "growth", 1)


# --------------------------------------------------------------------------- a graded run

LE_SCENE = le_scene("graded", 5, loading={"first_step": 0.0001, "growth": 2.0},
                    solver={"substeps": 1},   # a row per load step (the steps are the subject)
                    outputs={"every": 2, "checkpoint_every": 2, "vtk": False,
                             "figures": False})
# 0.01, 0.02, 0.04, 0.08, 0.16 % (below the uniform 0.2 %), then 0.69 % left in 4 steps

# run_scene in a process that SIGKILLs itself as it prints the progress line of a step
# (exactly there, every time: no race with a kill from outside)
KILL_AT = """
import os, signal, sys
from coupled.run import run_scene
from coupled.scene import load_scene
def log(m):
    print(m, flush=True)
    if m.startswith("step ") and int(m.split()[1].split("/")[0]) == int(sys.argv[3]):
        os.kill(os.getpid(), signal.SIGKILL)
run_scene(load_scene(sys.argv[1]), sys.argv[2], log=log, resume=sys.argv[4] == "resume")
"""
def _run(*args, cwd):
    r = subprocess.run([*map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=300)
    return r


def test_a_graded_run_killed_and_resumed_equals_the_uninterrupted_one(tmp_path):
    scene = tmp_path / "graded.toml"
    scene.write_text(LE_SCENE)
    sc = load_scene(scene)
    assert sc.load_steps == 9 and sc.load_schedule[:5] == pytest.approx(
        [1e-4, 2e-4, 4e-4, 8e-4, 1.6e-3], rel=1e-14)
    full = _run(EXE, "run", scene, "--out", tmp_path / "full", cwd=tmp_path)
    assert full.returncode == 0, full.stdout[-2000:] + full.stderr[-2000:]
    assert "step    9/9" in full.stdout and "step   10" not in full.stdout
    # killed in the graded steps (at step 3: checkpoint of step 2), resumed and killed in
    # the uniform ones (at step 7: checkpoint of step 6), resumed to the end
    killed = tmp_path / "killed"
    for step, mode in ((3, "new"), (7, "resume")):
        r = _run(sys.executable, "-c", KILL_AT, scene, killed, step, mode, cwd=ROOT)
        assert r.returncode == -9, r.stdout[-2000:] + r.stderr[-2000:]
        assert r.stdout.splitlines()[-1].startswith(f"step {step:4d}/9"), r.stdout
    r = _run(EXE, "run", scene, "--out", killed, "--resume", cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "resumed from" in r.stdout and "at step 6" in r.stdout
    a, b = results(tmp_path / "full"), results(killed)
    xr.testing.assert_identical(a, b)
    # step k of results.nc is the k-th step of the schedule, at its strain
    assert a["step"].values.tolist() == list(range(10))
    assert a["axial_strain"].values[0] == 0.0
    np.testing.assert_allclose(a["axial_strain"].values[1:], sc.load_strains, rtol=1e-12)
    summary = json.loads((killed / "summary.json").read_text())
    assert summary["steps"] == 9 and summary["completed"]
