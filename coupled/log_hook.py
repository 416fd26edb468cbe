"""The logging layer: every RVE solve of a coupled run becomes one ``rve_solve`` record.

:class:`SolveLog` is an observer of the driver (the Newton solver, the dataset generator):
every trial's DEM solves are buffered with their step and Newton iteration; when a (sub)step
commits, each point's last solve is marked ``committed`` with the diagnostics of the committed
state, and the step's rows are flushed to ``rve_log.h5`` in one crash-safe commit
(data_schema.RecordWriter). A run killed at any moment leaves a file holding every committed
step.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from data_schema import RecordWriter

from .observers import CommitEvent, Observer, TrialEvent
from .scene import DIAGNOSTIC_FIELDS

_SHAPES = {"fabric": (3, 3), "mean_rotation": (3,)}   # the others are scalars


class SolveLog(Observer):
    """Buffers every solve of a (sub)step and commits them with it (see module docstring).

    ``path_ids``: for datasets, the strain path of each RVE (rows get ``gauss_point = -1``);
    ``with_before``: also store the *_before diagnostics of the state each solve started from.
    """

    def __init__(self, path: Path, run_id: str, rve_ids: list[str], diagnostics=(),
                 attrs: dict | None = None, mode: str = "a", truncate_to: int | None = None,
                 path_ids=None, with_before: bool = False):
        self.diagnostics = tuple(d for d in diagnostics if d in DIAGNOSTIC_FIELDS)
        self.before = tuple(d for d in ("void_ratio", "fabric")
                            if with_before and d in self.diagnostics)
        # the committed tangent a solve starts from: a predictor's state variable (schema 1.1)
        self.writer = RecordWriter(
            path, "rve_solve", attrs=attrs or {}, mode=mode,
            diagnostics=("tangent_before", *self.diagnostics, *(f"{d}_before" for d in self.before)))
        if truncate_to is not None:  # resume: rows after the checkpoint will be solved again
            self.writer.truncate(truncate_to)
        self.run_id, self.rve_ids = run_id, np.asarray(rve_ids, dtype=object)
        n = len(self.rve_ids)
        if path_ids is None:
            self.path_ids, self.gauss_ids = np.full(n, -1), np.arange(n)
        else:
            self.path_ids, self.gauss_ids = np.asarray(path_ids), np.full(n, -1)
        self.last_row = {}               # point -> its last solve's row in the buffer
        self.seconds = 0.0

    def on_trial(self, event: TrialEvent) -> None:
        t0 = time.perf_counter()
        res = event.response.solves
        if res:
            self._append(event, res)
        self.seconds += time.perf_counter() - t0

    def _append(self, ev: TrialEvent, res) -> None:
        gp = np.array(sorted(res))      # the points solved by DEM in this round
        n = len(gp)
        first = self.writer.n_rows_pending
        used = (np.zeros(len(self.rve_ids), bool) if ev.response.used_predictor is None
                else np.asarray(ev.response.used_predictor, bool))
        rows = dict(
            run_id=self.run_id, path_id=self.path_ids[gp], step=ev.step,
            iteration=ev.iteration, gauss_point=self.gauss_ids[gp],
            gauss_xyz=ev.gauss_xyz[gp], rve_id=self.rve_ids[gp], grad_du=ev.grad_du[gp],
            stress_before=ev.stress_before[gp], tangent_before=ev.tangent_before[gp],
            stress=np.array([res[i].stress for i in gp]),
            tangent=np.array([res[i].tangent for i in gp]),
            dem_steps=np.array([res[i].dem_steps for i in gp], np.int64),
            seconds=np.array([res[i].seconds for i in gp]),
            worker=np.array([res[i].worker for i in gp], np.int64),
            committed=False, used_predictor=used[gp])
        for d in self.diagnostics:  # known only for the committed state: NaN until then
            rows[d] = np.full((n, *_SHAPES.get(d, ())), np.nan)
        for d in self.before:
            v = ev.state_before.get(d)
            rows[f"{d}_before"] = (np.full((n, *_SHAPES.get(d, ())), np.nan) if v is None
                                   else np.asarray(v)[gp])
        self.writer.append(rows)
        self.last_row.update({int(p): first + k for k, p in enumerate(gp)})

    def on_commit(self, event: CommitEvent) -> None:
        """Each point's last DEM solve is its committed state."""
        t0 = time.perf_counter()
        mask = np.zeros(self.writer.n_rows_pending, bool)
        order = sorted(self.last_row, key=self.last_row.get)  # in row order, as the mask
        mask[[self.last_row[p] for p in order]] = True
        self.writer.set_pending("committed", True, where=mask)
        for d in self.diagnostics:
            self.writer.set_pending(d, np.asarray(event.diagnostics[d])[order], where=mask)
        self.writer.commit()
        self.last_row = {}
        self.seconds += time.perf_counter() - t0

    @property
    def rows(self) -> int:
        return self.writer.n_rows_committed

    def close(self):
        self.writer.close()
