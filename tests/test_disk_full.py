"""A full disk, met by each writer of a run: the one line a user reads names the file or
folder being written, whichever writer met it (issue 20).

Each case makes a small tmpfs, lets the writer's folder come into being while there is room,
fills the disk to the last page with a filler file, and then calls the real writer. Which
writer meets the full disk is thereby fixed by the test, not by library versions or output
sizes (the end-to-end case in test_cli_errors.py fills the disk in a whole `femxdem run`,
where any writer may meet it first). No YADE: the run is a linear-elastic one.
"""
from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from scenes import le_scene
from tmpfs import small_disk
from studies.cli import explain

LE_SCENE = le_scene("le-disk", 3)


@pytest.fixture
def disk(tmp_path):
    """A 1 MB tmpfs (root only: skipped elsewhere), unmounted after the test."""
    with small_disk(tmp_path / "disk", "1m") as d:
        yield d


def fill(disk: Path) -> None:
    """Write a filler until the disk takes no byte more."""
    with open(disk / "filler", "wb", buffering=0) as f:
        for size in (1 << 16, 1 << 12, 1):
            try:
                while True:
                    f.write(b"\0" * size)
            except OSError as exc:
                assert exc.errno == errno.ENOSPC, exc
    assert os.statvfs(disk).f_bavail == 0


def message_of(call, where) -> str:
    """explain()'s line for the error the writer raises on the full disk."""
    with pytest.raises(Exception) as info:
        call()
    text, code = explain(info.value, where)
    assert code == 1, text
    return text


@pytest.fixture
def le_run(disk):
    """A linear-elastic Run whose folder is on the small disk, with its first outputs."""
    from coupled.run import Run
    from coupled.scene import load_scene
    scene_file = disk.parent / "le.toml"
    scene_file.write_text(LE_SCENE)
    run = Run(load_scene(scene_file), disk / "run", log=lambda *a: None)
    run.outputs.initial(run.solver, run.model)
    return run


@pytest.mark.parametrize("writer, named", [
    ("checkpoint", "checkpoint.tmp"),
    ("results", "results.nc.tmp"),
    ("vtk", "vtk/step_00001.vtu"),
    ("figure", "curve.png"),
])
def test_each_run_writer_names_what_it_was_writing(le_run, disk, writer, named):
    from coupled.figures import figure, save_figure
    run = le_run
    calls = {
        "checkpoint": run._checkpoint,
        "results": run.outputs.write_results,
        "vtk": lambda: run.outputs._write_vtk(1, {}, run.solver),
        "figure": lambda: save_figure(figure()[0], run.out / "curve.png"),
    }
    fill(disk)
    text = message_of(calls[writer], run.out)
    assert text.startswith(f"disk full while writing {run.out / named}"), text
    assert "--resume" in text


def test_the_hdf5_solve_log_names_its_file(disk):
    """The writer of rve_log.h5 (and of datasets): its commit goes through a journal
    (os.write, no file name) inside HDF5 (its own message)."""
    from data_schema import RecordWriter
    from test_schema import solve_rows
    path = disk / "rve_log.h5"
    w = RecordWriter(path, "rve_solve", mode="w")
    w.append(solve_rows(400))
    fill(disk)
    text = message_of(w.commit, disk)
    assert text.startswith(f"disk full while writing {path}"), text


def test_the_run_record_names_its_file(disk, tmp_path):
    """A run folder on a disk already full: the first thing written, the scene record."""
    from coupled.run_folder import RunFolder
    from coupled.scene import load_scene
    (tmp_path / "le.toml").write_text(LE_SCENE)
    scene = load_scene(tmp_path / "le.toml")
    (disk / "run").mkdir()
    fill(disk)
    text = message_of(lambda: RunFolder.prepare(disk / "run", scene), disk / "run")
    assert str(disk / "run") in text and "disk full" in text, text


def test_an_unnamed_error_falls_back_to_the_folder(tmp_path):
    """An OSError that names nothing (e.g. from a worker) names the run folder, never 'a file'."""
    exc = OSError(errno.ENOSPC, "No space left on device")
    assert explain(exc, tmp_path / "run")[0].startswith(
        f"disk full while writing {tmp_path / 'run'}")
    other = OSError(errno.EIO, "Input/output error")
    assert explain(other, tmp_path / "run")[0] == f"{tmp_path / 'run'}: Input/output error"
    assert "a file" not in explain(exc)[0]
