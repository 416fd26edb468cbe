"""Where the workers run: this process, local processes, or MPI ranks (a :class:`Backend`).

A backend carries one ``(command, payload)`` message to each worker's shard host and brings
back a :class:`Reply` per worker. Each worker runs YADE single-threaded. Results do not depend
on the backend or the number of workers: every RVE is computed on its own, from its own state,
in the same order of operations.

The shard host (:class:`~.snapshot.ShardHost`) is an :class:`RVEHost` in the worker's process
(checkpoint restores) or, with ``[rve] restore = "fork"``, the relay to the worker's snapshot
process (coupled/pool/snapshot.py): the process that talks to the master (a pipe, an MPI rank,
the serial backend's own process) stays the same and never forks; the snapshot and its trial
children never call MPI.
"""
from __future__ import annotations

import os
import time
import traceback
from dataclasses import dataclass
from typing import Any, Protocol, Sequence

from .snapshot import ShardHost, SnapshotLost, die_with_parent, fork_available


@dataclass(frozen=True)
class Reply:
    """One worker's answer to one command, with what the command cost there."""

    ok: bool
    value: Any          # the command's result, or the worker's traceback when not ok
    busy: float         # seconds the command took on the worker
    stepping: float     # of which DEM stepping


class WorkerError(RuntimeError):
    """A worker raised: the message carries its traceback."""


class WorkerDied(RuntimeError):
    """Worker processes ended (killed or crashed) in the middle of a round.

    ``dead``: the workers that died; ``replies``: the others' replies, by worker, so that the
    round can be completed after a restart."""

    def __init__(self, dead: Sequence[int], detail: str = "", replies: dict | None = None):
        self.dead = sorted(dead)
        self.worker = self.dead[0]
        self.replies = dict(replies or {})
        super().__init__(f"worker {self.worker} died during a round"
                         f"{': ' + detail if detail else ''}")


class Backend(Protocol):
    name: str

    @property
    def n_workers(self) -> int: ...

    @property
    def pids(self) -> list[int]: ...

    def call(self, messages: list, workers: Sequence[int] | None = None) -> list[Reply]:
        """One message to each worker (or to ``workers``), the replies in the same order."""

    def restart(self, worker: int) -> None:
        """A fresh worker in place of a dead one (raise if the backend cannot)."""

    def close(self) -> None: ...


def answer(host: ShardHost, cmd: str, payload, fatal: tuple = ()) -> Reply:
    """Run one command on a host; an exception travels back as its traceback (those of
    ``fatal`` propagate: the worker ends)."""
    t0, s0 = time.perf_counter(), host.stepping
    try:
        value, ok = host.handle(cmd, payload), True
    except fatal:
        raise
    except Exception:  # the master re-raises with the worker's traceback
        value, ok = traceback.format_exc(), False
    return Reply(ok, value, time.perf_counter() - t0, host.stepping - s0)


def checked(worker: int, reply: Reply) -> Reply:
    if not reply.ok:
        raise WorkerError(f"worker {worker} failed:\n{reply.value}")
    return reply


class SerialBackend:
    """RVEs in this process (one shard): for small scenes, tests, debugging."""

    name = "serial"

    def __init__(self):
        self.host = ShardHost(0)

    @property
    def n_workers(self) -> int:
        return 1

    @property
    def pids(self) -> list[int]:
        return [os.getpid()]

    def call(self, messages, workers=None):
        return [checked(0, answer(self.host, c, p)) for c, p in messages]

    def restart(self, worker):
        raise RuntimeError("the serial backend cannot restart its worker")

    def close(self):
        self.call([("close", None)])


def _process_worker(conn, worker, master):
    os.environ["OMP_NUM_THREADS"] = "1"
    if fork_available():
        # a killed master (SIGTERM, SIGKILL) takes its workers, and so their snapshot and
        # trial processes, with it: measured without this, an orphaned worker finished a
        # runaway trial round for minutes on a shared machine
        die_with_parent(master)
    host = ShardHost(worker)
    while True:
        try:
            cmd, payload = conn.recv()
        except EOFError:
            return
        try:
            reply = answer(host, cmd, payload, fatal=(SnapshotLost,))
        except SnapshotLost as exc:  # the RVEs are gone: end, so the master restarts this worker
            print(f"warning: {exc}", flush=True)
            os._exit(3)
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
            p = self._ctx.Process(target=_process_worker, args=(child, w, os.getpid()),
                                  daemon=True,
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
    def n_workers(self) -> int:
        return len(self.conns)

    def call(self, messages, workers=None):
        """A worker that died raises WorkerDied after the others' replies are collected."""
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
            raise WorkerDied(dead, dead[min(dead)],
                             {k: checked(k, r) for k, r in replies.items()})
        return [checked(w, replies[w]) for w in workers]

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


def mpi_world_size() -> int:
    """The MPI world size as the launcher announces it (1 when not started by mpirun)."""
    for var in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS"):
        if os.environ.get(var, "").isdigit():
            return int(os.environ[var])
    return 1


class MPIBackend:
    """MPI ranks 1..size-1 hold the RVEs; rank 0 is the master (``mpirun -n K femxdem run``)."""

    name = "mpi"

    def __init__(self):
        from mpi4py import MPI
        self.comm = MPI.COMM_WORLD
        if self.comm.Get_size() < 2:
            raise RuntimeError("parallel.backend = 'mpi' needs at least 2 ranks: start the run "
                               "with mpirun -n K femxdem run SCENE.toml (K >= 2: rank 0 + "
                               "K-1 RVE ranks)")

    @property
    def n_workers(self) -> int:
        return self.comm.Get_size() - 1

    @property
    def pids(self) -> list[int]:
        return []

    def call(self, messages, workers=None):
        workers = list(range(len(messages))) if workers is None else list(workers)
        for w, msg in zip(workers, messages):
            self.comm.send(msg, dest=w + 1, tag=1)
        return [checked(w, self.comm.recv(source=w + 1, tag=2)) for w in workers]

    def restart(self, worker):
        raise RuntimeError("an MPI rank cannot be restarted: resume the run from its checkpoint")

    def close(self):
        for w in range(self.n_workers):
            self.comm.send(("close", None), dest=w + 1, tag=1)
            self.comm.recv(source=w + 1, tag=2)


def mpi_worker_loop() -> None:
    """What ranks > 0 run: answer the master until it says close."""
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    host = ShardHost(comm.Get_rank() - 1)
    while True:
        cmd, payload = comm.recv(source=0, tag=1)
        comm.send(answer(host, cmd, payload), dest=0, tag=2)
        if cmd == "close":
            return


BACKENDS = ("local", "mpi", "serial")


def make_backend(kind: str, workers: int = 0) -> Backend:
    if kind == "serial":
        return SerialBackend()
    if kind == "local":
        return ProcessBackend(workers or os.cpu_count() or 1)
    if kind == "mpi":
        return MPIBackend()
    raise ValueError(f"parallel.backend must be one of {list(BACKENDS)}, got {kind!r}")
