"""Fork restores (coupled/pool/snapshot.py, docs/dem.md "Restores"): every trial round runs in
a copy-on-write child of the snapshot process that holds the committed RVE states, so a
restore is the committed state in memory, bit for bit; runs give the same numbers for any
backend and worker count, within round-off of checkpoint restores (loadTmp deserializes);
a killed worker or snapshot process is recovered."""
from __future__ import annotations

import os
import signal
import subprocess
import time

import numpy as np
import pytest

from coupled.pool.snapshot import fork_available

pytestmark = pytest.mark.skipif(not fork_available(), reason="fork restores need Linux")


def grad(k: float, point: int = 0) -> np.ndarray:
    """A distinct small compression-with-shear increment per (k, point)."""
    g = np.zeros((3, 3))
    g[2, 2] = -1.5e-3 * k
    g[0, 0] = g[1, 1] = 5e-4 * k
    g[0, 2] = 2e-4 * (1 + point) * k
    return g


def _processes() -> dict[int, tuple[int, str]]:
    """pid -> (parent pid, state) of every process."""
    out = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                rest = open(f"/proc/{d}/stat").read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            out[int(d)] = (int(rest[1]), rest[0])
    return out


def snapshot_processes() -> list[int]:
    """The live snapshot and trial processes under this process."""
    procs, found, todo = _processes(), [], [os.getpid()]
    while todo:
        p = todo.pop()
        kids = [c for c, (pp, st) in procs.items() if pp == p and st != "Z"]
        todo += kids
        for c in kids:
            try:
                cmd = open(f"/proc/{c}/cmdline", "rb").read()
            except OSError:
                continue
            if b"coupled.pool.snapshot" in cmd:
                found.append(c)
    return found


def subreaper() -> int:
    """This process's PR_GET_CHILD_SUBREAPER flag."""
    import ctypes
    flag = ctypes.c_int(0)
    ctypes.CDLL(None).prctl(37, ctypes.byref(flag), 0, 0, 0)
    return flag.value


def reference(path, committed: list, trial, diagnostics=()):
    """The solve of ``trial`` from the state the committed increments lead to, all in
    memory in one RVE (no checkpoint, no restore, no fork)."""
    from coupled.dem.rve import RVE
    rve = RVE(path)
    for g in committed:
        rve.solve(g)
    res = rve.solve(trial)
    diag = rve.diagnostics(diagnostics)
    rve.close()
    return res, diag


def test_fork_restores_are_the_committed_state_bit_for_bit(dense100):
    """Three load steps on two RVEs, each step's trials a, b, a (back), c, c (repeated), then
    commit: every trial equals, bit for bit, the solve of its increment from the committed
    state in memory; the commit's diagnostics are those of the last trial's state; at most a
    snapshot and one trial child exist, every replaced snapshot is reaped, and this process
    (the relay) is a subreaper only during commits."""
    from coupled.pool import Assignment, RVEOptions
    from coupled.pool.snapshot import ShardHost
    path = str(dense100.path)
    host = ShardHost(0)
    opts = RVEOptions(restore="fork", diagnostics=("void_ratio", "fabric"))
    host.handle("load", (opts, [Assignment(p, path, "dense100") for p in range(2)]))
    committed = {0: [], 1: []}
    seen = set()
    before = subreaper()
    for step in range(3):
        trials = [1.0, 1.3, 1.0, 0.8, 0.8]
        for k, s in enumerate(trials):
            res = host.handle("trial", ({p: grad(s + step, p) for p in range(2)}, 2e-3))
            for p in range(2):
                want, _ = reference(path, committed[p], grad(s + step, p))
                assert np.array_equal(res[p].stress, want.stress), (step, k, p)
                assert np.array_equal(res[p].tangent, want.tangent), (step, k, p)
                assert res[p].restored == (0 < k < 4) and res[p].repeated == (k == 4)
            alive = snapshot_processes()
            assert len(alive) <= 2, alive        # the snapshot and one trial child
            seen.update(alive)
        diags = host.handle("commit", None)
        assert subreaper() == before
        for p in range(2):
            committed[p].append(grad(trials[-1] + step, p))
            _, d = reference(path, committed[p][:-1], committed[p][-1], opts.diagnostics)
            assert diags[p]["void_ratio"] == d["void_ratio"]
            assert np.array_equal(diags[p]["fabric"], d["fabric"])
    assert host.handle("stats", None)["restores"] == 3 * 3 * 2
    host.handle("close", None)
    assert len(seen) >= 4                        # snapshots and trial children came and went
    assert not [p for p in seen if os.path.exists(f"/proc/{p}")]   # all ended and reaped


def test_points_left_out_of_a_round_keep_their_trial_state(dense100):
    """Trials of some points only (a warm start's guard): a restore of point 0 forks a child
    in which point 1 is solved again to its last trial; what commits is every point's last
    trial, as the reference chain in memory gives it."""
    from coupled.pool import Assignment, RVEOptions
    from coupled.pool.snapshot import ShardHost
    path = str(dense100.path)
    host = ShardHost(0)
    host.handle("load", (RVEOptions(restore="fork"),
                         [Assignment(p, path, "dense100") for p in range(2)]))
    host.handle("trial", ({0: grad(1.0, 0), 1: grad(1.0, 1)}, 2e-3))
    host.handle("trial", ({0: grad(1.2, 0)}, 2e-3))          # point 0 only: a restore
    r = host.handle("trial", ({0: grad(1.2, 0), 1: grad(0.9, 1)}, 2e-3))
    assert r[0].repeated and r[1].restored
    host.handle("commit", None)
    nxt = host.handle("trial", ({0: grad(0.5, 0), 1: grad(0.5, 1)}, 2e-3))
    for p, last in ((0, grad(1.2, 0)), (1, grad(0.9, 1))):
        want, _ = reference(path, [last], grad(0.5, p))
        assert np.array_equal(nxt[p].stress, want.stress), p
    host.handle("commit", None)
    host.handle("close", None)


def test_checkpoint_restores_differ_from_fork_by_round_off_only(dense100):
    """loadTmp deserializes the scene: trials after a restore from a stepped state differ
    from fork's (exact) trials by round-off (measured ~1e-12 of the stress here), the first
    trial of every step and everything before the first in-memory restore not at all."""
    from coupled.pool import Assignment, RVEHost, RVEOptions
    from coupled.pool.snapshot import ShardHost
    path = str(dense100.path)
    out = {}
    for restore, host in (("fork", ShardHost(0)), ("checkpoint", RVEHost(0))):
        host.handle("load", (RVEOptions(restore=restore), [Assignment(0, path, "d")]))
        rows = []
        for step in range(3):
            for s in (1.0, 1.2):
                rows.append(host.handle("trial", ({0: grad(s + step)}, 2e-3))[0].stress)
            host.handle("commit", None)
        host.handle("close", None)
        out[restore] = rows
    diff = [np.abs(a - b).max() / np.abs(a).max() for a, b in zip(out["fork"], out["checkpoint"])]
    assert diff[0] == diff[1] == diff[2] == 0.0   # from the packing file: the same bytes
    assert max(diff) < 1e-9                        # round-off of the deserialized restores


# ---------------------------------------------------------------------------- whole runs

from test_coupled_run import (EXE, assert_same_numbers, femxdem, results, scene,  # noqa: E402
                              worker_pids)


@pytest.fixture(scope="module")
def fork_reference(tmp_path_factory, packing_cache):
    """The small scene of test_coupled_run on 2 local workers, fork restores."""
    d = tmp_path_factory.mktemp("fork")
    femxdem("run", scene(d), "--out", d / "run", "--set", "rve.restore=fork")
    import json
    assert json.loads((d / "run" / "summary.json").read_text())["completed"]
    return d / "run"


@pytest.mark.parametrize("backend,workers,ranks", [
    ("serial", 1, 0), ("local", 1, 0),
    pytest.param("mpi", 0, 3, marks=pytest.mark.requires_mpi)])
def test_fork_runs_give_the_same_numbers_on_any_backend(fork_reference, tmp_path, backend,
                                                        workers, ranks):
    out = tmp_path / "run"
    femxdem("run", scene(tmp_path, backend=backend, workers=workers), "--out", out,
            "--set", "rve.restore=fork", mpi_ranks=ranks)
    assert_same_numbers(results(out), results(fork_reference))


def test_fork_and_checkpoint_runs_agree_to_round_off(fork_reference, tmp_path):
    """The same scene with checkpoint restores: the same Newton path, the numbers within
    round-off (measured 1e-10 relative; loadTmp's deserialized states are not bit-exact)."""
    out = tmp_path / "run"
    femxdem("run", scene(tmp_path), "--out", out, "--set", "rve.restore=checkpoint")
    a, b = results(out), results(fork_reference)
    assert np.array_equal(a["newton_iterations"], b["newton_iterations"])
    for k in ("axial_stress", "gp_stress", "field_stress", "node_displacement"):
        scale = np.nanmax(np.abs(b[k].values))
        np.testing.assert_allclose(a[k].values, b[k].values, rtol=0, atol=1e-7 * scale)


def _children(pid: int) -> list[int]:
    return [c for c, (pp, st) in _processes().items() if pp == pid and st != "Z"]


@pytest.mark.parametrize("victim", ["worker", "snapshot"])
def test_killed_worker_or_snapshot_is_recovered_in_fork_mode(fork_reference, tmp_path, victim):
    """SIGKILL worker 1 (the relay) or its snapshot process mid-run: the worker is restarted,
    replays its journal, and the run ends with the numbers of the uninterrupted run."""
    out = tmp_path / "run"
    p = subprocess.Popen([EXE, "run", str(scene(tmp_path)), "--out", str(out),
                          "--set", "rve.restore=fork"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines, relay = [], None
    for line in p.stdout:
        lines.append(line)
        if line.startswith("RVE pool:"):
            relay = worker_pids(line)[1]
        if line.startswith("step    1/3") and relay:
            targets = [relay] if victim == "worker" else _children(relay)
            assert targets, "no snapshot process under the worker"
            for t in targets:
                os.kill(t, signal.SIGKILL)
            relay = 0
    p.wait(timeout=600)
    text = "".join(lines)
    assert p.returncode == 0, text
    assert "worker 1 died" in text and "replaying" in text, text
    if victim == "snapshot":
        assert "its snapshot process" in text
    assert_same_numbers(results(out), results(fork_reference))



def test_a_killed_master_takes_its_busy_workers_with_it(tmp_path, packing_cache):
    """SIGKILL of the master in the middle of a long RVE round (no atexit, no close): the
    workers, busy with their DEM solves, end too instead of finishing the round as orphans."""
    sc = scene(tmp_path, steps=1)
    p = subprocess.Popen([EXE, "run", sc, "--out", tmp_path / "run", "--set",
                          "rve.steps_per_strain=1e8"], stdout=subprocess.PIPE, text=True)
    try:
        for line in p.stdout:
            if line.startswith("RVE pool"):
                break
        workers = worker_pids(line)
        time.sleep(3)                      # into the first round: 1e6 DEM steps a solve
        assert all(w in _processes() for w in workers)
    finally:
        p.kill()
        p.wait()
    deadline = time.monotonic() + 10
    alive = workers
    while alive and time.monotonic() < deadline:
        procs = _processes()
        alive = [w for w in workers if w in procs and procs[w][1] != "Z"]
        time.sleep(0.1)
    assert not alive, f"orphaned workers {alive} still running"
