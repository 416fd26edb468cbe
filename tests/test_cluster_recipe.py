"""The cluster recipe (docs/cluster.md) runs: the batch script's mpirun line, taken from the
script itself, with 3 local ranks on a tiny scene, and the whole script killed mid-run and
started again (it resumes from the checkpoint); both end with the local backend's numbers."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from test_coupled_run import assert_same_numbers, femxdem, results, scene

pytestmark = [pytest.mark.requires_mpi, pytest.mark.requires_yade]

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "docs" / "cluster" / "femxdem.slurm"
LOCAL = ["--allow-run-as-root", "--oversubscribe"]   # this machine: root, 2 cores, 3 ranks


def mpirun_line() -> str:
    """The one line of the batch script that starts mpirun."""
    lines = [ln.strip() for ln in SCRIPT.read_text().splitlines()
             if ln.strip().startswith("mpirun ")]
    assert len(lines) == 1, lines
    return lines[0]


def env(run: Path, scene_file: Path, **extra) -> dict:
    e = dict(os.environ, WORK=str(ROOT), SCENE=str(scene_file), RUN=str(run), RANKS="3",
             MPI_OPTIONS=" ".join(LOCAL), PYTHONUNBUFFERED="1",
             PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}", **extra)
    e.pop("SLURM_JOB_ID", None)      # no follow-up job here
    return e


@pytest.fixture(scope="module")
def reference(tmp_path_factory, packing_cache):
    """The tiny scene (6 steps, checkpoints every 2) on 2 local worker processes."""
    d = tmp_path_factory.mktemp("local")
    femxdem("run", scene(d, steps=6), "--out", d / "run")
    return d / "run"


def test_the_scripts_mpirun_line_runs_with_three_ranks(reference, tmp_path):
    line = mpirun_line()
    assert '-n "$RANKS"' in line and "femxdem run" in line and '--out "$RUN"' in line
    sc = scene(tmp_path, steps=6, backend="mpi")
    run = tmp_path / "run"
    r = subprocess.run(["bash", "-c", f"set -euo pipefail; status=0; {line}; exit $status"],
                       env=env(run, sc, SCENE_FILE=str(sc), AGAIN=""), capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "on 2 mpi worker(s)" in r.stdout
    assert_same_numbers(results(run), results(reference))


def _kill_session(sid: int) -> None:
    """SIGKILL every process of the session the script was started in (bash, mpirun, the
    ranks and their snapshot processes), as a time limit does."""
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if os.getsid(int(p.name)) == sid:
                    os.kill(int(p.name), signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


def test_the_script_killed_and_started_again_resumes(reference, tmp_path):
    sc = scene(tmp_path, steps=6, backend="mpi")
    run = tmp_path / "run"
    p = subprocess.Popen(["bash", str(SCRIPT)], env=env(run, sc), stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, start_new_session=True)
    seen = []
    for line in p.stdout:
        seen.append(line)
        if line.startswith("step    3/6"):
            _kill_session(p.pid)
            break
    p.wait(timeout=60)
    assert p.returncode == -signal.SIGKILL, "".join(seen)
    assert (run / "checkpoint" / "state.npz").exists() and not (run / "summary.json").exists()
    again = subprocess.run(["bash", str(SCRIPT)], env=env(run, sc), capture_output=True,
                           text=True, timeout=300)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "all 6 load steps done" in again.stdout
    assert_same_numbers(results(run), results(reference))
    # a third start finds the run completed and does nothing
    third = subprocess.run(["bash", str(SCRIPT)], env=env(run, sc), capture_output=True,
                           text=True, timeout=60)
    assert third.returncode == 0 and "completed" in third.stdout
