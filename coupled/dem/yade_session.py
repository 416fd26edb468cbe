"""YADE in this process: finding and importing it, and its scenes. The ONLY module of femxdem
that touches YADE's global ``Omega``.

YADE keeps one ``Omega`` per process, holding several scenes (YADE's multi-scene support) of
which one is current. A :class:`Scene` is one of them, held by one user (an RVE, a
consolidation); every access through it first makes its scene the current one, so that
several RVEs can live side by side in a worker. YADE's classes come from :func:`yade`; the
functions of ``yade.utils`` act on the current scene, so they are reached through
:attr:`Scene.utils`.
"""
from __future__ import annotations

import glob
import itertools
import os
import subprocess
import sys

import numpy as np


def yade_python_dir() -> str:
    """Where Debian's ``libyade`` keeps YADE's Python modules (``yade-double/py``)."""
    env = os.environ.get("FEMXDEM_YADE_PATH")
    if env:
        return env
    found = sorted(glob.glob("/usr/lib/*/yade-double/py"))
    if found:
        return found[0]
    try:
        listing = subprocess.run(["dpkg", "-L", "libyade"], capture_output=True, text=True,
                                 check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        listing = []
    for line in listing:
        if line.endswith("yade-double/py"):
            return line
    raise ImportError("YADE's Python modules were not found: install Debian's `yade python3-yade` "
                      "(make install does it) or set FEMXDEM_YADE_PATH to its yade-double/py folder")


class _Yade:
    """YADE's Python layer without Omega: ``pack``, ``utils``, ``w`` (the wrapper's classes:
    engines, functors, materials), ``Matrix3``, ``Vector3``."""

    def __init__(self):
        from yade import pack, utils, wrapper
        from yade.minieigenHP import Matrix3, Vector3
        self.pack, self.utils, self.w = pack, utils, wrapper
        self.Matrix3, self.Vector3 = Matrix3, Vector3
        self._omega = wrapper.Omega()


_Y: _Yade | None = None


def yade() -> _Yade:
    """Import YADE once (single-threaded unless the caller chose otherwise)."""
    global _Y
    if _Y is None:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        path = yade_python_dir()
        if path not in sys.path:
            sys.path.append(path)
        # YADE's boot runs `__builtins__.name = ...` in __main__'s namespace, where a
        # spawned worker (multiprocessing) has the builtins dict instead of the module
        import builtins
        main = sys.modules.get("__main__")
        if main is not None and not isinstance(getattr(main, "__builtins__", builtins), type(builtins)):
            main.__builtins__ = builtins
        # YADE prints its "Using python version" banner at import: once per worker otherwise
        import contextlib
        import io
        with contextlib.redirect_stdout(io.StringIO()):
            import yade as _boot  # noqa: F401  (boots YADE)
        _Y = _Yade()
    return _Y


# ------------------------------------------------------------------ YADE values <-> numpy

def matrix3(a) -> object:
    """A 3×3 array as YADE's ``Matrix3``."""
    a = np.asarray(a, dtype=float)
    return yade().Matrix3(*a.reshape(-1).tolist())


def array3(m) -> np.ndarray:
    """YADE's ``Matrix3`` as a 3×3 array."""
    return np.array([[m[i, j] for j in range(3)] for i in range(3)], dtype=float)


def array6(m) -> np.ndarray:
    """YADE's ``Matrix6`` as a 6×6 array."""
    return np.array([[m[i, j] for j in range(6)] for i in range(6)])


# ------------------------------------------------------------------ scenes

# Omega's scenes are process-wide, so their bookkeeping is too: slots in use and slots
# released (reset, ready for the next Scene); saveTmp marks live in one process-wide map
_free_slots: list[int] = []
_used_slots: set[int] = set()
_marks = itertools.count(1)


def _omega_attribute(name: str, doc: str = "", writable: bool = False) -> property:
    """Omega's attribute ``name`` of the scene, read (or set) with that scene current."""
    def get(scene):
        return getattr(scene._omega(), name)

    def set_(scene, value):
        setattr(scene._omega(), name, value)
    return property(get, set_ if writable else None, doc=doc or f"Omega's ``{name}``")


class Scene:
    """One YADE scene of this process: an empty one on creation (scene 0 first, then added or
    recycled ones), reset and given back by :meth:`close`."""

    def __init__(self, label: str = ""):
        O = yade()._omega
        if _free_slots:
            idx = _free_slots.pop()
        elif 0 not in _used_slots:
            idx = 0
        else:
            idx = O.addScene()
        _used_slots.add(idx)
        O.switchToScene(idx)
        O.resetThisScene()
        self._slot, self.label, self.closed = idx, label, False
        self._mark = f"femxdem-scene-{os.getpid()}-{next(_marks)}"

    def _omega(self):
        """Omega, with this scene the current one."""
        if self.closed:
            raise RuntimeError(f"{self.label or 'scene'}: its YADE scene is closed")
        O = _Y._omega
        if O.thisScene != self._slot:
            O.switchToScene(self._slot)
        return O

    def close(self) -> None:
        if not self.closed:
            O = _Y._omega
            O.switchToScene(self._slot)
            O.resetThisScene()
            _used_slots.discard(self._slot)
            _free_slots.append(self._slot)
            self.closed = True

    # -- stepping
    def advance(self, n: int) -> None:
        """n DEM steps. ``O.run(n, True)`` waits in 40 ms ticks (measured: 1 to 100 steps all
        take 40 ms), so short runs step from Python (~9 µs per step more) and long ones use run()."""
        O = self._omega()
        if n > 4000:
            O.run(int(n), True)
        else:
            step = O.step
            for _ in range(int(n)):
                step()

    # -- whole state: files, memory, bytes
    def load(self, path) -> None:
        self._omega().load(str(path))

    def save(self, path) -> None:
        self._omega().save(str(path))

    def save_tmp(self) -> None:
        """Keep the state in memory (YADE ``saveTmp``, under this scene's own mark)."""
        self._omega().saveTmp(self._mark, quiet=True)

    def load_tmp(self) -> None:
        """Back to the state of the last :meth:`save_tmp` (YADE ``loadTmp``)."""
        self._omega().loadTmp(self._mark, quiet=True)

    def to_bytes(self) -> bytes:
        """The whole scene serialized (the authors' transport: ``sceneToString``)."""
        return bytes(self._omega().sceneToString())

    def from_bytes(self, data: bytes) -> None:
        self._omega().stringToScene(data)

    # -- the scene's parts (YADE objects, valid while this scene is current)
    cell = _omega_attribute("cell", "the periodic cell (``hSize``, ``trsf``, ``velGrad``)")
    bodies = _omega_attribute("bodies")
    interactions = _omega_attribute("interactions")
    materials = _omega_attribute("materials")
    engines = _omega_attribute("engines", "the engine list, run in order each step", True)
    dt = _omega_attribute("dt", "the DEM time step, s", True)
    periodic = _omega_attribute("periodic", "whether the cell is periodic", True)

    @property
    def iteration(self) -> int:
        return int(self._omega().iter)

    @property
    def utils(self):
        """``yade.utils``, whose functions then act on this scene."""
        self._omega()
        return _Y.utils

    def add_spheres(self, sphere_pack, material) -> None:
        """The spheres of a ``yade.pack.SpherePack`` as bodies of this scene."""
        self._omega()
        sphere_pack.toSimulation(material=material)

    def contact_count(self) -> int:
        """The real interactions (contacts) of this scene (YADE ``interactions.countReal``)."""
        return int(self._omega().interactions.countReal())
