"""Batch dataset generation on real RVEs in real worker processes: records in the schema,
deterministic paths, the same content for any worker count and after a killed generation."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from data_schema import read_records, validate
from rve_sampling.paths import PATH_KINDS, strain_path

EXE = str(Path(sys.executable).with_name("femxdem"))
SPEC = """
[dataset]
name = "ds-test"
paths = 5
increments = {increments}
checkpoint_every = 2
diagnostics = ["void_ratio", "fabric"]
[rve]
particles = 60
void_ratio = 0.62
seed = 4
[parallel]
backend = "local"
workers = {workers}
"""


def spec(tmp_path, workers=2, increments=6, name="ds.toml"):
    p = tmp_path / name
    p.write_text(SPEC.format(workers=workers, increments=increments))
    return p


def physics(path):
    r = read_records(path)
    r.pop("seconds")  # wall time is not content
    return r


def test_paths_are_deterministic_and_sized():
    for kind in PATH_KINDS:
        a = strain_path(kind, 12, seed=3, path_id=2, increment_min=5e-4, increment_max=3e-3)
        b = strain_path(kind, 12, seed=3, path_id=2, increment_min=5e-4, increment_max=3e-3)
        assert np.array_equal(a, b) and a.shape == (12, 3, 3)
        m = np.abs(a).max(axis=(1, 2))
        assert np.all(m <= 3e-3 + 1e-15) and np.all(m >= 5e-4 * 0.2)
    cyc = strain_path("cyclic", 12, seed=3, path_id=2, increment_min=1e-3, increment_max=1e-3)
    assert (np.sign(cyc[:, 2, 2]) != np.sign(cyc[0, 2, 2])).any()  # unloading inside
    walk = strain_path("random_walk", 4, seed=3, path_id=2, increment_min=1e-3, increment_max=1e-3)
    assert np.abs(walk - walk.transpose(0, 2, 1)).max() > 0  # rotations included


@pytest.fixture(scope="module")
def reference(tmp_path_factory, packing_cache):
    d = tmp_path_factory.mktemp("ds")
    r = subprocess.run([EXE, "dataset", str(spec(d)), "--out", str(d / "ds.h5")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    return d / "ds.h5"


def test_records_are_valid_and_complete(reference):
    assert validate(reference) == []
    r = read_records(reference)
    assert len(r["step"]) == 5 * 6 and r["committed"].all()
    assert set(r["path_id"]) == set(range(5)) and (r["gauss_point"] == -1).all()
    # each record starts where the previous one of its path ended
    for p in range(5):
        rows = np.flatnonzero(r["path_id"] == p)
        assert np.array_equal(r["stress_before"][rows[1:]], r["stress"][rows[:-1]])
        assert np.array_equal(r["tangent_before"][rows[1:]], r["tangent"][rows[:-1]])
        assert np.array_equal(r["void_ratio_before"][rows[1:]], r["void_ratio"][rows[:-1]])
    assert np.isfinite(r["fabric"]).all()


def test_same_content_for_one_worker(reference, tmp_path):
    r = subprocess.run([EXE, "dataset", str(spec(tmp_path, workers=1)), "--out",
                        str(tmp_path / "ds.h5")], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    a, b = physics(reference), physics(tmp_path / "ds.h5")
    a.pop("worker"), b.pop("worker")
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k


def test_a_trial_fan_gives_secant_pairs_and_leaves_the_paths_unchanged(reference, tmp_path):
    """fan = 2: two restored trials around every increment before the path's own; the
    committed records are those of the dataset without a fan (restore is exact), and the
    secant pairs of femxdem train come out of the file (2 + 1 per path and increment)."""
    p = spec(tmp_path)
    p.write_text(p.read_text().replace("checkpoint_every = 2", "checkpoint_every = 2\nfan = 2"))
    r = subprocess.run([EXE, "dataset", str(p), "--out", str(tmp_path / "fan.h5")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    fan, ref = physics(tmp_path / "fan.h5"), physics(reference)
    assert len(fan["step"]) == 3 * 5 * 6 and fan["committed"].sum() == 5 * 6
    c = fan["committed"]
    for k in ("stress", "tangent", "grad_du", "stress_before", "dem_steps"):
        assert np.array_equal(fan[k][c], ref[k]), k
    assert (fan["iteration"][c] == 2).all() and not np.array_equal(fan["grad_du"][~c][0],
                                                                  fan["grad_du"][c][0])
    from surrogate import load_pairs
    pairs = load_pairs(tmp_path / "fan.h5", min_rel=0.0)
    # trials that lost their mean pressure (these 60-particle RVEs in extension) are dropped
    assert len(pairs) + pairs.counts["dropped_pressure"] == 3 * 5 * 6 and len(pairs) > 60


def test_killed_generation_resumes_to_the_same_content(reference, tmp_path):
    out = tmp_path / "ds.h5"
    p = subprocess.Popen([EXE, "dataset", str(spec(tmp_path)), "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         start_new_session=True)
    for line in p.stdout:
        if line.startswith("increment 3/6"):
            os.killpg(p.pid, signal.SIGKILL)
            break
    p.wait(timeout=60)
    assert p.returncode == -signal.SIGKILL
    assert validate(out) == []  # valid after the kill, with what was committed
    r = subprocess.run([EXE, "dataset", str(spec(tmp_path)), "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "from increment 2" in r.stdout
    a, b = physics(reference), physics(out)
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k


def test_bad_spec_is_refused(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[dataset]\nkinds = ["spiral"]\n')
    r = subprocess.run([EXE, "dataset", str(p), "--out", str(tmp_path / "x.h5")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "[dataset].kinds entries must be among" in r.stderr


def test_progress_counts_every_dem_solve_of_the_fan(tmp_path, packing_cache):
    """The progress line's RVE solves/s counts every DEM solve, the fan's restored trials
    too (1 + fan per path increment, as many as the file's rows), beside the path
    increments/s; its rate times the generation's elapsed time is the solves done."""
    import re
    import time
    paths, increments, fan = 3, 4, 2
    p = tmp_path / "fan.toml"
    p.write_text(SPEC.format(workers=1, increments=increments)
                 .replace("paths = 5", f"paths = {paths}")
                 .replace("checkpoint_every = 2", f"checkpoint_every = 0\nfan = {fan}"))
    out = tmp_path / "fan.h5"
    proc = subprocess.Popen([EXE, "dataset", str(p), "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    seen, t_start, progress = [], None, []   # (seconds since the loop began, line)
    for line in proc.stdout:
        seen.append(line)
        if line.startswith(f"dataset ds-test: {paths} paths"):   # printed as the loop begins
            t_start = time.perf_counter()
        elif line.startswith("increment "):
            progress.append((time.perf_counter() - t_start, line))
    assert proc.wait(timeout=120) == 0, "".join(seen)
    assert len(progress) == increments, "".join(seen)
    pattern = re.compile(r"increment (\d+)/(\d+): (\d+) records, ([\d.e+]+) RVE solves/s, "
                         r"([\d.e+]+) path increments/s \((\d+) solves each\), ETA (\d+) s")
    rows = read_records(out, ["dem_steps", "committed"])
    solves = len(rows["dem_steps"])                 # the file holds every solve, one a row
    assert solves == paths * increments * (1 + fan) and (rows["dem_steps"] > 0).all()
    assert rows["committed"].sum() == paths * increments
    for elapsed, line in progress:
        m = pattern.match(line)
        assert m, line
        done, records = int(m[1]), int(m[3])
        solve_rate, inc_rate, each = float(m[4]), float(m[5]), int(m[6])
        assert each == 1 + fan and records == paths * done * (1 + fan)
        # both rates over the same time: their ratio is the solves per path increment
        assert solve_rate / inc_rate == pytest.approx(1 + fan, rel=2e-3), line
    elapsed, line = progress[-1]
    solve_rate = float(pattern.match(line)[4])
    assert solve_rate * elapsed == pytest.approx(solves, rel=0.3), (line, elapsed)
