"""Crash safety: a writer killed with SIGKILL leaves a valid file with every committed row."""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import numpy as np
import pytest

import data_schema as S

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CHILD = textwrap.dedent("""
    import sys
    import numpy as np
    import data_schema as S

    path, seed = sys.argv[1], int(sys.argv[2])
    rng = np.random.default_rng(seed)

    def rows(n, step):
        d = rng.normal(size=(n, 3, 3, 3, 3))
        d = d + d.transpose(0, 2, 1, 3, 4)
        d = d + d.transpose(0, 1, 2, 4, 3)
        d = d + d.transpose(0, 3, 4, 1, 2)
        return dict(run_id="crash", path_id=-1, step=step, iteration=0,
                    gauss_point=np.arange(n), gauss_xyz=rng.normal(size=(n, 3)),
                    rve_id=f"rve{step}", grad_du=rng.normal(size=(n, 3, 3)) * 1e-4,
                    stress_before=-1e5 * np.eye(3), stress=rng.normal(size=(n, 3, 3)),
                    tangent=d, dem_steps=100, seconds=0.01, worker=0, committed=True,
                    used_predictor=False, fabric=np.eye(3) / 3)

    w = S.RecordWriter(path, "rve_solve", diagnostics=("fabric",), mode="a")
    step = w.n_rows_committed
    while True:
        w.append(rows(int(rng.integers(1, 500)), step))
        n = w.commit()
        step += 1
        print(n, flush=True)
""")


def run_and_kill(path, seed, commits_before_kill=3):
    """Start the writer, let it commit a few times, SIGKILL it at a random moment.

    Returns the largest committed row count the child reported."""
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path), str(seed)],
                             stdout=subprocess.PIPE, text=True, cwd=REPO, env=env)
    try:
        committed = 0
        for _ in range(commits_before_kill):
            line = child.stdout.readline()
            assert line, "writer died before committing"
            committed = int(line)
        time.sleep(random.Random(seed).uniform(0.0, 0.4))
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
        for line in child.stdout.read().split():
            committed = max(committed, int(line))
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        child.stdout.close()
    assert child.returncode == -signal.SIGKILL
    return committed


def complete_commits(path):
    """True if the rows are whole commits: each step's gauss points run 0..n-1."""
    rows = S.read_records(path, ["step", "gauss_point"])
    steps, points = rows["step"], rows["gauss_point"]
    if len(steps) and (np.diff(steps) < 0).any():
        return False
    return all((points[steps == s] == np.arange((steps == s).sum())).all()
               for s in np.unique(steps))


@pytest.mark.parametrize("seed", range(6))
def test_sigkill_leaves_valid_file_with_committed_rows(tmp_path, seed):
    path = tmp_path / "rve_log.h5"
    committed = run_and_kill(path, seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "an interrupted commit was found"
        report = S.validation_report(path)
        assert report.valid, report.summary()
        assert report.n_rows >= committed > 0
        assert complete_commits(path)
        # a resumed writer rolls back whatever was interrupted and carries on
        resumed = run_and_kill(path, seed + 100, commits_before_kill=2)
        report2 = S.validation_report(path)
        assert report2.valid, report2.summary()
        assert report2.n_rows >= resumed > report.n_rows
        assert complete_commits(path)
