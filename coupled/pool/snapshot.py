"""Exact restores for the price of a fork: the RVEs of a shard held at the committed state by
a *snapshot* process, every trial round solved in a forked (copy-on-write) child of it
(docs/dem.md, "Restores").

The processes of one worker (``[rve] restore = "fork"``, update = "restore")::

    relay R ── socket ── snapshot S ── pipe ── trial child T (os.fork of S)
    (the backend's worker:       (the RVEs at the          (the RVEs at the last trial of
     pipe, MPI rank, or the       committed state)          the step)
     master; never forks)

* R is whatever answers the master (a local worker process, an MPI rank, the serial
  backend's own process): it keeps the master connection and MPI, imports no YADE, and only
  starts S once, as a fresh interpreter (``subprocess``: fork + exec, no MPI state in S).
* A trial round goes to T. The first trial of a step forks T from S; a later trial that must
  restart from the start of the step (the reference scheme) discards T and forks again from
  S: the restored state *is* the committed one in memory, bit for bit, with no
  deserialization and no collider rebuild. T answers S, S answers R.
* At commit, T becomes the new snapshot (it computes the step's diagnostics and answers R on
  S's socket, which it inherited) and S exits: no ``saveTmp`` at commit, no serialization.
* At most S and one T hold RVEs at any time (T is killed before the next fork); T shares with
  S every page the DEM has not written since the fork.

Who dies with whom: S and T carry ``PR_SET_PDEATHSIG`` (SIGKILL when their parent dies); R
is a child subreaper (``PR_SET_CHILD_SUBREAPER``) during each commit only, so that the
promoted T is adopted by R when S exits (T answers the commit once adopted) and no other
orphan is (R, possibly the master, would have to reap it); R reaps the old snapshots; every
blocking read ends its process on EOF. A killed R
takes S and T with it; a killed S takes T with it and R reports :class:`SnapshotLost` (a local
worker then ends, so that the master restarts it and replays its journal); a T that dies in a
round is forked again once from S (the committed state is still there).

Linux only (``prctl``); :func:`fork_available` says whether it can be used, and
``restore = "fork"`` falls back to checkpoint restores (``loadTmp``) where it cannot.
"""
from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import sys
import time
import traceback
from multiprocessing.connection import Connection, Pipe
from pathlib import Path

import numpy as np

from .host import RVEHost, trial_action

_PR_SET_PDEATHSIG, _PR_SET_CHILD_SUBREAPER, _PR_GET_CHILD_SUBREAPER = 1, 36, 37
_libc = None


class SnapshotLost(RuntimeError):
    """The snapshot process of a worker died: the RVE states of that worker are gone."""


class SnapshotError(RuntimeError):
    """A command raised in the snapshot or trial process: the message carries its traceback."""


def _prctl(option: int, arg) -> None:
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(None, use_errno=True)
    if _libc.prctl(option, arg, 0, 0, 0) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"prctl({option}): {os.strerror(err)}")


def fork_available() -> bool:
    """Fork restores need os.fork and Linux's prctl (parent-death signals, subreaper)."""
    if not sys.platform.startswith("linux") or not hasattr(os, "fork"):
        return False
    try:
        flag = ctypes.c_int(0)
        _prctl(_PR_GET_CHILD_SUBREAPER, ctypes.byref(flag))
    except (OSError, AttributeError):
        return False
    return True


def uses_fork(options) -> bool:
    """Whether a shard driven by ``options`` (RVEOptions) restores by fork: restore = 'fork'
    and update = 'restore' (incremental updates restore per point, after a cut step, and keep
    the checkpoint path), where fork can be used."""
    return options.restore == "fork" and options.update == "restore" and fork_available()


def die_with_parent(expected_parent: int) -> None:
    """SIGKILL this process when its parent dies; exit now if it already has."""
    _prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != expected_parent:
        os._exit(0)


# ----------------------------------------------------------------------------- relay side

class ShardHost:
    """What a backend's worker runs: the commands of one shard, answered by an
    :class:`RVEHost` in this process (checkpoint restores; the serialized transport) or, for
    fork restores, relayed to the shard's snapshot process. ``stepping`` sums both."""

    def __init__(self, worker: int = 0):
        self.worker = worker
        self.local = RVEHost(worker)
        self.remote: SnapshotClient | None = None
        self._remote_stepping = 0.0

    @property
    def stepping(self) -> float:
        live = self.remote.stepping if self.remote is not None else 0.0
        return self.local.stepping + self._remote_stepping + live

    @property
    def snapshot_pid(self) -> int | None:
        return None if self.remote is None else self.remote.pid

    def _drop_remote(self, close: bool) -> None:
        if self.remote is not None:
            self._remote_stepping += self.remote.stepping
            self.remote.stop(close)
            self.remote = None

    def handle(self, cmd: str, payload):
        if cmd == "load":
            self._drop_remote(close=True)
            if uses_fork(payload[0]):
                self.remote = SnapshotClient(self.worker)
        if self.remote is None or cmd in ("solve_serialized", "save_serialized"):
            return self.local.handle(cmd, payload)
        try:
            value = self.remote.call(cmd, payload)
        except SnapshotLost:
            self._drop_remote(close=False)
            raise
        if cmd == "close":
            self._drop_remote(close=False)
            self.local.handle(cmd, payload)
        return value


class _Adopting:
    """This process is a child subreaper inside the block (as it was before, after it)."""

    def __enter__(self):
        flag = ctypes.c_int(0)
        _prctl(_PR_GET_CHILD_SUBREAPER, ctypes.byref(flag))
        self.before = flag.value
        if not self.before:
            _prctl(_PR_SET_CHILD_SUBREAPER, 1)

    def __exit__(self, *exc):
        if not self.before:
            _prctl(_PR_SET_CHILD_SUBREAPER, 0)


def _snapshot_env() -> dict:
    """The snapshot's environment: single-threaded YADE, this package importable, and no MPI
    launcher variables (the snapshot is no MPI process and never calls MPI)."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("OMPI_", "PMIX_", "PMI_", "MPI_LOCALNRANKS", "MPI_LOCALRANKID"))}
    env["OMP_NUM_THREADS"] = "1"
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


class SnapshotClient:
    """The relay's end: starts the snapshot process, sends it commands, reaps the snapshots
    that a commit replaced (this process is their subreaper)."""

    def __init__(self, worker: int):
        mine, theirs = socket.socketpair()
        code = (f"from coupled.pool.snapshot import serve; "
                f"serve({theirs.fileno()}, {os.getpid()}, {int(worker)})")
        self.proc = subprocess.Popen([sys.executable, "-c", code], pass_fds=[theirs.fileno()],
                                     env=_snapshot_env(), stdin=subprocess.DEVNULL,
                                     close_fds=True)
        theirs.close()
        self.conn = Connection(mine.detach())
        self.worker, self.pid, self.exited = worker, self.proc.pid, []
        self.stepping = 0.0

    def call(self, cmd: str, payload):
        try:
            if cmd == "commit":      # the trial child becomes the snapshot: adopt it
                with _Adopting():
                    self.conn.send((cmd, payload))
                    status, value, stepping, pid = self.conn.recv()
            else:
                self.conn.send((cmd, payload))
                status, value, stepping, pid = self.conn.recv()
        except (EOFError, OSError) as exc:
            raise SnapshotLost(f"worker {self.worker}: its snapshot process (pid {self.pid}) "
                               f"ended ({exc.__class__.__name__}); its RVE states are gone") from exc
        self.stepping += stepping
        if pid != self.pid:            # a commit: the trial child is the snapshot now
            self.exited.append(self.pid)
            self.pid = pid
        self._reap()
        if status != "ok":
            raise SnapshotError(f"worker {self.worker}, snapshot process:\n{value}")
        return value

    def _reap(self, wait: float = 0.0) -> None:
        deadline = time.monotonic() + wait
        while True:
            for pid in list(self.exited):
                try:
                    if pid == self.proc.pid:
                        done = self.proc.poll() is not None
                    else:
                        done = os.waitpid(pid, os.WNOHANG)[0] != 0
                except ChildProcessError:
                    done = True        # not ours to reap (already reaped)
                if done:
                    self.exited.remove(pid)
            if not self.exited or time.monotonic() >= deadline:
                return
            time.sleep(0.002)

    def stop(self, close: bool) -> None:
        """Close the snapshot (``close``: ask it first) and reap every process of it."""
        if close:
            try:
                self.call("close", None)
            except (SnapshotLost, SnapshotError):
                pass
        self.conn.close()
        self.exited.append(self.pid)
        self._reap(wait=10.0)
        for pid in self.exited:        # still there: end it
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self._reap(wait=5.0)


# -------------------------------------------------------------------------- snapshot side

def serve(fd: int, relay: int, worker: int) -> None:
    """The snapshot process (started by :class:`SnapshotClient`): answer the relay on ``fd``."""
    os.environ["OMP_NUM_THREADS"] = "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the master's: it closes the pool
    die_with_parent(relay)
    Snapshot(Connection(fd), relay, worker).run()
    os._exit(0)


def _recv(conn: Connection):
    """The next message; a closed peer ends this process (its relay or snapshot is gone)."""
    try:
        return conn.recv()
    except (EOFError, OSError):
        os._exit(0)


def _send(conn: Connection, msg) -> None:
    try:
        conn.send(msg)
    except OSError:
        os._exit(0)


class Snapshot:
    """One process of the fork scheme: the snapshot (``down is None``) or a trial child.

    The snapshot keeps ``applied``: the ∇Δu of every point its trial child has
    solved this step. A round whose points all repeat their last trial goes to the same
    child; one that restarts points forks a new child from the committed state: the points
    it restarts are solved anew, the others of ``applied`` are solved again to their trial
    state (the same operations from the same state: the same numbers), see
    :meth:`RVEHost.start_from_snapshot`.
    """

    def __init__(self, up: Connection, relay: int, worker: int):
        self.up, self.relay = up, relay
        self.host = RVEHost(worker, snapshots=True)
        self.applied: dict[int, np.ndarray] = {}
        self.child = None          # snapshot: (pid, connection) of its trial child
        self.down = None           # trial child: its connection to the snapshot
        self.pending = None        # trial child: the round it was forked for
        self.prime = None          # trial child: (applied, fresh, t_fork) to start from
        self.adopt_from = None     # a promoted child: the snapshot it replaced

    def run(self) -> None:
        while True:
            if self.down is None:
                self._snapshot_turn()
            else:
                self._child_turn()

    # -- the snapshot
    def _reply(self, status, value, stepping) -> None:
        _send(self.up, (status, value, stepping, os.getpid()))

    def _adopted(self) -> None:
        """After a promotion: wait until the relay adopted this process (the old snapshot
        exited), then die with the relay (exit if it is gone)."""
        if self.adopt_from is None:
            return
        deadline = time.monotonic() + 30
        while os.getppid() == self.adopt_from and time.monotonic() < deadline:
            time.sleep(0.0005)
        die_with_parent(self.relay)
        self.adopt_from = None

    def _snapshot_turn(self) -> None:
        cmd, payload = _recv(self.up)
        if cmd == "trial":
            return self._round(payload)
        if cmd == "commit":
            return self._commit(payload)
        s0 = self.host.stepping
        try:
            if cmd == "save" and self.applied:
                raise RuntimeError("save() between a trial and its commit")
            if cmd in ("load", "reload", "close"):
                self._discard()
                self.applied = {}
            status, value = "ok", self.host.handle(cmd, payload)
        except Exception:
            status, value = "error", traceback.format_exc()
        self._reply(status, value, self.host.stepping - s0)
        if cmd == "close":
            os._exit(0)

    def _discard(self) -> None:
        """Kill the trial child (its state is not needed any more)."""
        if self.child is not None:
            pid, conn = self.child
            self.child = None
            conn.close()
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except (ProcessLookupError, ChildProcessError):
                pass

    def _fork(self, fresh: set) -> bool:
        """A new trial child from the committed state (the old one is killed); True in the
        child."""
        old = self.child
        if old is not None:
            os.kill(old[0], signal.SIGKILL)
            old[1].close()
            self.child = None
        mine, theirs = Pipe()
        me, t0 = os.getpid(), time.perf_counter()
        pid = os.fork()
        if pid == 0:
            mine.close()
            die_with_parent(me)
            self.down, self.prime = theirs, (dict(self.applied), set(fresh), t0)
            return True
        theirs.close()
        self.child = (pid, mine)
        if old is not None:          # reaped while the new child starts
            try:
                os.waitpid(old[0], 0)
            except ChildProcessError:
                pass
        return False

    def _ask(self, msg):
        """The child's reply to ``msg`` (None: the child was forked for it and has it), or
        None if the child died."""
        pid, conn = self.child
        try:
            if msg is not None:
                conn.send(msg)
            return conn.recv()
        except (EOFError, OSError):
            self._discard()
            return None

    def _round(self, payload) -> None:
        increments, scale = payload
        # the points this round restarts (as the host decides: coupled.pool.host.trial_action)
        fresh = {gp for gp, g in increments.items() if gp in self.applied and trial_action(
            self.applied[gp], g, scale, self.host.options) == "restore"}
        reply = None
        for attempt in range(2):      # a child that died is forked again, once
            msg = ("trial", payload)
            if self.child is None or fresh or attempt:
                if self._fork(fresh):
                    self.pending = msg
                    return
                msg = None            # the new child has it
            reply = self._ask(msg)
            if reply is not None:
                break
        if reply is None:
            return self._reply("error", "the trial child died twice in one round", 0.0)
        status, value, stepping, restores = reply
        if status == "ok":
            self.applied.update({gp: np.array(g, float) for gp, g in increments.items()})
            self.host.restores = restores
        else:                          # its state is unknown: the next round forks afresh
            self._discard()
        self._reply(status, value, stepping)

    def _commit(self, diagnose) -> None:
        if self.child is None and not self.applied:
            # no trial this step (no points in this shard's rounds): nothing changed
            s0 = self.host.stepping
            try:
                status, value = "ok", self.host.cmd_commit(diagnose)
            except Exception:
                status, value = "error", traceback.format_exc()
            return self._reply(status, value, self.host.stepping - s0)
        for attempt in range(2):      # a child that died is forked again (and replays), once
            if self.child is None and self._fork(set()):
                return                 # the child: it waits for the promotion below
            reply = self._ask(("promote", diagnose))
            if reply is None:
                continue
            if reply[0] == "promoted":
                os._exit(0)            # the child holds the committed state now
            self._discard()
            return self._reply("error", reply[1], 0.0)
        self._reply("error", "the trial child died twice before its commit", 0.0)

    # -- the trial child
    def _child_turn(self) -> None:
        msg = self.pending if self.pending is not None else _recv(self.down)
        self.pending = None
        cmd, payload = msg
        s0 = self.host.stepping
        try:
            if self.prime is not None:
                applied, fresh, t0 = self.prime
                self.prime = None
                self.host.start_from_snapshot(applied, fresh, time.perf_counter() - t0)
            if cmd == "promote":
                return self._promoted(payload, s0)
            status, value = "ok", self.host.handle(cmd, payload)
        except Exception:
            status, value = "error", traceback.format_exc()
            if cmd == "promote":
                _send(self.down, ("error", value))
                os._exit(1)
        _send(self.down, (status, value, self.host.stepping - s0, self.host.restores))

    def _promoted(self, diagnose, s0: float) -> None:
        """Commit: this child becomes the snapshot; its snapshot exits on the answer."""
        _prctl(_PR_SET_PDEATHSIG, 0)     # the snapshot's exit must not end this process
        self.adopt_from = os.getppid()
        _send(self.down, ("promoted",))
        self.down.close()
        self.down, self.applied, self.child = None, {}, None
        try:
            status, value = "ok", self.host.cmd_commit(diagnose)
        except Exception:
            status, value = "error", traceback.format_exc()
        self._adopted()              # the relay is a subreaper until this answer
        self._reply(status, value, self.host.stepping - s0)
