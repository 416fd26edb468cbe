"""Atomic in-place updates of an HDF5 file through an undo journal.

HDF5 rewrites metadata and (for compressed datasets) whole chunks in place, so a process
killed in the middle of a write can leave committed rows unreadable. To make a commit
all-or-nothing, the writer opens the file through :class:`JournaledFile` (h5py's
``fileobj`` driver): before any byte below the file's size at session start is
overwritten, its old content is appended to ``<file>.journal``. When the session is closed
the journal is deleted; that deletion is the commit point.

If a journal exists, a session was interrupted: :func:`rollback` restores the old bytes and
truncates to the old size (idempotent, so it may itself be interrupted), and
:class:`RolledBackView` gives readers the pre-session file without modifying anything.

Journal layout: ``MAGIC`` (8 bytes), original size (u64), then entries
``offset (u64), length (u64), crc32 (u32), old bytes``. A truncated trailing entry is ignored:
its data write never started.
"""
from __future__ import annotations

import os
import struct
import zlib

MAGIC = b"FXDJRNL1"
_HEAD = struct.Struct("<8sQ")
_ENTRY = struct.Struct("<QQI")


def journal_path(path) -> str:
    """Where the undo journal of ``path`` lives."""
    return os.fspath(path) + ".journal"


def read_journal(jpath) -> tuple[int | None, list[tuple[int, bytes]]]:
    """(original size, [(offset, old bytes), ...]); size None if no byte was ever changed."""
    with open(jpath, "rb") as f:
        blob = f.read()
    if len(blob) < _HEAD.size:
        return None, []
    magic, size = _HEAD.unpack_from(blob, 0)
    if magic != MAGIC:
        raise OSError(f"{jpath}: not a femxdem journal")
    entries, pos = [], _HEAD.size
    while pos + _ENTRY.size <= len(blob):
        offset, length, crc = _ENTRY.unpack_from(blob, pos)
        data = blob[pos + _ENTRY.size: pos + _ENTRY.size + length]
        if len(data) < length or zlib.crc32(data) != crc:
            break  # entry cut by the kill: its data write never happened
        entries.append((offset, data))
        pos += _ENTRY.size + length
    return size, entries


def rollback(path, durable: bool = False) -> bool:
    """Undo an interrupted session of ``path``; True if there was one."""
    jpath = journal_path(path)
    if not os.path.exists(jpath):
        return False
    size, entries = read_journal(jpath)
    if size is not None and os.path.exists(path):
        fd = os.open(path, os.O_RDWR)
        try:
            for offset, data in reversed(entries):
                os.pwrite(fd, data, offset)
            os.ftruncate(fd, size)
            if durable:
                os.fsync(fd)
        finally:
            os.close(fd)
    os.remove(jpath)
    return True


class _PositionalFile:
    """The file-object protocol h5py's fileobj driver needs, over pread/pwrite."""

    def __init__(self):
        self._pos = 0

    def seek(self, offset, whence=os.SEEK_SET):
        if whence == os.SEEK_SET:
            self._pos = offset
        elif whence == os.SEEK_CUR:
            self._pos += offset
        else:
            self._pos = self._size() + offset
        return self._pos

    def tell(self):
        return self._pos

    def readable(self):
        return True

    def seekable(self):
        return True

    def read(self, n=-1):
        if n is None or n < 0:
            n = max(0, self._size() - self._pos)
        buf = bytearray(n)
        got = self.readinto(buf)
        return bytes(buf[:got])


class JournaledFile(_PositionalFile):
    """Read-write file whose overwrites of pre-existing bytes are journaled first."""

    def __init__(self, path, durable: bool = False):
        super().__init__()
        self.path = os.fspath(path)
        self.durable = durable
        self._fd = os.open(self.path, os.O_RDWR)
        self._orig_size = os.fstat(self._fd).st_size
        self._jfd = os.open(journal_path(self.path), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        os.write(self._jfd, _HEAD.pack(MAGIC, self._orig_size))
        self._saved: set[tuple[int, int]] = set()
        self.closed = False

    def _size(self):
        return os.fstat(self._fd).st_size

    def writable(self):
        return True

    def _save(self, start, end):
        """Journal the current bytes of [start, end) ∩ [0, original size)."""
        end = min(end, self._orig_size)
        if start >= end or (start, end) in self._saved:
            return
        old = os.pread(self._fd, end - start, start)
        if len(old) < end - start:  # file was truncated below its original size earlier
            end = start + len(old)
            if not old:
                return
        os.write(self._jfd, _ENTRY.pack(start, len(old), zlib.crc32(old)) + old)
        if self.durable:
            os.fsync(self._jfd)
        self._saved.add((start, end))

    def readinto(self, buf):
        data = os.pread(self._fd, len(buf), self._pos)
        buf[: len(data)] = data
        self._pos += len(data)
        return len(data)

    def write(self, data):
        data = memoryview(data).cast("B")
        self._save(self._pos, self._pos + len(data))
        done = 0
        while done < len(data):
            done += os.pwrite(self._fd, data[done:], self._pos + done)
        self._pos += len(data)
        return len(data)

    def truncate(self, size=None):
        size = self._pos if size is None else size
        self._save(size, self._size())
        os.ftruncate(self._fd, size)
        return size

    def flush(self):
        pass

    def close(self, commit: bool = True):
        """Close; ``commit`` deletes the journal (the commit point), else rolls back."""
        if self.closed:
            return
        self.closed = True
        if self.durable:
            os.fsync(self._fd)
        os.close(self._fd)
        os.close(self._jfd)
        if commit:
            os.remove(journal_path(self.path))
        else:
            rollback(self.path, self.durable)


class RolledBackView(_PositionalFile):
    """Read-only view of a file as it was before its interrupted session."""

    def __init__(self, path):
        super().__init__()
        self.path = os.fspath(path)
        self._fd = os.open(self.path, os.O_RDONLY)
        size, entries = read_journal(journal_path(self.path))
        self._orig_size = os.fstat(self._fd).st_size if size is None else size
        self._entries = entries
        self.closed = False

    def _size(self):
        return self._orig_size

    def writable(self):
        return False

    def readinto(self, buf):
        n = max(0, min(len(buf), self._orig_size - self._pos))
        start, end = self._pos, self._pos + n
        data = bytearray(os.pread(self._fd, n, start).ljust(n, b"\0"))
        for offset, old in reversed(self._entries):  # earliest entry (the original) wins
            lo, hi = max(start, offset), min(end, offset + len(old))
            if lo < hi:
                data[lo - start: hi - start] = old[lo - offset: hi - offset]
        buf[:n] = data
        self._pos = end
        return n

    def flush(self):
        pass

    def close(self):
        if not self.closed:
            self.closed = True
            os.close(self._fd)
