"""The RVE worker pool: one DEM packing per Gauss point, resident in worker processes.

The master (the FEM) sees :class:`RVEPool`, which implements the constitutive interface of
``coupled.constitutive``. Gauss points are sharded over workers in contiguous blocks; a
Newton round sends each worker only its points' displacement-gradient increments and gets
back stress and tangent (and, at commit, the diagnostics the scene asks for).

Backends share one protocol, a list of ``(command, payload)`` per worker answered by
:class:`RVEHost.handle`: ``SerialBackend`` (RVEs in this process), ``ProcessBackend``
(local processes, default) and ``MPIBackend`` (mpi4py ranks). Each worker runs YADE
single-threaded. Results do not depend on the backend or the number of workers: every RVE
is computed on its own, from its own state, in the same order of operations.

Two transports: ``resident`` (the design: RVEs stay in their worker between calls) and
``serialized`` (the authors' FEMxDEM scheme: the master keeps every RVE as a serialized
scene and ships it to a worker and back on every call), kept as the measured baseline.
"""
from __future__ import annotations

import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .constitutive import CommittedState, Response

# ============================================================================ worker side


@dataclass(frozen=True)
class RVEOptions:
    """How every RVE of a run is driven (scene [rve] keys)."""

    steps_per_strain: float = 1.0e5
    min_steps: int = 2
    update: str = "restore"          # restore | incremental
    restore_ratio: float = 0.5       # incremental: restore when |δ| > ratio·max_points |∇Δu|
    checkpoint_every: int = 1        # incremental: commits between in-memory RVE checkpoints
    diagnostics: tuple = ()

    def __post_init__(self):
        if self.update not in ("restore", "incremental"):
            raise ValueError(f"rve.update must be 'restore' or 'incremental', got {self.update!r}")
        if int(self.checkpoint_every) < 1:
            raise ValueError(f"rve.checkpoint_every must be >= 1, got {self.checkpoint_every!r}")


@dataclass(frozen=True)
class Assignment:
    gauss_point: int
    packing: str      # path of the packing file the RVE starts from
    rve_id: str


def state_file(folder, gauss_point: int) -> Path:
    """Where a run's checkpoint keeps one RVE state (uncompressed: fast to write and read)."""
    return Path(folder) / f"gp{gauss_point:06d}.yade"


def correction(g_new: np.ndarray, g_old: np.ndarray) -> np.ndarray:
    """δ with (I + δ)(I + ∇Δu_old) = I + ∇Δu_new: the increment from the previous trial."""
    eye = np.eye(3)
    return (eye + g_new) @ np.linalg.inv(eye + g_old) - eye


class RVEHost:
    """The RVEs of one shard, resident in this process; answers the pool's commands."""

    def __init__(self, worker: int = 0):
        self.worker = worker
        self.rves = {}        # gauss point -> RVE
        self.applied = {}     # gauss point -> ∇Δu the RVE holds since the start of the step
        self.last = {}        # gauss point -> the last trial's result
        # since the last in-memory checkpoint: the increments of the committed steps (replayed
        # after a restore) and those of the current step; commits since that checkpoint
        self.replay, self.pending, self.since_checkpoint = {}, {}, 0
        self.options = RVEOptions()
        self.restores = 0
        self.scratch = None   # serialized transport: one scene reused for every call

    def handle(self, cmd: str, payload):
        return getattr(self, f"cmd_{cmd}")(payload)

    # -- set-up and state files
    def cmd_load(self, payload):
        from .dem.engine import RVE
        options, assignments = payload
        self.options = options
        out = {}
        for a in assignments:
            rve = RVE(a.packing, steps_per_strain=options.steps_per_strain,
                      min_steps=options.min_steps, label=f"gp{a.gauss_point}")
            self.rves[a.gauss_point] = rve
            self._checkpoint(a.gauss_point)
            s, t = rve.stress_and_tangent()
            out[a.gauss_point] = (s, t, rve.diagnostics(options.diagnostics))
        return out

    def _checkpoint(self, gp) -> None:
        self.rves[gp].checkpoint()
        self.applied[gp], self.replay[gp], self.pending[gp] = None, [], []

    def _restore(self, gp) -> int:
        """Back to the start of the step: the checkpoint, then the committed increments since
        it (the same operations as the first time); returns the DEM steps replayed."""
        rve = self.rves[gp]
        rve.restore()
        self.restores += 1
        return sum(rve.apply_increment(d) for d in self.replay[gp])

    def cmd_save(self, folder):
        for gp, rve in self.rves.items():
            if self.applied[gp] is not None:
                raise RuntimeError("save() between a trial and its commit")
            rve.save(state_file(folder, gp))
        return {}  # the callers reload from these files next, which checkpoints in memory

    def cmd_reload(self, folder):
        """Continue every RVE from its state file in ``folder`` (written by save)."""
        out = {}
        for gp, rve in self.rves.items():
            rve.load_file(state_file(folder, gp))
            self._checkpoint(gp)
            out[gp] = rve.stress_and_tangent()
        self.since_checkpoint = 0
        return out

    def cmd_save_serialized(self, payload):
        options, items = payload
        from .dem.engine import RVE
        for gp, blob, packing, path in items:
            if self.scratch is None:
                self.scratch = RVE(packing, steps_per_strain=options.steps_per_strain,
                                   min_steps=options.min_steps, label="scratch")
            self.scratch.from_bytes(blob)
            self.scratch.save(path)
        return {}

    def cmd_close(self, _):
        for rve in self.rves.values():
            rve.close()
        self.rves.clear()
        return True

    # -- Newton rounds
    def cmd_trial(self, payload):
        """Solve every point's ∇Δu of the current step.

        The first trial of a step starts from the committed state, which is the RVE's current
        state. Later trials either restart from the start of the step (update = 'restore',
        the authors' scheme) or, with update = 'incremental', apply only the correction from
        the previous trial's state (no restore; the committed state then carries the iteration
        path of its step), except after a step cut (the increment shrank: a correction would
        unload the packing), which restores. Incremental runs keep an in-memory checkpoint
        only every ``checkpoint_every`` commits (each costs as much as ~80 DEM steps); a
        restore replays the committed increments since it.
        """
        increments, scale = payload
        out = {}
        for gp, g in increments.items():
            rve, prev = self.rves[gp], self.applied[gp]
            if prev is not None and np.array_equal(g, prev):
                out[gp] = self.last[gp]          # the same trial again: nothing to do
                continue
            replayed, t0 = 0, time.perf_counter()
            if prev is None:
                applied = g
            elif self.options.update == "incremental" and \
                    np.abs(g - prev).max() <= self.options.restore_ratio * scale:
                applied = correction(g, prev)
            else:
                replayed = self._restore(gp)
                self.pending[gp] = []
                applied = g
            res = rve.solve(applied)
            self.pending[gp].append(applied)
            self.applied[gp] = g.copy()
            self.last[gp] = (res.stress, res.tangent, res.dem_steps + replayed,
                             time.perf_counter() - t0,
                             res.step_seconds, self.worker)
            out[gp] = self.last[gp]
        return out

    def cmd_commit(self, diagnose):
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

    def cmd_stats(self, _):
        return {"restores": self.restores, "rves": len(self.rves)}

    # -- the authors' transport: a serialized scene in, a serialized scene out
    def cmd_solve_serialized(self, payload):
        """items: (gauss point, scene bytes or None to start from the packing file, packing,
        ∇Δu or None for no deformation, want diagnostics)."""
        from .dem.engine import RVE
        options, items = payload
        out = {}
        for gp, blob, packing, g, want_diag in items:
            t0 = time.perf_counter()
            if self.scratch is None:
                self.scratch = RVE(packing, steps_per_strain=options.steps_per_strain,
                                   min_steps=options.min_steps, label="scratch")
            if blob is None:
                self.scratch.load_file(packing)
            else:
                self.scratch.from_bytes(blob)
            steps, step_s = 0, 0.0
            if g is None:
                stress, tangent = self.scratch.stress_and_tangent()
            else:
                res = self.scratch.solve(g)
                stress, tangent, steps, step_s = res.stress, res.tangent, res.dem_steps, res.step_seconds
            diag = self.scratch.diagnostics(options.diagnostics) if want_diag else {}
            out[gp] = (self.scratch.to_bytes(), stress, tangent, steps,
                       time.perf_counter() - t0, step_s, self.worker, diag)
        return out


# ============================================================================ backends


class WorkerError(RuntimeError):
    """A worker raised: the message carries its traceback."""


class WorkerDied(RuntimeError):
    """A worker process ended (killed or crashed) in the middle of a round."""

    def __init__(self, worker, detail=""):
        self.worker = worker
        super().__init__(f"worker {worker} died during a round{': ' + detail if detail else ''}")


def _guarded(host: RVEHost, cmd, payload):
    """(status, value, busy seconds, DEM stepping seconds) of one command on a worker."""
    from .dem import engine
    t0, s0 = time.perf_counter(), engine.STEPPING_SECONDS[0]
    try:
        value, status = host.handle(cmd, payload), "ok"
    except Exception:  # the master re-raises with the worker's traceback
        value, status = traceback.format_exc(), "error"
    return (status, value, time.perf_counter() - t0, engine.STEPPING_SECONDS[0] - s0)


def _unwrap(worker, reply, timings=None):
    status, value, busy, stepping = reply
    if status != "ok":
        raise WorkerError(f"worker {worker} failed:\n{value}")
    if timings is not None:
        timings.append((busy, stepping))
    return value


class SerialBackend:
    """RVEs in this process (one shard): for small scenes, tests, debugging."""

    name = "serial"

    def __init__(self):
        self.hosts = [RVEHost(0)]

    @property
    def n_workers(self):
        return 1

    def call(self, messages, timings=None):
        return [_unwrap(i, _guarded(h, c, p), timings)
                for i, (h, (c, p)) in enumerate(zip(self.hosts, messages))]

    def close(self):
        self.call([("close", None)])


def _process_worker(conn, worker):
    os.environ["OMP_NUM_THREADS"] = "1"
    host = RVEHost(worker)
    while True:
        try:
            cmd, payload = conn.recv()
        except EOFError:
            return
        reply = _guarded(host, cmd, payload)
        conn.send(reply)
        if cmd == "close":
            return


class ProcessBackend:
    """Worker processes on this machine (spawned, so YADE never loads in the master)."""

    name = "local"

    def __init__(self, n_workers: int):
        import multiprocessing as mp
        self._ctx = mp.get_context("spawn")
        self.conns, self.procs = [None] * n_workers, [None] * n_workers
        for w in range(n_workers):
            self._start(w)

    def _start(self, w: int) -> None:
        env_before = os.environ.get("OMP_NUM_THREADS")
        os.environ["OMP_NUM_THREADS"] = "1"
        try:
            parent, child = self._ctx.Pipe()
            p = self._ctx.Process(target=_process_worker, args=(child, w), daemon=True,
                                  name=f"femxdem-worker-{w}")
            p.start()
            child.close()
        finally:
            if env_before is None:
                os.environ.pop("OMP_NUM_THREADS", None)
            else:
                os.environ["OMP_NUM_THREADS"] = env_before
        self.conns[w], self.procs[w] = parent, p

    def restart(self, w: int) -> None:
        """A fresh process for worker w (after it died); it holds no RVEs yet."""
        old = self.procs[w]
        if old is not None and old.is_alive():
            old.kill()
        if old is not None:
            old.join(timeout=10)
        self._start(w)

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self.procs]

    @property
    def n_workers(self):
        return len(self.conns)

    def call(self, messages, timings=None, workers=None):
        """Send one message to each worker (or to ``workers`` only) and gather the replies.
        A worker that died raises WorkerDied after the others' replies are collected
        (``WorkerDied.replies`` holds them, by worker), so that the round can be completed."""
        workers = list(range(self.n_workers)) if workers is None else list(workers)
        dead = {}
        for w, msg in zip(workers, messages):
            try:
                self.conns[w].send(msg)
            except (BrokenPipeError, OSError) as exc:
                dead[w] = str(exc)
        replies = {}
        for w in workers:
            if w in dead:
                continue
            try:
                replies[w] = self.conns[w].recv()
            except (EOFError, ConnectionResetError, OSError):
                dead[w] = f"exit code {self.procs[w].exitcode}"
        if dead:
            w = min(dead)
            err = WorkerDied(w, dead[w])
            err.dead = sorted(dead)
            err.replies = {k: _unwrap(k, r, timings) for k, r in replies.items()}
            raise err
        return [_unwrap(w, replies[w], timings) for w in workers]

    def close(self):
        for conn in self.conns:
            try:
                conn.send(("close", None))
                conn.recv()
            except (OSError, EOFError):
                pass
        for p in self.procs:
            p.join(timeout=10)
            if p.is_alive():
                p.kill()


class MPIBackend:
    """MPI ranks 1..size-1 hold the RVEs; rank 0 is the master (``mpirun -n K femxdem run``)."""

    name = "mpi"

    def __init__(self):
        from mpi4py import MPI
        self.comm = MPI.COMM_WORLD
        if self.comm.Get_size() < 2:
            raise RuntimeError("parallel.backend = 'mpi' needs at least 2 ranks "
                               "(mpirun -n K femxdem run SCENE.toml, K >= 2)")

    @property
    def n_workers(self):
        return self.comm.Get_size() - 1

    def call(self, messages, timings=None):
        for w, msg in enumerate(messages):
            self.comm.send(msg, dest=w + 1, tag=1)
        return [_unwrap(w, self.comm.recv(source=w + 1, tag=2), timings)
                for w in range(len(messages))]

    def close(self):
        for w in range(self.n_workers):
            self.comm.send(("close", None), dest=w + 1, tag=1)
            self.comm.recv(source=w + 1, tag=2)


def mpi_worker_loop() -> None:
    """What ranks > 0 run: answer the master until it says close."""
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    host = RVEHost(comm.Get_rank() - 1)
    while True:
        cmd, payload = comm.recv(source=0, tag=1)
        comm.send(_guarded(host, cmd, payload), dest=0, tag=2)
        if cmd == "close":
            return


def make_backend(kind: str, workers: int = 0):
    if kind == "serial":
        return SerialBackend()
    if kind == "local":
        return ProcessBackend(workers or os.cpu_count() or 1)
    if kind == "mpi":
        return MPIBackend()
    raise ValueError(f"parallel.backend must be one of ['local', 'mpi', 'serial'], got {kind!r}")


# ============================================================================ master side


@dataclass
class Timing:
    """Wall seconds of the pool's rounds, split as the run summary reports them.

    Per round the critical path is the busiest worker: ``dem_wall`` sums its DEM stepping,
    ``worker_wall`` its whole command time (stepping, restores, checkpoints, homogenization,
    diagnostics); what the master waited beyond that is ``transport`` (messages, pickling,
    serialized scenes, load imbalance).
    """

    rounds: int = 0
    wall: float = 0.0
    worker_wall: float = 0.0
    dem_wall: float = 0.0
    solves: int = 0
    dem_steps: int = 0

    def add(self, wall, timings):
        self.rounds += 1
        self.wall += wall
        if timings:
            busiest = max(timings)
            self.worker_wall += busiest[0]
            self.dem_wall += busiest[1]

    @property
    def transport(self) -> float:
        return max(0.0, self.wall - self.worker_wall)


class RVEPool(CommittedState):
    """The DEM constitutive response of all Gauss points (implements ``Constitutive``)."""

    def __init__(self, assignments: list[Assignment], options: RVEOptions, backend,
                 transport: str = "resident", on_round=None):
        if transport not in ("resident", "serialized"):
            raise ValueError(f"parallel.transport must be 'resident' or 'serialized', got {transport!r}")
        self.assignments = sorted(assignments, key=lambda a: a.gauss_point)
        gps = [a.gauss_point for a in self.assignments]
        if gps != list(range(len(gps))):
            raise ValueError("assignments must cover Gauss points 0..n-1 once each")
        self.options, self.backend, self.transport = options, backend, transport
        self.on_round = on_round   # callback(kind, increments, results) for the log hook
        self.timing = Timing()
        n, w = len(gps), backend.n_workers
        bounds = np.linspace(0, n, w + 1).round().astype(int)
        self.shards = [np.arange(bounds[i], bounds[i + 1]) for i in range(w)]
        self._last_trial = None
        self.diagnose = None     # Gauss points diagnosed at the next commit (None: all)
        # every trial and commit since the RVE states on disk (packings, or the last
        # checkpoint): what a restarted worker replays
        self._journal = []
        if transport == "resident":
            init = self._round("load", [(options, [self.assignments[g] for g in s])
                                        for s in self.shards])
            self._stress = np.array([init[g][0] for g in range(n)])
            self._tangent = np.array([init[g][1] for g in range(n)])
            self.diagnostics = _stack_diagnostics([init[g][2] for g in range(n)])
        else:
            first = self._round_serialized({g: None for g in range(n)},
                                           {g: None for g in range(n)}, diagnostics=True)
            self._blobs = {g: first[g][0] for g in range(n)}
            self._stress = np.array([first[g][1] for g in range(n)])
            self._tangent = np.array([first[g][2] for g in range(n)])
            self.diagnostics = _stack_diagnostics([first[g][7] for g in range(n)])

    # -- constitutive interface (n_points, stress, tangent from CommittedState)
    def trial(self, grad_du: np.ndarray, points=None) -> Response:
        """Every point's response to its ∇Δu; with ``points`` only those are solved (the
        others answer with their committed state; a commit needs a trial of all points)."""
        grad_du = np.asarray(grad_du, float)
        n = self.n_points
        if grad_du.shape != (n, 3, 3):
            raise ValueError(f"grad_du must have shape ({n}, 3, 3), got {grad_du.shape}")
        if points is not None:
            if self.transport != "resident":
                raise ValueError("trials of some points only need resident RVEs")
            chosen = set(int(g) for g in points)
            scale = float(np.abs(grad_du).max())
            res = self._round("trial", [({int(g): grad_du[g] for g in s if int(g) in chosen},
                                         scale) for s in self.shards])
            stress, tangent = self._stress.copy(), self._tangent.copy()
            for g, r in res.items():
                stress[g], tangent[g] = r[0], r[1]
            self._last_trial = (grad_du, stress, tangent)  # commits only after a full one
            if self.on_round is not None:
                self.on_round("trial", grad_du, res)
            return Response(stress, tangent)
        if self.transport == "resident":
            scale = float(np.abs(grad_du).max())  # a cut step shrinks it: then restore
            res = self._round("trial", [({int(g): grad_du[g] for g in s}, scale)
                                        for s in self.shards])
        else:
            res = self._round_serialized({g: grad_du[g] for g in range(n)}, self._blobs)
            self._pending_blobs = {g: res[g][0] for g in range(n)}
            res = {g: r[1:7] for g, r in res.items()}
        stress = np.array([res[g][0] for g in range(n)])
        tangent = np.array([res[g][1] for g in range(n)])
        self._last_trial = (grad_du, stress, tangent)
        if self.on_round is not None:
            self.on_round("trial", grad_du, res)
        return Response(stress, tangent)

    def commit(self) -> None:
        if self._last_trial is None:
            raise RuntimeError("commit() without a trial")
        _, self._stress, self._tangent = self._last_trial
        if self.transport == "resident":
            only = None if self.diagnose is None else set(int(g) for g in self.diagnose)
            diags = self._round("commit", [only] * len(self.shards))
            self.diagnostics = self._merge_diagnostics(diags)
        else:
            self._blobs = self._pending_blobs
            if self.options.diagnostics:
                d = self._round_serialized({g: None for g in range(self.n_points)}, self._blobs,
                                           diagnostics=True)
                self._blobs = {g: d[g][0] for g in range(self.n_points)}
                self.diagnostics = _stack_diagnostics([d[g][7] for g in range(self.n_points)])
        self._last_trial = None
        if self.on_round is not None:
            self.on_round("commit", None, self.diagnostics)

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

    def save_states(self, folder: Path) -> None:
        """Committed RVE states to files (restart checkpoints)."""
        folder.mkdir(parents=True, exist_ok=True)
        if self.transport == "resident":
            self._round("save", [str(folder)] * len(self.shards))
        else:
            self._round("save_serialized", [
                (self.options, [(int(g), self._blobs[g], self.assignments[g].packing,
                                 str(state_file(folder, g))) for g in s])
                for s in self.shards])

    def reload_states(self, folder: Path) -> None:
        """Continue from the state files in ``folder``: the same evolution as a resumed run."""
        n = self.n_points
        self.assignments = [Assignment(a.gauss_point, str(state_file(folder, a.gauss_point)),
                                       a.rve_id) for a in self.assignments]
        if self.transport == "resident":
            res = self._round("reload", [str(folder)] * len(self.shards))
        else:
            res = self._round_serialized({g: None for g in range(n)}, {g: None for g in range(n)})
            self._blobs = {g: res[g][0] for g in range(n)}
            res = {g: r[1:3] for g, r in res.items()}
        self._stress = np.array([res[g][0] for g in range(n)])
        self._tangent = np.array([res[g][1] for g in range(n)])

    def stats(self) -> dict:
        if self.transport != "resident":
            return {"restores": 0}
        s = self.backend.call([("stats", None)] * len(self.shards))
        return {"restores": sum(x["restores"] for x in s)}

    def close(self) -> None:
        self.backend.close()

    # -- rounds
    def _round(self, cmd, payloads) -> dict:
        t0, timings = time.perf_counter(), []
        messages = [(cmd, p) for p in payloads]
        try:
            replies = self.backend.call(messages, timings)
        except WorkerDied as err:
            if not hasattr(self.backend, "restart"):
                raise
            replies = self._recover(err, messages, timings)
        self.timing.add(time.perf_counter() - t0, timings)
        if self.transport == "resident" and cmd in ("trial", "commit"):
            self._journal.append((cmd, payloads))
        elif cmd == "reload":
            self._journal = []
        merged = {}
        for r in replies:
            merged.update(r)
        if cmd in ("trial", "solve_serialized"):
            steps = 3 if cmd == "solve_serialized" else 2
            self.timing.solves += sum(1 for v in merged.values() if v[steps])
            self.timing.dem_steps += sum(int(v[steps]) for v in merged.values())
        return merged

    def _recover(self, err: WorkerDied, messages, timings) -> list:
        """Restart the dead workers, bring their RVEs back to where they were (load the
        last states on disk, replay every trial and commit since, in order: the same
        operations give the same numbers), then repeat the round for them."""
        replies = dict(err.replies)
        for w in err.dead:
            print(f"warning: {err}; restarting it and replaying {len(self._journal)} rounds",
                  flush=True)
            self.backend.restart(w)
            shard = [self.assignments[g] for g in self.shards[w]]
            self.backend.call([("load", (self.options, shard))], workers=[w])
            for cmd, payloads in self._journal:
                p = payloads[w] if cmd == "trial" else set()  # commit: no diagnostics needed
                self.backend.call([(cmd, p)], workers=[w])
            replies[w] = self.backend.call([messages[w]], timings, workers=[w])[0]
        return [replies[w] for w in range(len(messages))]

    def _round_serialized(self, increments: dict, blobs: dict, diagnostics=False) -> dict:
        payloads = [(self.options, [(int(g), blobs[g], self.assignments[g].packing,
                                     increments[g], diagnostics) for g in s])
                    for s in self.shards]
        return self._round("solve_serialized", payloads)


def _stack_diagnostics(per_point: list[dict]) -> dict:
    if not per_point or not per_point[0]:
        return {}
    return {k: np.array([d[k] for d in per_point]) for k in per_point[0] if k != "contacts"}
