"""The worker side of the pool: the RVEs of one shard, resident in one process.

:class:`RVEHost` answers the master's commands (``handle(cmd, payload)``), whatever carries
them (a pipe, MPI, a direct call). Resident commands keep every RVE in this process between
calls; the ``*_serialized`` commands are the authors' transport, where the master holds every
RVE as a serialized scene and a worker only solves what it is sent.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..constitutive import TrialResult


@dataclass(frozen=True)
class RVEOptions:
    """How every RVE of a run is driven (the scene's [rve] keys; bounds: coupled.scene)."""

    steps_per_strain: float = 1.0e5
    min_steps: int = 2
    update: str = "restore"          # restore | incremental
    restore: str = "fork"            # update = restore: fork (snapshot process) | checkpoint
    restore_ratio: float = 0.5       # incremental: restore when |δ| > ratio·max_points |∇Δu|
    checkpoint_every: int = 1        # incremental: commits between in-memory RVE checkpoints
    diagnostics: tuple = ()


@dataclass(frozen=True)
class Assignment:
    gauss_point: int
    packing: str      # path of the packing file the RVE starts from
    rve_id: str


@dataclass(frozen=True)
class RVEState:
    """A point's committed stress (eq. 6), tangent (eq. 9) and diagnostics, after a load."""

    stress: np.ndarray
    tangent: np.ndarray
    diagnostics: dict


@dataclass(frozen=True)
class SerializedSolve:
    """The authors' transport: the scene after the call, and what it answered."""

    blob: bytes
    state: RVEState
    result: TrialResult | None    # None when no increment was applied


def state_file(folder, gauss_point: int) -> Path:
    """Where a run's checkpoint keeps one RVE state (uncompressed: fast to write and read)."""
    return Path(folder) / f"gp{gauss_point:06d}.yade"


def trial_action(prev, g, scale: float, options: RVEOptions) -> str:
    """How a point answers a trial ∇Δu = g (the host and the fork snapshot decide alike):
    'first' (its first trial of the step, from the committed state), 'repeat' (the same
    trial again), 'correct' (the correction from its previous trial's state) or 'restore'
    (back to the start of the step, then g). Corrections answer where rve.update =
    'incremental' and for a correction at most restore_ratio·scale (a cut step restores)."""
    if prev is None:
        return "first"
    if np.array_equal(g, prev):
        return "repeat"
    if options.update == "incremental" and \
            np.abs(g - prev).max() <= options.restore_ratio * scale:
        return "correct"
    return "restore"


def correction(g_new: np.ndarray, g_old: np.ndarray) -> np.ndarray:
    """δ with (I + δ)(I + ∇Δu_old) = I + ∇Δu_new: the increment from the previous trial."""
    eye = np.eye(3)
    return (eye + g_new) @ np.linalg.inv(eye + g_old) - eye


class RVEHost:
    """The RVEs of one shard, resident in this process; answers the pool's commands.

    ``stepping``: seconds this host spent in DEM stepping (solves and replays), read by the
    command wrapper for the round's timing. ``snapshots``: this host lives in the fork scheme
    (coupled/pool/snapshot.py), where the snapshot process is the start-of-step state: no
    in-memory checkpoints (``saveTmp``), and a restore is a fresh fork
    (:meth:`start_from_snapshot`).
    """

    def __init__(self, worker: int = 0, snapshots: bool = False):
        self.worker = worker
        self.snapshots = snapshots
        self.at_start = set()     # fork: points back at the start of the step (their restore)
        self.extra_seconds = {}   # fork: gauss point -> its share of the fork (a restore)
        self.rves = {}        # gauss point -> RVE
        self.applied = {}     # gauss point -> ∇Δu the RVE holds since the start of the step
        self.last = {}        # gauss point -> the last trial's result
        # since the last in-memory checkpoint: the increments of the committed steps (replayed
        # after a restore) and those of the current step; commits since that checkpoint
        self.replay, self.pending, self.since_checkpoint = {}, {}, 0
        self.options = RVEOptions()
        self.restores = 0
        self.stepping = 0.0
        self.scratch = None   # serialized transport: one scene reused for every call

    def handle(self, cmd: str, payload):
        return getattr(self, f"cmd_{cmd}")(payload)

    def _new_rve(self, packing, label):
        from ..dem.rve import RVE
        return RVE(packing, steps_per_strain=self.options.steps_per_strain,
                   min_steps=self.options.min_steps, label=label)

    # -- set-up and state files
    def cmd_load(self, payload) -> dict[int, RVEState]:
        options, assignments = payload
        self.options = options
        out = {}
        for a in assignments:
            rve = self._new_rve(a.packing, f"gp{a.gauss_point}")
            self.rves[a.gauss_point] = rve
            self._checkpoint(a.gauss_point)
            s, t = rve.stress_and_tangent()
            out[a.gauss_point] = RVEState(s, t, rve.diagnostics(options.diagnostics))
        return out

    def _checkpoint(self, gp) -> None:
        if not self.snapshots:    # fork: the snapshot process is the checkpoint
            self.rves[gp].checkpoint()
        self.applied[gp], self.replay[gp], self.pending[gp] = None, [], []

    def _restore(self, gp) -> int:
        """Back to the start of the step: the checkpoint, then the committed increments since
        it (the same operations as the first time); returns the DEM steps replayed."""
        if gp in self.at_start:   # forked from the snapshot: it is at the start of the step
            self.at_start.discard(gp)
            self.restores += 1
            return 0
        if self.snapshots:
            raise RuntimeError(f"gauss point {gp}: a fork restore needs a fresh fork")
        rve = self.rves[gp]
        rve.restore()
        self.restores += 1
        t0 = time.perf_counter()
        steps = sum(rve.apply_increment(d) for d in self.replay[gp])
        if self.replay[gp]:
            self.stepping += time.perf_counter() - t0
        return steps

    def start_from_snapshot(self, applied: dict, fresh: set, seconds: float) -> None:
        """This process was just forked from the snapshot: every RVE is at the start of the
        step. The points of ``fresh`` are restored (their next trial solves anew; the fork,
        ``seconds``, was their restore and is shared among them); the other points of
        ``applied`` (gauss point -> the ∇Δu of its last trial this step) are solved again to
        that trial's state: the same operations from the same state, the same numbers bit for
        bit (DEM stepping this host counts, no DEM solve of a round)."""
        share = seconds / max(1, len(fresh))
        for gp, g in applied.items():
            self.applied[gp] = np.array(g, float)
            self.pending[gp] = [self.applied[gp]]
            if gp in fresh:
                self.at_start.add(gp)
                self.extra_seconds[gp] = share
                continue
            t0 = time.perf_counter()
            res = self.rves[gp].solve(g)
            self.stepping += res.step_seconds
            self.last[gp] = TrialResult(res.stress, res.tangent, res.dem_steps,
                                        time.perf_counter() - t0, res.step_seconds, self.worker)

    def cmd_save(self, folder) -> dict:
        for gp, rve in self.rves.items():
            if self.applied[gp] is not None:
                raise RuntimeError("save() between a trial and its commit")
            rve.save(state_file(folder, gp))
        return {}  # the callers reload from these files next, which checkpoints in memory

    def cmd_reload(self, folder) -> dict[int, RVEState]:
        """Continue every RVE from its state file in ``folder`` (written by save)."""
        out = {}
        for gp, rve in self.rves.items():
            rve.load_file(state_file(folder, gp))
            self._checkpoint(gp)
            out[gp] = RVEState(*rve.stress_and_tangent(), {})
        self.since_checkpoint = 0
        return out

    def cmd_close(self, _) -> dict:
        for rve in self.rves.values():
            rve.close()
        self.rves.clear()
        return {}

    def cmd_stats(self, _) -> dict:
        return {"restores": self.restores, "rves": len(self.rves)}

    # -- Newton rounds
    def cmd_trial(self, payload) -> dict[int, TrialResult]:
        """Solve every point's ∇Δu of the current step.

        The first trial of a step starts from the committed state, which is the RVE's current
        state. Later trials either restart from the start of the step (update = 'restore',
        the authors' scheme: from the in-memory checkpoint, or, in the fork scheme, as the
        fresh fork of the snapshot this process is) or, with update = 'incremental', apply only the correction from
        the previous trial's state (no restore; the committed state then carries the iteration
        path of its step), except after a step cut (the increment shrank: a correction would
        unload the packing), which restores. Incremental runs keep an in-memory checkpoint
        only every ``checkpoint_every`` commits (each costs as much as ~80 DEM steps); a
        restore replays the committed increments since it. :func:`trial_action` decides each
        point's answer.
        """
        increments, scale = payload
        out = {}
        for gp, g in increments.items():
            rve, prev = self.rves[gp], self.applied[gp]
            action = trial_action(prev, g, scale, self.options)
            if action == "repeat":
                last = self.last[gp]             # the same trial again: nothing to do
                out[gp] = TrialResult(last.stress, last.tangent, 0, 0.0, 0.0, self.worker,
                                      repeated=True)
                continue
            replayed, restored = 0, False
            t0 = time.perf_counter() - self.extra_seconds.pop(gp, 0.0)
            if action == "first":
                applied = g
            elif action == "correct":
                applied = correction(g, prev)
            else:
                replayed, restored = self._restore(gp), True
                self.pending[gp] = []
                applied = g
            res = rve.solve(applied)
            self.stepping += res.step_seconds
            self.pending[gp].append(applied)
            self.applied[gp] = g.copy()
            self.last[gp] = out[gp] = TrialResult(
                res.stress, res.tangent, res.dem_steps + replayed, time.perf_counter() - t0,
                res.step_seconds, self.worker, restored=restored)
        return out

    def cmd_commit(self, diagnose) -> dict[int, dict]:
        """The last trials become the committed states; return the diagnostics asked for
        (at every point, or only at the points listed in ``diagnose``)."""
        self.since_checkpoint += 1
        due = self.options.update == "restore" or self.since_checkpoint >= self.options.checkpoint_every
        out = {}
        for gp, rve in self.rves.items():
            if due:
                self._checkpoint(gp)
            else:
                self.replay[gp].extend(self.pending[gp])
                self.applied[gp], self.pending[gp] = None, []
            if diagnose is None or gp in diagnose:
                out[gp] = rve.diagnostics(self.options.diagnostics)
        if due:
            self.since_checkpoint = 0
        return out

    # -- the authors' transport: a serialized scene in, a serialized scene out
    def _scratch(self, packing):
        if self.scratch is None:
            self.scratch = self._new_rve(packing, "scratch")
        return self.scratch

    def cmd_solve_serialized(self, payload) -> dict[int, SerializedSolve]:
        """items: (gauss point, scene bytes or None to start from the packing file, packing,
        ∇Δu or None for no deformation, want diagnostics). Every solve starts from the scene
        it is sent (the committed state): corrections are not asked here."""
        options, items = payload
        self.options = options
        out = {}
        for gp, blob, packing, g, want_diag in items:
            t0 = time.perf_counter()
            rve = self._scratch(packing)
            if blob is None:
                rve.load_file(packing)
            else:
                rve.from_bytes(blob)
            result = None
            if g is None:
                stress, tangent = rve.stress_and_tangent()
            else:
                res = rve.solve(g)
                self.stepping += res.step_seconds
                stress, tangent = res.stress, res.tangent
                result = TrialResult(stress, tangent, res.dem_steps, time.perf_counter() - t0,
                                     res.step_seconds, self.worker)
            diag = rve.diagnostics(options.diagnostics) if want_diag else {}
            out[gp] = SerializedSolve(rve.to_bytes(), RVEState(stress, tangent, diag), result)
        return out

    def cmd_save_serialized(self, payload) -> dict:
        options, items = payload
        self.options = options
        for gp, blob, packing, path in items:
            rve = self._scratch(packing)
            rve.from_bytes(blob)
            rve.save(path)
        return {}
