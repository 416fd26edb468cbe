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

# diagnostics the schema stores for a solve (the pool may compute others for outputs only)
_LOGGED = ("void_ratio", "fabric", "fabric_anisotropy", "mean_rotation",
           "coordination_number", "unbalanced_force")


class SolveLog:
    def __init__(self, path: Path, run_id: str, rve_ids: list[str], diagnostics=(),
                 attrs: dict | None = None, mode: str = "a", truncate_to: int | None = None):
        self.diagnostics = tuple(d for d in diagnostics if d in _LOGGED)
        # the committed tangent a solve starts from: a predictor's state variable (schema 1.1)
        self.writer = RecordWriter(path, "rve_solve",
                                   diagnostics=("tangent_before", *self.diagnostics),
                                   attrs=attrs or {}, mode=mode)
        if truncate_to is not None:  # resume: rows after the checkpoint will be solved again
            self.writer.truncate(truncate_to)
        self.run_id, self.rve_ids = run_id, np.asarray(rve_ids, dtype=object)
        self.step, self.iteration = 0, 0
        self.gauss_xyz = None            # (n, 3) start-of-step Gauss point coordinates
        self.stress_before = None        # (n, 3, 3) committed stress
        self.used_predictor = None       # (n,) bool, set by a surrogate-assisted round
        self.seconds = 0.0

    def start_step(self, step: int, gauss_xyz: np.ndarray, stress_before: np.ndarray,
                   tangent_before: np.ndarray):
        """Before the trials of committed (sub)step ``step``; rows of failed attempts of it
        keep ``committed = False`` and are flushed with the step."""
        self.step, self.iteration = step, 0
        self.gauss_xyz, self.stress_before = gauss_xyz, stress_before
        self.tangent_before = tangent_before

    def __call__(self, kind, increments, results):
        t0 = time.perf_counter()
        if kind == "trial":
            self._trial(increments, results)
        elif kind == "commit":
            self._commit(results)
        self.seconds += time.perf_counter() - t0

    def _trial(self, g, res):
        n = len(g)
        gp = np.arange(n)
        rows = dict(
            run_id=self.run_id, path_id=-1, step=self.step, iteration=self.iteration,
            gauss_point=gp, gauss_xyz=self.gauss_xyz, rve_id=self.rve_ids, grad_du=g,
            stress_before=self.stress_before, tangent_before=self.tangent_before,
            stress=np.array([res[i][0] for i in gp]), tangent=np.array([res[i][1] for i in gp]),
            dem_steps=np.array([res[i][2] for i in gp], np.int64),
            seconds=np.array([res[i][3] for i in gp]),
            worker=np.array([res[i][5] for i in gp], np.int64),
            committed=False,
            used_predictor=False if self.used_predictor is None else self.used_predictor)
        for d in self.diagnostics:  # known only for the committed state: NaN until then
            shape = {"fabric": (n, 3, 3), "mean_rotation": (n, 3)}.get(d, (n,))
            rows[d] = np.full(shape, np.nan)
        self.writer.append(rows)
        self.iteration += 1

    def _commit(self, diagnostics: dict):
        last = self.iteration - 1
        where = {"step": self.step, "iteration": last}
        self.writer.set_pending("committed", True, where=where)
        for d in self.diagnostics:
            self.writer.set_pending(d, diagnostics[d], where=where)
        self.writer.commit()

    @property
    def rows(self) -> int:
        return self.writer.n_rows_committed

    def close(self):
        self.writer.close()
