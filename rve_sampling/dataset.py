"""Batch dataset generation: strain paths on RVEs in parallel, written as ``rve_solve`` records.

``femxdem dataset SPEC.toml --out DATA.h5``. Every path runs on its own RVE (a fresh copy of
the [rve] packing) held in the worker pool; one round applies every path's next increment
and commits it, so a dataset is the coupled log's format with ``path_id`` set and
``gauss_point = -1``: coupled runs' ``rve_log.h5`` files are training data too.
Resumable: every ``checkpoint_every`` increments the RVE states go to ``DATA.h5.ckpt/``; a
generation started again on the same output continues there and ends with the same file
content as an uninterrupted one. Deterministic per seed, whatever the number of workers.
"""
from __future__ import annotations

import json
import os
import shutil
import time
import tomllib
from pathlib import Path

import numpy as np

from data_schema import n_rows, read_attrs

from coupled.errors import UserError
from coupled.log_hook import SolveLog
from coupled.observers import CommitEvent, TrialEvent
from coupled.pool import Assignment, RVEOptions, RVEPool, make_backend, state_file
from coupled.run_folder import check_new_output, check_writable, table_differences
from coupled.scene import (DIAGNOSTIC_FIELDS, SECTIONS as SCENE_SECTIONS, Key, SceneError,
                           validate_table)

from .packing import prepare_packing, spec_from_section
from .paths import PATH_KINDS, strain_path

DATASET_SECTIONS = {
    "dataset": [
        Key("name", "str", "dataset", "run_id of the records"),
        Key("seed", "int", 1, "seed of the paths", lo=0),
        Key("paths", "int", 10, "number of strain paths (one RVE each)", lo=1, hi=100000),
        Key("increments", "int", 20, "increments per path", lo=1, hi=100000),
        Key("kinds", "strs", list(PATH_KINDS), "path kinds, taken in turn", choices=PATH_KINDS),
        Key("increment_min", "float", 5e-4, "smallest max|∇Δu| of an increment", positive=True),
        Key("increment_max", "float", 3e-3, "largest max|∇Δu| of an increment", positive=True,
            hi=0.05),
        Key("rotation", "float", 0.3, "random walks: size of the rotation (skew) part "
            "relative to the symmetric part", lo=0.0, hi=10.0),
        Key("checkpoint_every", "int", 5, "increments between resume checkpoints (0: never)",
            lo=0),
        Key("fan", "int", 0, "trial increments solved around each path increment from the "
            "same committed state before it (restored between them): the secant pairs the "
            "warm start's learned Newton matrix trains on (femxdem train); 0: none",
            lo=0, hi=20),
        Key("fan_rel", "float", 0.05, "size of a fan trial's perturbation, relative to the "
            "increment's |∇Δu| (Newton corrections on the benchmark scene: 1-10 %)",
            positive=True, hi=1.0),
        Key("diagnostics", "strs", ["void_ratio", "fabric"], "diagnostics stored per record",
            choices=DIAGNOSTIC_FIELDS),
    ],
    "rve": SCENE_SECTIONS["rve"],
    "parallel": SCENE_SECTIONS["parallel"],
}


class _Spec:
    def __init__(self, data):
        self.data = data

    def __getattr__(self, sec):
        from coupled.scene import Section
        return Section(sec, self.data[sec])


def load_spec(path) -> _Spec:
    text = Path(path).read_text()
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"dataset: {path} is not valid TOML: {exc}") from None
    data = validate_table(raw, DATASET_SECTIONS, what="dataset")
    d = data["dataset"]
    if d["increment_min"] > d["increment_max"]:
        raise SceneError("dataset: [dataset].increment_min must be <= [dataset].increment_max")
    if not d["kinds"]:
        raise SceneError(f"dataset: [dataset].kinds must name at least one of {list(PATH_KINDS)}")
    return _Spec(data)


def all_paths(spec) -> np.ndarray:
    """(paths, increments, 3, 3): every path's increments (deterministic per seed)."""
    d = spec.dataset
    return np.array([strain_path(d.kinds[i % len(d.kinds)], d.increments, seed=d.seed,
                                 path_id=i, increment_min=d.increment_min,
                                 increment_max=d.increment_max, rotation=d.rotation)
                     for i in range(d.paths)])


RESUME_MAY_DIFFER = ("parallel.backend", "parallel.workers")
"""A generation continues with any workers: the records are the same (tested)."""


def prepare_output(spec, out, overwrite: bool = False) -> None:
    """Check that ``out`` may receive the generation of ``spec``, before any DEM work: new;
    or an interrupted generation of the same spec (continued from its checkpoint, or
    started again without one); or, with ``overwrite``, any dataset (removed here with its
    checkpoint). Refused always over another kind of file (a coupled run's rve_log.h5, a
    netCDF file, anything else)."""
    out = Path(out)
    if out.exists() and not overwrite:
        differ = table_differences(_stored_spec(out), spec.data, RESUME_MAY_DIFFER, "in the file")
        if differ:
            raise UserError(f"--out {out} is a dataset of another spec: {'; '.join(differ)}",
                            "replace it with --overwrite or choose another --out")
        if n_rows(out) >= spec.dataset.paths * spec.dataset.increments:
            raise UserError(f"--out {out} is a complete dataset of this spec already",
                            "generate it again with --overwrite or choose another --out")
        check_writable(out.parent)
        return
    if out.exists():
        _stored_spec(out)   # never replace another kind of file
    check_new_output(out, overwrite, "a dataset")
    for p in (out, Path(str(out) + ".journal")):
        p.unlink(missing_ok=True)
    shutil.rmtree(Path(str(out) + ".ckpt"), ignore_errors=True)


def _stored_spec(out: Path) -> dict:
    """The spec a dataset file was generated from; UserError if it is no dataset."""
    if out.is_dir():
        raise UserError(f"--out {out} is a folder, not a dataset file", "give an HDF5 file path")
    try:
        attrs = read_attrs(out)
    except (OSError, ValueError):
        attrs = {}
    if attrs.get("kind") != "rve_solve" or "dataset_spec" not in attrs:
        kind = attrs.get("kind")
        what = ("a coupled run's solve log" if kind == "rve_solve" else
                f"a {kind} file" if kind else "not an HDF5 file of femxdem records")
        raise UserError(f"--out {out} is not a dataset ({what}); it would be replaced",
                        "choose another --out")
    return json.loads(attrs["dataset_spec"])


def generate(spec, out: Path, log=print) -> dict:
    """Run (or continue) the generation of ``spec`` into ``out``."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ckpt = Path(str(out) + ".ckpt")
    d = spec.dataset
    increments = all_paths(spec)
    state = json.loads((ckpt / "state.json").read_text()) if (ckpt / "state.json").exists() else None
    if state is None:
        out.unlink(missing_ok=True)
        Path(str(out) + ".journal").unlink(missing_ok=True)
    packing = prepare_packing(spec_from_section(spec.rve, spec.rve.void_ratio, spec.rve.seed),
                              log=log)
    n = d.paths
    start = state["done"] if state else 0
    paths = [str(state_file(ckpt / "rves", i)) for i in range(n)] if state else [str(packing.path)] * n
    options = RVEOptions(steps_per_strain=spec.rve.steps_per_strain,
                         min_steps=spec.rve.min_steps, update="restore",
                         diagnostics=tuple(d.diagnostics))
    backend = make_backend(spec.parallel.backend, spec.parallel.workers)
    pool = RVEPool([Assignment(i, paths[i], packing.id) for i in range(n)], options, backend)
    rows = SolveLog(out, run_id=d.name, rve_ids=[packing.id] * n, diagnostics=d.diagnostics,
                    attrs={"dataset_spec": json.dumps(spec.data)}, path_ids=np.arange(n),
                    truncate_to=state["rows"] if state else None, with_before=True)
    log(f"dataset {d.name}: {n} paths x {d.increments} increments on {backend.n_workers} "
        f"{backend.name} worker(s), from increment {start}")
    t0 = time.perf_counter()
    solves0 = pool.stats().solves
    try:
        for k in range(start, d.increments):
            before = (pool.stress, pool.tangent, pool.diagnostics)
            trials = [*fan_trials(increments[:, k], d.fan, d.fan_rel, d.seed, k),
                      increments[:, k]]
            for i, grad in enumerate(trials):     # the path's own increment last: it commits
                response = pool.trial(grad)
                rows.on_trial(TrialEvent(k, i, grad, response, *before[:2],
                                         np.full((n, 3), np.nan), before[2]))
            pool.commit()
            rows.on_commit(CommitEvent(k, pool.diagnostics))
            done = k + 1
            el = max(time.perf_counter() - t0, 1e-9)
            # every DEM solve (the fan's restored trials too: 1 + fan per path increment),
            # and the path increments (records committed) beside them
            solve_rate = (pool.stats().solves - solves0) / el
            inc_rate = (done - start) * n / el
            log(f"increment {done}/{d.increments}: {rows.rows} records, {solve_rate:.4g} RVE "
                f"solves/s, {inc_rate:.4g} path increments/s ({1 + d.fan} solves each), "
                f"ETA {(d.increments - done) * n / max(inc_rate, 1e-9):.0f} s")
            if d.checkpoint_every and done % d.checkpoint_every == 0 and done < d.increments:
                _checkpoint(pool, ckpt, done, rows.rows)
    finally:
        rows.close()
        pool.close()
    shutil.rmtree(ckpt, ignore_errors=True)
    return {"records": rows.rows, "paths": n, "increments": d.increments,
            "seconds": time.perf_counter() - t0}


def fan_trials(grad: np.ndarray, fan: int, rel: float, seed: int, k: int) -> list[np.ndarray]:
    """``fan`` increments around ``grad`` (n,3,3): each point's increment plus a seeded random
    perturbation of Frobenius size rel·|grad| (the same for any worker count)."""
    out = []
    size = np.linalg.norm(grad, axis=(1, 2))
    for i in range(fan):
        z = np.random.default_rng([seed, 7, k, i]).normal(size=grad.shape)
        z *= (rel * size / np.linalg.norm(z, axis=(1, 2)))[:, None, None]
        out.append(grad + z)
    return out


def _checkpoint(pool, ckpt: Path, done: int, rows: int):
    tmp = Path(str(ckpt) + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    pool.save_states(tmp / "rves")
    (tmp / "state.json").write_text(json.dumps({"done": done, "rows": rows}))
    old = Path(str(ckpt) + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if ckpt.exists():
        os.replace(ckpt, old)
    os.replace(tmp, ckpt)
    shutil.rmtree(old, ignore_errors=True)
    pool.reload_states(ckpt / "rves")  # continue from the files, as a resumed run will
