"""The master side of the pool: :class:`RVEPool`, the DEM constitutive response of all Gauss
points (a :class:`~coupled.constitutive.Material`).

Gauss points are dealt to workers in turn (point g to worker g mod k): the 8 points of an
element, and the elements of a shear band, whose RVEs take the most DEM steps, spread over
all workers (measured, docs/results_projection.md: 99.9 / 99.1 / 94.2 % balance at 12 / 6 / 3
points per worker on the default scene, against 97.9 / 72.7 / 63.6 % for contiguous blocks).
A Newton round sends each
worker only its points' displacement-gradient increments and gets back one
:class:`~coupled.constitutive.TrialResult` per point (and, at commit, the diagnostics asked
for). Rounds go through a :class:`Dispatcher` (timing, the journal a restarted worker
replays). Two transports say where the RVE states live:

* :class:`ResidentTransport` (the design): RVEs stay in their worker between calls;
* :class:`SerializedTransport` (the authors' FEMxDEM scheme): the master keeps every RVE as
  a serialized scene and ships it to a worker and back on every call; the measured baseline.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..constitutive import Material, MaterialStats, Response
from ..dem.increment import solve_steps
from .backends import Backend, WorkerDied
from .host import Assignment, RVEOptions, state_file

TRANSPORTS = ("resident", "serialized")


@dataclass
class Timing:
    """Wall seconds of the pool's rounds, split as the run summary reports them.

    Per round the critical path is the busiest worker: ``dem_wall`` sums its DEM stepping,
    ``worker_wall`` its whole command time (stepping, restores, checkpoints, homogenization,
    diagnostics); what the master waited beyond that is transport (messages, pickling,
    serialized scenes, load imbalance).
    """

    rounds: int = 0
    wall: float = 0.0
    worker_wall: float = 0.0
    dem_wall: float = 0.0
    solves: int = 0
    dem_steps: int = 0
    restores: int = 0

    def add(self, wall: float, replies) -> None:
        self.rounds += 1
        self.wall += wall
        if replies:
            busy, stepping = max((r.busy, r.stepping) for r in replies)
            self.worker_wall += busy
            self.dem_wall += stepping

    def count(self, results) -> None:
        solved = [r for r in results if r is not None and not r.repeated]
        self.solves += len(solved)
        self.dem_steps += sum(int(r.dem_steps) for r in solved)
        self.restores += sum(r.restored for r in solved)


class Dispatcher:
    """Sends one command per shard and merges the replies (by Gauss point); restarts a worker
    that died and brings it back to where it was before repeating its part of the round."""

    def __init__(self, backend: Backend, shards: list[np.ndarray], timing: Timing):
        self.backend, self.shards, self.timing = backend, shards, timing
        self.on_restart = None   # callable(worker): bring a fresh worker back to its state

    def round(self, cmd: str, payloads: list) -> dict:
        t0 = time.perf_counter()
        messages = [(cmd, p) for p in payloads]
        try:
            replies = self.backend.call(messages)
        except WorkerDied as err:
            if self.on_restart is None:
                raise
            replies = self._recover(err, messages)
        self.timing.add(time.perf_counter() - t0, replies)
        merged = {}
        for r in replies:
            merged.update(r.value)
        return merged

    def _recover(self, err: WorkerDied, messages) -> list:
        replies = dict(err.replies)
        for w in err.dead:
            self.backend.restart(w)
            self.on_restart(w)
            replies[w] = self.backend.call([messages[w]], workers=[w])[0]
        return [replies[w] for w in range(len(messages))]


class ResidentTransport:
    """RVEs resident in their workers. Every trial and commit since the RVE states on disk
    (the packings, or the last checkpoint) is journaled: what a restarted worker replays —
    the same operations give the same numbers."""

    name = "resident"

    def __init__(self, dispatch: Dispatcher, assignments: list[Assignment], options: RVEOptions):
        self.dispatch, self.assignments, self.options = dispatch, assignments, options
        self.journal = []
        dispatch.on_restart = self._replay

    def _shard(self, s):
        return [self.assignments[g] for g in s]

    def load(self) -> dict:
        return self.dispatch.round("load", [(self.options, self._shard(s))
                                            for s in self.dispatch.shards])

    def trial(self, increments: dict, scale: float) -> dict:
        # one shard's payload: (its increments, scale)
        payloads = [({int(g): increments[g] for g in s if int(g) in increments}, scale)
                    for s in self.dispatch.shards]
        res = self.dispatch.round("trial", payloads)
        self.journal.append(("trial", payloads))
        return res

    def commit(self, diagnose) -> dict:
        payloads = [diagnose] * len(self.dispatch.shards)
        res = self.dispatch.round("commit", payloads)
        self.journal.append(("commit", payloads))
        return res

    def save(self, folder: Path) -> None:
        self.dispatch.round("save", [str(folder)] * len(self.dispatch.shards))

    def reload(self, folder: Path) -> dict:
        self.assignments = _from_files(self.assignments, folder)
        res = self.dispatch.round("reload", [str(folder)] * len(self.dispatch.shards))
        self.journal = []
        return {g: (r.stress, r.tangent) for g, r in res.items()}

    def _replay(self, w: int) -> None:
        print(f"warning: worker {w} died; restarting it and replaying {len(self.journal)} "
              "rounds", flush=True)
        b = self.dispatch.backend
        b.call([("load", (self.options, self._shard(self.dispatch.shards[w])))], workers=[w])
        for cmd, payloads in self.journal:
            p = payloads[w] if cmd == "trial" else set()  # commit: no diagnostics needed
            b.call([(cmd, p)], workers=[w])


class SerializedTransport:
    """The authors' transport: the master holds every RVE as a serialized scene; a worker
    loads it, solves, and sends the scene back (update = restore by construction)."""

    name = "serialized"

    def __init__(self, dispatch: Dispatcher, assignments: list[Assignment], options: RVEOptions):
        self.dispatch, self.assignments, self.options = dispatch, assignments, options
        self.blobs = {g: None for g in range(len(assignments))}
        self.pending = None
        dispatch.on_restart = lambda w: None   # stateless workers: repeating the round is enough

    def _solve(self, increments: dict, blobs: dict, diagnostics=False) -> dict:
        payloads = [(self.options, [(int(g), blobs[g], self.assignments[g].packing,
                                     increments.get(int(g)), diagnostics) for g in s])
                    for s in self.dispatch.shards]
        return self.dispatch.round("solve_serialized", payloads)

    def load(self) -> dict:
        res = self._solve({}, self.blobs, diagnostics=True)
        self.blobs = {g: r.blob for g, r in res.items()}
        return {g: r.state for g, r in res.items()}

    def trial(self, increments: dict, scale: float) -> dict:
        # every solve starts from the committed scene
        res = self._solve(increments, self.blobs)
        self.pending = {g: r.blob for g, r in res.items()}
        return {g: r.result for g, r in res.items()}

    def commit(self, diagnose) -> dict:
        self.blobs = self.pending
        if not self.options.diagnostics:
            return {}
        res = self._solve({}, self.blobs, diagnostics=True)
        self.blobs = {g: r.blob for g, r in res.items()}
        return {g: r.state.diagnostics for g, r in res.items()}

    def save(self, folder: Path) -> None:
        self.dispatch.round("save_serialized", [
            (self.options, [(int(g), self.blobs[g], self.assignments[g].packing,
                             str(state_file(folder, g))) for g in s])
            for s in self.dispatch.shards])

    def reload(self, folder: Path) -> dict:
        self.assignments = _from_files(self.assignments, folder)
        self.blobs = {g: None for g in self.blobs}
        res = self._solve({}, self.blobs)
        self.blobs = {g: r.blob for g, r in res.items()}
        return {g: (r.state.stress, r.state.tangent) for g, r in res.items()}


def _from_files(assignments, folder) -> list[Assignment]:
    return [Assignment(a.gauss_point, str(state_file(folder, a.gauss_point)), a.rve_id)
            for a in assignments]


class RVEPool(Material):
    """The DEM constitutive response of all Gauss points (a ``Material``)."""

    def __init__(self, assignments: list[Assignment], options: RVEOptions, backend: Backend,
                 transport: str = "resident"):
        if transport not in TRANSPORTS:
            raise ValueError(f"parallel.transport must be one of {list(TRANSPORTS)}, "
                             f"got {transport!r}")
        assignments = sorted(assignments, key=lambda a: a.gauss_point)
        gps = [a.gauss_point for a in assignments]
        if gps != list(range(len(gps))):
            raise ValueError("assignments must cover Gauss points 0..n-1 once each")
        self.options, self.backend = options, backend
        self.timing = Timing()
        n, w = len(gps), backend.n_workers
        self.shards = [np.arange(i, n, w) for i in range(w)]
        dispatch = Dispatcher(backend, self.shards, self.timing)
        kind = ResidentTransport if transport == "resident" else SerializedTransport
        self.transport = kind(dispatch, assignments, options)
        self._last_trial = None
        self._diagnose = None   # Gauss points diagnosed at the next commit (None: all)
        init = self.transport.load()
        self._stress = np.array([init[g].stress for g in range(n)])
        self._tangent = np.array([init[g].tangent for g in range(n)])
        self._diagnostics = _stack([init[g].diagnostics for g in range(n)])

    @property
    def assignments(self) -> list[Assignment]:
        return self.transport.assignments

    @property
    def diagnostics(self) -> dict:
        return self._diagnostics

    # -- constitutive interface
    def trial(self, grad_du: np.ndarray) -> Response:
        """Every point's response to its ∇Δu (coupled.pool.host.trial_action: under update
        = 'restore' every trial is a straight solve from the start of the step)."""
        grad_du = np.asarray(grad_du, float)
        n = self.n_points
        if grad_du.shape != (n, 3, 3):
            raise ValueError(f"grad_du must have shape ({n}, 3, 3), got {grad_du.shape}")
        scale = float(np.abs(grad_du).max())  # a cut step shrinks it: then restore
        res = self.transport.trial({g: grad_du[g] for g in range(n)}, scale)
        self.timing.count(res.values())
        stress, tangent = self._stress.copy(), self._tangent.copy()
        for g, r in res.items():
            stress[g], tangent[g] = r.stress, r.tangent
        self._last_trial = (grad_du, stress, tangent)
        return Response(stress, tangent, solves=res)

    def straight_dem_steps(self, grad_du: np.ndarray) -> int:
        """The DEM steps of one straight solve of every point at its ∇Δu."""
        o = self.options
        return sum(solve_steps(g, o.steps_per_strain, o.min_steps) for g in np.asarray(grad_du))

    def commit(self) -> None:
        if self._last_trial is None:
            raise RuntimeError("commit() without a trial")
        _, self._stress, self._tangent = self._last_trial
        only = None if self._diagnose is None else set(int(g) for g in self._diagnose)
        diags = self.transport.commit(only)
        if self.transport.name == "resident" or diags:
            self._diagnostics = self._merge_diagnostics(diags)
        self._last_trial = None

    def plan_diagnostics(self, points) -> None:
        self._diagnose = points

    def _merge_diagnostics(self, diags: dict) -> dict:
        """Diagnostics of the committed state; points not diagnosed this time get NaN."""
        if not self.options.diagnostics or not diags:
            return {}
        some = next(iter(diags.values()))
        out = {}
        for k, v in some.items():
            if k == "contacts":
                continue
            arr = np.full((self.n_points, *np.shape(v)), np.nan)
            for g, d in diags.items():
                arr[g] = d[k]
            out[k] = arr
        return out

    # -- restart checkpoints
    def save_states(self, folder: Path) -> None:
        """Committed RVE states to files (restart checkpoints)."""
        Path(folder).mkdir(parents=True, exist_ok=True)
        self.transport.save(Path(folder))

    def reload_states(self, folder: Path) -> None:
        """Continue from the state files in ``folder``: the same evolution as a resumed run."""
        res = self.transport.reload(Path(folder))
        self._stress = np.array([res[g][0] for g in range(self.n_points)])
        self._tangent = np.array([res[g][1] for g in range(self.n_points)])

    def stats(self) -> MaterialStats:
        t = self.timing
        return MaterialStats(solves=t.solves, dem_steps=t.dem_steps, rounds=t.rounds,
                             wall=t.wall, worker_wall=t.worker_wall, dem_wall=t.dem_wall,
                             restores=t.restores,
                             workers=self.backend.n_workers)

    def close(self) -> None:
        self.backend.close()


def _stack(per_point: list[dict]) -> dict:
    if not per_point or not per_point[0]:
        return {}
    return {k: np.array([d[k] for d in per_point]) for k in per_point[0] if k != "contacts"}
