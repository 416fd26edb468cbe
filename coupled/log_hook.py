"""The logging layer: every RVE solve of a coupled run becomes one ``rve_solve`` record.

:class:`SolveLog` is the pool's ``on_round`` callback. Trial rounds are buffered with their
step and Newton iteration; when a (sub)step commits, the rows of its last trial are marked
``committed`` with the diagnostics of the committed state, and the step's rows are flushed
to ``rve_log.h5`` in one crash-safe commit (data_schema.RecordWriter). A run killed at any
moment leaves a file holding every committed step.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from data_schema import RecordWriter

from .scene import DIAGNOSTIC_FIELDS



class SolveLog:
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
        self.step, self.iteration = 0, 0
        self.last_row = {}               # point -> its last solve's row in the buffer
        self.gauss_xyz = None            # (n, 3) start-of-step Gauss point coordinates
        self.stress_before = self.tangent_before = None
        self.state_before = {}           # *_before diagnostics of the committed state
        self.used_predictor = np.zeros(n, bool)  # set by a surrogate-assisted step
        self.seconds = 0.0

    def start_step(self, step: int, gauss_xyz: np.ndarray, stress_before: np.ndarray,
                   tangent_before: np.ndarray, before: dict | None = None):
        """Before the trials of committed (sub)step ``step``; rows of failed attempts of it
        keep ``committed = False`` and are flushed with the step."""
        self.step, self.iteration, self.last_row = step, 0, {}
        self.gauss_xyz, self.stress_before = gauss_xyz, stress_before
        self.tangent_before = tangent_before
        self.state_before = before or {}
        self.used_predictor[:] = False

    def __call__(self, kind, increments, results):
        t0 = time.perf_counter()
        if kind == "trial":
            self._trial(increments, results)
        elif kind == "commit":
            self._commit(results)
        self.seconds += time.perf_counter() - t0

    def _trial(self, g, res):
        gp = np.array(sorted(res))      # the points solved by DEM in this round
        n = len(gp)
        first = self.writer.n_rows_pending
        rows = dict(
            run_id=self.run_id, path_id=self.path_ids[gp], step=self.step,
            iteration=self.iteration, gauss_point=self.gauss_ids[gp],
            gauss_xyz=self.gauss_xyz[gp], rve_id=self.rve_ids[gp], grad_du=g[gp],
            stress_before=self.stress_before[gp], tangent_before=self.tangent_before[gp],
            stress=np.array([res[i][0] for i in gp]), tangent=np.array([res[i][1] for i in gp]),
            dem_steps=np.array([res[i][2] for i in gp], np.int64),
            seconds=np.array([res[i][3] for i in gp]),
            worker=np.array([res[i][5] for i in gp], np.int64),
            committed=False, used_predictor=self.used_predictor[gp])
        for d in self.diagnostics:  # known only for the committed state: NaN until then
            shape = {"fabric": (n, 3, 3), "mean_rotation": (n, 3)}.get(d, (n,))
            rows[d] = np.full(shape, np.nan)
        for d in self.before:
            v = self.state_before.get(d)
            shape = {"fabric": (n, 3, 3)}.get(d, (n,))
            rows[f"{d}_before"] = np.full(shape, np.nan) if v is None else np.asarray(v)[gp]
        self.writer.append(rows)
        self.last_row.update({int(p): first + k for k, p in enumerate(gp)})
        self.iteration += 1

    def _commit(self, diagnostics: dict):
        """Each point's last DEM solve is its committed state."""
        mask = np.zeros(self.writer.n_rows_pending, bool)
        order = sorted(self.last_row, key=self.last_row.get)  # in row order, as the mask
        mask[[self.last_row[p] for p in order]] = True
        self.writer.set_pending("committed", True, where=mask)
        for d in self.diagnostics:
            self.writer.set_pending(d, np.asarray(diagnostics[d])[order], where=mask)
        self.writer.commit()

    @property
    def rows(self) -> int:
        return self.writer.n_rows_committed

    def close(self):
        self.writer.close()
