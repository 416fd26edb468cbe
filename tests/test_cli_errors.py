"""Issue 15, "nothing lost, nothing overwritten, no tracebacks": bad inputs and faults given to
the real ``femxdem`` command, each refused with one line naming the file or key, the exit code
of its kind, no traceback, and every file that was there before byte-identical after.

The prepared folder (copied per test): a linear-elastic run of 3 steps (no DEM), a
linear-elastic run of another mesh, a tiny DEM run with its solve log, scene and spec files,
a junk model file.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pytest

from scenes import Raw, dem_scene, le_scene
from tmpfs import small_disk

EXE = str(Path(sys.executable).with_name("femxdem"))

LE_SCENE = le_scene("le", 3, outputs={"every": 1, "checkpoint_every": 1, "vtk": True,
                                       "figures": Raw("{figures}")})

TINY_DEM_SCENE = dem_scene("tiny-dem", 0.002, 1, outputs={"vtk": False, "figures": False})

DATASET_SPEC = """
[dataset]
paths = 1
increments = 1
[rve]
particles = 60
void_ratio = 0.62
seed = 4
[parallel]
backend = "serial"
"""


def femxdem(*args, cwd, timeout=300, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([EXE, *map(str, args)], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=env)


def snapshot(folder: Path) -> dict[str, str]:
    """sha256 of every file below ``folder`` (and the folders, as "dir")."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        out[rel] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def changed(before: dict, after: dict) -> list[str]:
    return sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))


@pytest.fixture(scope="module")
def prepared(tmp_path_factory, packing_cache) -> Path:
    """The inputs every case starts from (made once; each test works on a copy)."""
    d = tmp_path_factory.mktemp("prepared")
    (d / "le.toml").write_text(LE_SCENE.format(figures="true"))
    (d / "le_fast.toml").write_text(LE_SCENE.format(figures="false"))
    (d / "tiny.toml").write_text(TINY_DEM_SCENE)
    (d / "spec.toml").write_text(DATASET_SPEC)
    (d / "empty.toml").write_text("# nothing here\n")
    (d / "binary.toml").write_bytes(bytes(range(256)))
    (d / "junk.pt").write_bytes(os.urandom(3000))
    (d / "a_file").write_text("not a folder\n")
    for argv in (["le.toml", "--out", "runs/le"],
                 ["le_fast.toml", "--set", "specimen.elements=[2,2,4]", "--set",
                  "loading.steps=1", "--out", "runs/le_big"],
                 ["tiny.toml", "--out", "runs/dem"]):
        r = femxdem("run", *argv, cwd=d)
        assert r.returncode == 0, r.stderr
    (d / "runs" / "le" / "notes.txt").write_text("the user's own notes\n")
    return d


@pytest.fixture
def work(prepared, tmp_path) -> Path:
    w = tmp_path / "w"
    shutil.copytree(prepared, w)
    return w


@dataclass(frozen=True)
class Case:
    id: str
    argv: tuple
    message: str     # a fragment of the error line; {w} is the working folder
    code: int
    needs: Callable[[Path], str | None] = lambda w: None   # a reason to skip, or None


def _immutable(w: Path) -> str | None:
    """Make w/frozen an immutable folder (chattr +i); a reason to skip when impossible."""
    if shutil.which("chattr") is None:
        return "no chattr"
    (w / "frozen").mkdir()
    r = subprocess.run(["chattr", "+i", str(w / "frozen")], capture_output=True, text=True)
    return None if r.returncode == 0 else f"chattr +i not possible here: {r.stderr.strip()}"


def _read_only(w: Path) -> str | None:
    """w/ro with mode 0o500; as root permission bits do not stop writes: skip then."""
    if os.geteuid() == 0:
        return "root ignores permission bits (the immutable case covers a folder root cannot write)"
    (w / "ro").mkdir()
    (w / "ro").chmod(0o500)
    return None


LE = ("run", "le_fast.toml")
CASES = [
    Case("resume-with-another-scene", (*LE, "--set", "loading.test=cte", "--resume",
                                      "--out", "runs/le"),
         "[loading].test: 'ctc' in the run, 'cte' now", 2),
    Case("resume-without-checkpoint", (*LE, "--resume", "--out", "runs/none"),
         "no checkpoint", 2),
    Case("resume-and-overwrite", (*LE, "--resume", "--overwrite", "--out", "runs/le"),
         "not allowed with argument", 2),
    Case("run-onto-an-existing-run", (*LE, "--out", "runs/le"),
         "runs/le holds a run already — continue it with --resume, replace it with --overwrite", 2),
    Case("run-onto-a-folder-of-other-files", (*LE, "--out", "."),
         "is not empty and not a run folder", 2),
    Case("out-under-a-file", (*LE, "--out", "a_file/run"), "a_file is a file, not a folder", 2),
    Case("out-in-an-immutable-folder", (*LE, "--out", "frozen/run"),
         "cannot write in frozen", 2, _immutable),
    Case("out-in-a-read-only-folder", (*LE, "--out", "ro/run"), "cannot write in ro", 2,
         _read_only),
    Case("scene-is-a-directory", ("run", "runs/le", "--out", "runs/x"), "is a directory", 2),
    Case("scene-is-empty", ("run", "empty.toml", "--out", "runs/x"), "empty", 2),
    Case("scene-is-binary", ("run", "binary.toml", "--out", "runs/x"),
         "binary.toml: is not a TOML text file", 2),
    Case("bad-set", (*LE, "--set", "steps=3", "--out", "runs/x"),
         "--set expects section.key=value", 2),
    Case("mpi-without-mpirun", (*LE, "--set", "parallel.backend=mpi", "--out", "runs/x"),
         "run: mpirun -n K", 2),
    Case("too-large-for-memory", ("run", "tiny.toml", "--set", "specimen.elements=[64,64,64]",
                                  "--out", "runs/x"),
         "2,097,152 RVEs", 2),
    Case("missing-model", (*LE, "--surrogate", "nomodel.pt", "--out", "runs/x"),
         "model file nomodel.pt not found", 2),
    Case("corrupt-model", (*LE, "--surrogate", "junk.pt", "--out", "runs/x"),
         "junk.pt: not a femxdem model file", 2),
    Case("compare-different-meshes", ("compare", "runs/le", "runs/le_big", "--out", "cmp"),
         "have different meshes: 16 vs 128 Gauss points", 2),
    Case("compare-missing-folder", ("compare", "runs/le", "runs/nothere", "--out", "cmp"),
         "run folder runs/nothere not found", 2),
    Case("compare-onto-a-run", ("compare", "runs/le", "runs/le", "--out", "runs/dem"),
         "holds files that are not a comparison report", 2),
    Case("report-onto-a-run", ("report", "runs/le", "--out", "runs/dem"),
         "holds files that are not a report", 2),
    Case("validate-a-directory", ("validate", "runs/le"), "is a directory", 2),
    Case("dataset-onto-a-run-log", ("dataset", "spec.toml", "--out", "runs/dem/rve_log.h5"),
         "is not a dataset (a coupled run's solve log)", 2),
    Case("dataset-onto-results", ("dataset", "spec.toml", "--out", "runs/le/results.nc"),
         "is not a dataset", 2),
    Case("train-missing-data", ("train", "nothere.h5", "--out", "m.pt"),
         "data file nothere.h5 not found", 2),
    Case("train-under-a-missing-root-folder",
         ("train", "runs/dem/rve_log.h5", "--out", "/nonexistent-femxdem-test/sub/m.pt"),
         "folder /nonexistent-femxdem-test/sub does not exist — create it first", 2),
    Case("train-zero-epochs", ("train", "runs/dem/rve_log.h5", "--out", "m.pt", "--epochs", "0"),
         "epochs = 0: must be >= 1 (0 epochs is an untrained model)", 2),
    Case("train-onto-a-non-model", ("train", "runs/dem/rve_log.h5", "--out", "runs/le/results.nc"),
         "is not a femxdem model file", 2),
]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_refused_with_one_line_and_nothing_changed(case, work):
    skip = case.needs(work)
    if skip:
        pytest.skip(skip)
    before = snapshot(work)
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("OMPI_", "PMI_", "PMIX_"))}   # not under mpirun
    try:
        r = femxdem(*case.argv, cwd=work, timeout=120, env=env)
    finally:
        if (work / "frozen").exists():
            subprocess.run(["chattr", "-i", str(work / "frozen")])
    after = snapshot(work)
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode == case.code, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("femxdem") and "error:" in last, r.stderr
    assert case.message.format(w=work) in last, r.stderr
    assert "weights_only" not in r.stderr
    assert changed(before, after) == []
    assert not Path("/nonexistent-femxdem-test").exists()


def test_resume_refusal_leaves_scene_toml_and_run_json(work):
    """The run's own record of its scene survives a refused resume byte for byte."""
    record = {n: (work / "runs" / "le" / n).read_bytes() for n in ("scene.toml", "run.json")}
    r = femxdem(*LE, "--set", "loading.steps=5", "--resume", "--out", "runs/le", cwd=work)
    assert r.returncode == 2 and "[loading].steps: 3 in the run, 5 now" in r.stderr
    assert {n: (work / "runs" / "le" / n).read_bytes() for n in record} == record


def test_resume_with_the_run_s_own_scene_file_is_accepted(work):
    r = femxdem("run", "runs/le/scene.toml", "--resume", "--out", "runs/le", cwd=work)
    assert r.returncode == 0, r.stderr


def test_overwrite_replaces_only_what_a_run_writes(work):
    run = work / "runs" / "le"
    old_results = (run / "results.nc").read_bytes()
    r = femxdem(*LE, "--set", "loading.steps=2", "--overwrite", "--out", "runs/le", cwd=work)
    assert r.returncode == 0, r.stderr
    assert (run / "notes.txt").read_text() == "the user's own notes\n"   # not the run's
    assert not (run / "figures").exists()          # the old run's; this one draws none
    assert sorted(p.name for p in (run / "vtk").glob("step_*.vtu")) == \
        ["step_00000.vtu", "step_00001.vtu", "step_00002.vtu"]   # not the old step 3
    assert (run / "results.nc").read_bytes() != old_results
    assert "steps = 2" in (run / "scene.toml").read_text()


def test_resource_estimate_is_printed_before_the_run(work):
    r = femxdem("run", "tiny.toml", "--set", "loading.steps=1", "--out", "runs/t2", cwd=work)
    assert r.returncode == 0, r.stderr
    assert "resources: 8 RVEs (1 elements x 8 Gauss points) of 60 particles" in r.stdout
    assert r.stdout.index("resources:") < r.stdout.index("step    1/1")


def test_force_skips_the_memory_refusal(work):
    """What `--force` hands over (a 2-million-RVE run cannot be started in a test)."""
    from coupled.resources import ResourceError, check_resources
    from coupled.scene import load_scene
    scene = load_scene(work / "tiny.toml", {"specimen.elements": [64, 64, 64]})
    with pytest.raises(ResourceError, match="add --force"):
        check_resources(scene)
    assert check_resources(scene, force=True).rves == 2_097_152


def test_a_second_run_on_a_working_run_folder_is_refused(work):
    p = subprocess.Popen([EXE, "run", "le_fast.toml", "--set", "loading.steps=2000",
                          "--set", "outputs.vtk=false", "--out", "runs/busy"],
                         cwd=work, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in p.stdout:
            if line.startswith("step    1/2000"):
                break
        record = (work / "runs" / "busy" / "run.json").read_bytes()
        r = femxdem(*LE, "--overwrite", "--out", "runs/busy", cwd=work)
        assert (work / "runs" / "busy" / "run.json").read_bytes() == record   # not removed
    finally:
        p.kill()
        p.communicate()
    assert r.returncode == 2 and "runs/busy is in use by another femxdem run" in r.stderr, r.stderr


def test_disk_full_is_one_line_naming_the_file(work):
    """A run whose folder is on a 200 kB tmpfs: ENOSPC (from HDF5, in its own words)."""
    with small_disk(work / "small_disk", "200k") as disk:
        r = femxdem(*LE, "--set", "loading.steps=100", "--out", disk / "run", cwd=work)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert f"disk full while writing {disk / 'run'}" in last and "--resume" in last, r.stderr


def test_ctrl_c_says_where_the_results_are_and_how_to_continue(work):
    p = subprocess.Popen([EXE, "run", "le_fast.toml", "--set", "loading.steps=2000",
                          "--set", "outputs.every=1000", "--set", "outputs.checkpoint_every=5",
                          "--set", "outputs.vtk=false", "--out", "runs/long"],
                         cwd=work, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in p.stdout:
        if line.startswith("step   10/2000"):
            p.send_signal(signal.SIGINT)
            break
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    assert "interrupted at step" in last and "continue with:" in last, err
    assert "--resume" in last and "runs/long" in last, err
    import xarray as xr
    with xr.open_dataset(work / "runs" / "long" / "results.nc", engine="h5netcdf") as ds:
        committed = int(ds["step"].values.max())
    assert committed >= 9   # step 10 was printed; SIGINT may come before its outputs
    assert f"results up to the last committed step ({committed})" in last
