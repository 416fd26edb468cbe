"""A run folder's life: what may be written where, checked before anything is touched.

``RunFolder.prepare(out, scene, resume, overwrite)`` is called once per run, before any
packing or DEM work (``coupled/run.py``; the CLI calls it earlier still, and the next call
for the same folder and scene in that process returns the same folder, checked once):

* a new run needs a new or empty folder; an existing run is refused unless ``resume``
  (continue it) or ``overwrite`` (remove exactly the files a run writes, nothing else);
* the scene a run started with is stored (``run.json``: the validated ``scene.to_toml()``
  text and its sha256; ``scene.toml`` is the same text to read). ``resume`` refuses another
  scene, naming the keys that differ, and never rewrites either file;
* the folder must be writable (read-only, immutable, a file where a folder should be: one
  line saying so), and it is locked while the run lives (a second run on it is refused).

Also the checks other commands share for their outputs and inputs: :func:`check_parent`
(missing parents are created only under the current directory), :func:`check_writable`,
:func:`require_run`, and :class:`AtomicFolder` (write beside, rename at the end).
"""
from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from data_schema import writing

from .errors import UserError

RUN_OUTPUTS = ("checkpoint", "checkpoint.tmp", "checkpoint.old", "vtk", "figures",
               "rve_log.h5", "rve_log.h5.journal", "results.nc", "results.nc.tmp",
               "summary.json")
"""Everything Run writes into its folder (coupled/run.py, coupled/outputs.py, log_hook)."""
RUN_RECORD = ("run.json", "scene.toml")
"""What prepare writes: the scene the run started with."""
LOCK = "run.lock"
RESUME_MAY_DIFFER = ("parallel.backend", "parallel.workers")
"""Keys a resume may change: results are identical for any backend and worker count."""


class RunFolderError(UserError):
    """A run folder refused as it is (exists, other scene, not writable, in use)."""


def scene_sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


# ------------------------------------------------------------------------ the run folder
@dataclass
class RunFolder:
    """A prepared run folder: ``path``, the scene it runs and whether it continues a run."""

    path: Path
    scene_text: str
    resumed: bool
    _lock: object = field(default=None, repr=False)  # the open, flock'ed run.lock

    @property
    def scene_sha256(self) -> str:
        return scene_sha256(self.scene_text)

    @classmethod
    def prepare(cls, out, scene, resume: bool = False, overwrite: bool = False) -> "RunFolder":
        """Check ``out`` for a run of ``scene`` and make it ready; RunFolderError if refused.

        ``resume``: ``out`` must hold a checkpoint of a run of the same scene (keys of
        RESUME_MAY_DIFFER excepted); nothing is written. Otherwise ``out`` must be new or
        empty, or ``overwrite`` removes the run's files (RUN_OUTPUTS, RUN_RECORD) first; then
        ``run.json`` and ``scene.toml`` are written. Every check comes before any change.
        """
        if resume and overwrite:
            raise RunFolderError("--resume and --overwrite exclude each other",
                                 "--resume continues the run, --overwrite replaces it")
        path, text = Path(out), scene.to_toml()
        key = (str(path.resolve()), scene_sha256(text), bool(resume))
        if key in _PREPARED:  # the CLI prepared it; run.py asks once more (a later run
            return _PREPARED.pop(key)  # in this folder is checked anew)
        if resume:
            check_resumable(path, text)
        else:
            check_new_run(path, overwrite)
        check_parent(path)
        check_writable(_nearest_existing(path))
        path.mkdir(parents=True, exist_ok=True)
        folder = cls(path, text, bool(resume), _lock=_acquire_lock(path))
        if not resume:
            remove_run_files(path)
            _write_record(path, text)
        _PREPARED[key] = folder
        return folder


_PREPARED: dict[tuple[str, str, bool], RunFolder] = {}
"""Folders prepared in this process and not yet asked for again: (path, sha256, resume)."""


def is_run_folder(path: Path) -> bool:
    return any((Path(path) / name).exists() for name in (*RUN_RECORD, "results.nc", "checkpoint"))


def check_new_run(path: Path, overwrite: bool) -> None:
    """A new run may start in ``path``: new, empty, or ``overwrite`` of what is there."""
    if not path.exists():
        return
    if not path.is_dir():
        raise RunFolderError(f"{path} is a file, not a run folder", "choose another --out")
    if overwrite or not any(path.iterdir()):
        return
    if is_run_folder(path):
        raise RunFolderError(f"{path} holds a run already",
                             "continue it with --resume, replace it with --overwrite, "
                             "or choose another --out")
    names = ", ".join(sorted(p.name for p in path.iterdir())[:5])
    raise RunFolderError(f"{path} is not empty and not a run folder ({names})",
                         "choose a new or empty --out (--overwrite writes the run beside "
                         "these files)")


def check_resumable(path: Path, text: str) -> None:
    """``path`` holds a checkpoint of a run of the scene ``text``."""
    if not (path / "checkpoint" / "state.npz").exists():
        why = "the folder does not exist" if not path.exists() else "no checkpoint/state.npz"
        raise RunFolderError(f"--resume: no checkpoint in {path} ({why})",
                             "start the run without --resume (--overwrite replaces a run)")
    stored = stored_scene(path)
    if stored is None:
        raise RunFolderError(f"--resume: {path} has no run.json or scene.toml",
                             "it is not a run folder of femxdem; start a new run elsewhere")
    differ = scene_differences(stored, text)
    if differ:
        raise RunFolderError(
            f"--resume: {path} was run with another scene: {'; '.join(differ)}",
            f"resume with the run's own scene (femxdem run {path / 'scene.toml'} --resume "
            f"--out {path}) or start a new run in another --out")


def stored_scene(path: Path) -> str | None:
    """The scene text a run folder started with (run.json; scene.toml of older runs)."""
    record, toml = path / "run.json", path / "scene.toml"
    if record.exists():
        try:
            data = json.loads(record.read_text())
            text = data["scene"]
        except (ValueError, KeyError, TypeError):
            raise RunFolderError(f"{record} is damaged (not the JSON a run writes)",
                                 "start a new run in another --out") from None
        if scene_sha256(text) != data.get("scene_sha256"):
            raise RunFolderError(f"{record}: the scene does not match its sha256",
                                 "the file was edited; start a new run in another --out")
        return text
    return toml.read_text() if toml.exists() else None


def scene_differences(stored: str, now: str) -> list[str]:
    """``[section].key: old in the run, new now`` for every key that differs (beyond
    RESUME_MAY_DIFFER)."""
    return table_differences(tomllib.loads(read_today(stored)), tomllib.loads(now),
                             RESUME_MAY_DIFFER)


def read_today(text: str) -> str:
    """A stored scene as today's code validates it: keys added since the run started take
    their defaults (which keep the old behaviour), and a key whose default changed since
    takes the old one (coupled.scene.CHANGED_DEFAULTS), so neither counts as a difference."""
    from coupled.scene import stored_scene_from_text
    try:
        return stored_scene_from_text(text).to_toml()
    except Exception:   # refused today: compared as it was written
        return text


def table_differences(old: dict, new: dict, skip=(), where: str = "in the run") -> list[str]:
    """``[section].key: old <where>, new now`` for every key of two {section: {key: value}}
    tables that differs, but the ``section.key`` names in ``skip``."""
    out = []
    for sec in sorted(set(old) | set(new)):
        a, b = old.get(sec, {}), new.get(sec, {})
        for key in sorted(set(a) | set(b)):
            if f"{sec}.{key}" in skip or a.get(key) == b.get(key):
                continue
            out.append(f"[{sec}].{key}: {a.get(key)!r} {where}, {b.get(key)!r} now")
    return out


def remove_run_files(path: Path) -> None:
    """Remove what a run writes (RUN_OUTPUTS, RUN_RECORD) from ``path``, nothing else."""
    for name in (*RUN_OUTPUTS, *RUN_RECORD):
        p = path / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()


def source_version() -> dict:
    """The femxdem source a run was made with: the git commit of the checkout this package
    is imported from and whether tracked files differ from it (None for both outside a git
    checkout), so that two runs that differ can be told apart by their code."""
    root = str(Path(__file__).resolve().parents[1])

    def git(*args):
        return subprocess.run(["git", "-C", root, *args], capture_output=True, text=True,
                              timeout=30, check=True).stdout.strip()
    try:
        return {"commit": git("rev-parse", "HEAD"),
                "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def _write_record(path: Path, text: str) -> None:
    record = {"scene_sha256": scene_sha256(text), "scene": text}
    _write_atomically(path / "scene.toml", text)
    _write_atomically(path / "run.json", json.dumps(record, indent=1))


def _write_atomically(target: Path, text: str) -> None:
    tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")
    with writing(target):
        tmp.write_text(text)
    os.replace(tmp, target)


def _acquire_lock(path: Path):
    """An exclusive flock on ``path/run.lock``, held until this process ends."""
    f = open(path / LOCK, "a")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise RunFolderError(f"{path} is in use by another femxdem run",
                             "wait for it to end or choose another --out") from None
    return f


# ------------------------------------------------------------------ outputs in general
def _nearest_existing(path: Path) -> Path:
    """The deepest existing folder of ``path`` (as written: relative stays relative)."""
    p = Path(path)
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_parent(path, flag: str = "--out") -> None:
    """``path``'s folder exists, or may be made: missing folders are created only below the
    current directory (never at the file-system root by a mistyped absolute path)."""
    path = Path(path)
    existing = _nearest_existing(path.parent)
    if not existing.is_dir():
        raise UserError(f"{flag} {path}: {existing} is a file, not a folder",
                        f"choose another {flag}")
    parent = Path(os.path.abspath(path)).parent
    if parent.exists() or _below(parent, Path.cwd()):
        return
    raise UserError(f"{flag} {path}: folder {parent} does not exist",
                    "create it first (femxdem creates missing folders only below the "
                    "current directory)")


def _below(path: Path, folder: Path) -> bool:
    return Path(os.path.realpath(_nearest_existing(path))).is_relative_to(
        os.path.realpath(folder))


def check_writable(folder, flag: str = "--out") -> None:
    """A file can be created in the existing ``folder`` (tried: permission bits, immutable
    flags, read-only mounts and a full disk all show only then)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"{flag} {folder} is a file, not a folder", f"choose another {flag}")
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".femxdem-write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UserError(f"cannot write in {folder} ({_why(exc)})",
                        f"choose another {flag} or make it writable") from None


def _why(exc: OSError) -> str:
    return {errno.EROFS: "read-only file system", errno.ENOSPC: "disk full",
            errno.EPERM: "not permitted: immutable?", errno.EACCES: "permission denied"
            }.get(exc.errno, exc.strerror or str(exc))


def check_new_output(path, overwrite: bool, what: str, flag: str = "--out",
                     own_names: tuple[str, ...] | None = None) -> None:
    """``path`` may be written: new, empty, or ``overwrite`` of a previous output; and its
    folder may be written in. ``own_names`` given: the output is a folder, which may be
    replaced only while it holds nothing but those names; otherwise it is a file."""
    path = Path(path)
    is_folder = own_names is not None
    if path.exists() and path.is_dir() != is_folder:
        raise UserError(f"{flag} {path} is a {'file' if is_folder else 'folder'}, not {what}",
                        f"choose another {flag}")
    if is_folder and path.exists():
        foreign = sorted(p.name for p in path.iterdir() if p.name not in own_names)
        if foreign:
            raise UserError(f"{flag} {path} holds files that are not {what} "
                            f"({', '.join(foreign[:5])})", f"choose a new or empty {flag}")
    exists = path.exists() and (not is_folder or any(path.iterdir()))
    if exists and not overwrite:
        raise UserError(f"{flag} {path} exists already ({what})",
                        f"replace it with --overwrite or choose another {flag}")
    check_parent(path, flag)
    check_writable(_nearest_existing(path.parent), flag)


def require_run(path, needs=("results.nc",), what: str = "run folder") -> Path:
    """An existing run folder holding ``needs``; UserError naming what is missing."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"{what} {path} not found", "check the path")
    if not path.is_dir():
        raise UserError(f"{path} is a file, not a {what}", "give the folder of a femxdem run")
    missing = [n for n in needs if not (path / n).exists()]
    if missing:
        raise UserError(f"{path} is not a finished run folder (no {', '.join(missing)})",
                        "give the folder of a completed `femxdem run`")
    return path


class AtomicFolder:
    """Write a folder beside ``target`` and rename it into place on success; on failure
    the half-written folder is removed and ``target`` is as it was::

        with AtomicFolder(out) as tmp:
            (tmp / "report.md").write_text(...)
    """

    def __init__(self, target):
        self.target = Path(target)
        self.tmp = self.target.with_name(f".{self.target.name}.tmp-{os.getpid()}")

    def __enter__(self) -> Path:
        self.target.parent.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(self.tmp, ignore_errors=True)
        self.tmp.mkdir()
        return self.tmp

    def __exit__(self, kind, exc, tb):
        if kind is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        old = self.target.with_name(f".{self.target.name}.old-{os.getpid()}")
        if self.target.exists():
            os.replace(self.target, old)
        os.replace(self.tmp, self.target)
        shutil.rmtree(old, ignore_errors=True)
        return False
