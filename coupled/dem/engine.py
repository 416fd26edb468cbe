"""The RVE engine: the only module of femxdem that touches YADE and its global ``Omega``.

Each :class:`RVE` is one periodic packing held resident in this process as one YADE scene
(YADE's multi-scene support), so that several RVEs live side by side in a worker. Everything
it returns is plain numpy or small dataclasses; nothing outside this module imports YADE.

Physics (Guo & Zhao 2016, section 2.2 and Table 1): linear contact law with
k_n = E_c r*, k_t = ν_c k_n (eq. 10; YADE's ``Ip2_FrictMat_FrictMat_FrictPhys`` with
``young=E_c, poisson=ν_c``), Coulomb friction (eq. 12), local non-viscous damping α (eq. 13).
"""
from __future__ import annotations

import glob
import dataclasses
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg

from .homogenization import ContactSet, fabric_anisotropy, mean_rotation, symmetric, void_ratio

# --------------------------------------------------------------------------- YADE import

def _yade_python_dir() -> str:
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


_Y = None  # namespace of YADE classes, filled by _yade()


def _yade():
    """Import YADE once (single-threaded unless the caller chose otherwise)."""
    global _Y
    if _Y is None:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        path = _yade_python_dir()
        if path not in sys.path:
            sys.path.append(path)
        # YADE's boot runs `__builtins__.name = ...` in __main__'s namespace, where a
        # spawned worker (multiprocessing) has the builtins dict instead of the module
        import builtins
        main = sys.modules.get("__main__")
        if main is not None and not isinstance(getattr(main, "__builtins__", builtins), type(builtins)):
            main.__builtins__ = builtins
        import yade  # noqa: F401  (boots YADE)
        from yade import pack, utils, wrapper
        from yade.minieigenHP import Matrix3, Vector3

        class _NS:
            pass
        ns = _NS()
        ns.O, ns.pack, ns.utils, ns.w = wrapper.Omega(), pack, utils, wrapper
        ns.Matrix3, ns.Vector3 = Matrix3, Vector3
        _Y = ns
    return _Y


# --------------------------------------------------------------------------- parameters

@dataclass(frozen=True)
class ContactModel:
    """Table 1 of the paper: contact and integration parameters of every particle."""

    young: float = 6.0e8        # E_c, Pa (k_n = E_c r*)
    poisson: float = 0.8        # ν_c = k_t / k_n
    friction: float = 0.5       # φ, rad
    density: float = 2.65e5     # ρ_p, kg/m³ (scaled ×100 as in the paper)
    damping: float = 0.1        # α, local damping
    timestep_safety: float = 0.5  # dt = safety × P-wave critical step
    # rolling resistance (not in the paper; effects.rolling_resistance): the rolling moment
    # is elastic with k_r = α_r k_s r₁r₂ up to η_r |f_n| r̄ (YADE's CohFrictMat moment law);
    # η_r = 0 keeps the paper's Cundall–Strack law and its engines
    rolling_friction: float = 0.0   # η_r
    rolling_stiffness: float = 1.0  # α_r

    def __post_init__(self):
        _check_positive("rve.young", self.young)
        _check_positive("rve.density", self.density)
        _check_range("rve.poisson", self.poisson, 0.0, 10.0)
        _check_range("rve.friction", self.friction, 0.0, math.pi / 2)
        _check_range("rve.damping", self.damping, 0.0, 0.99)
        _check_range("rve.timestep_safety", self.timestep_safety, 1e-3, 1.0)
        _check_range("effects.rolling_resistance", self.rolling_friction, 0.0, 10.0)
        _check_positive("effects.rolling_stiffness", self.rolling_stiffness)

    @property
    def rolling(self) -> bool:
        return self.rolling_friction > 0.0

    def key_fields(self) -> dict:
        """The fields that name a packing (rolling ones only when on: older caches stay valid)."""
        d = dataclasses.asdict(self)
        if not self.rolling:
            d.pop("rolling_friction")
            d.pop("rolling_stiffness")
        return d


def _check_positive(name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def _check_range(name, value, lo, hi):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{name} must be a number in [{lo}, {hi}], got {value!r}")


DIAGNOSTICS = ("void_ratio", "fabric", "fabric_anisotropy", "mean_rotation",
               "coordination_number", "unbalanced_force", "contacts")


def check_diagnostics(names) -> tuple[str, ...]:
    """Refuse unknown diagnostic names, naming the allowed ones."""
    names = tuple(names)
    unknown = [n for n in names if n not in DIAGNOSTICS]
    if unknown:
        raise ValueError(f"unknown diagnostics {unknown}; allowed: {list(DIAGNOSTICS)}")
    return names


@dataclass
class SolveResult:
    """What one RVE solve returns: stress (symmetrized eq. 6), tangent (eq. 9), diagnostics."""

    stress: np.ndarray
    tangent: np.ndarray
    dem_steps: int
    seconds: float              # the whole solve: stepping, homogenization, diagnostics
    step_seconds: float = 0.0   # DEM stepping alone
    diagnostics: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- scenes

_free_scenes: list[int] = []
_used_scenes: set[int] = set()
_mark_counter = [0]


def _acquire_scene() -> int:
    """A YADE scene slot for a new RVE (scene 0 first, then added or recycled ones)."""
    O = _yade().O
    if _free_scenes:
        idx = _free_scenes.pop()
    elif 0 not in _used_scenes:
        idx = 0
    else:
        idx = O.addScene()
    _used_scenes.add(idx)
    O.switchToScene(idx)
    O.resetThisScene()
    return idx


def _release_scene(idx: int) -> None:
    O = _yade().O
    O.switchToScene(idx)
    O.resetThisScene()
    _used_scenes.discard(idx)
    _free_scenes.append(idx)


_PAIRS = [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]  # YADE's Voigt order
_VOIGT = np.zeros((3, 3), int)
for _a, (_i, _j) in enumerate(_PAIRS):
    _VOIGT[_i, _j] = _VOIGT[_j, _i] = _a
_ROW = np.broadcast_to(_VOIGT[:, :, None, None], (3, 3, 3, 3))
_COL = np.broadcast_to(_VOIGT[None, None, :, :], (3, 3, 3, 3))
_UPPER = (np.minimum(_ROW, _COL), np.maximum(_ROW, _COL))


def _voigt_upper_to_full(m6) -> np.ndarray:
    """YADE's 6×6 (xx, yy, zz, yz, xz, xy; upper triangle filled) → 3×3×3×3 with symmetries."""
    m = np.array([[m6[i, j] for j in range(6)] for i in range(6)])
    return m[_UPPER]


def _matrix3(a) -> "object":
    y = _yade()
    a = np.asarray(a, dtype=float)
    return y.Matrix3(*a.reshape(-1).tolist())


def _array3(m) -> np.ndarray:
    return np.array([[m[i, j] for j in range(3)] for i in range(3)], dtype=float)


STEPPING_SECONDS = [0.0]  # wall time spent in DEM stepping by this process (for timings)


def _advance(O, n: int) -> None:
    """n DEM steps. ``O.run(n, True)`` waits in 40 ms ticks (measured: 1 to 100 steps all take
    40 ms), so short runs step from Python (~9 µs per step more) and long ones use run()."""
    t0 = time.perf_counter()
    try:
        _advance_untimed(O, n)
    finally:
        STEPPING_SECONDS[0] += time.perf_counter() - t0


def _advance_untimed(O, n: int) -> None:
    if n > 4000:
        O.run(int(n), True)
    else:
        step = O.step
        for _ in range(int(n)):
            step()


def steps_for_increment(grad_du: np.ndarray, steps_per_strain: float, min_steps: int) -> int:
    """ns = max(n_min, ⌈steps_per_strain · max|∇Δu|⌉), the authors' rule (simDEM.shear3D)."""
    return max(int(min_steps), int(math.ceil(steps_per_strain * float(np.max(np.abs(grad_du))))))


def matrix_root_increment(g: np.ndarray, n: int) -> np.ndarray:
    """A with (I + A)^n = I + g: exp(log(I + g)/n) − I by series for the small increments of a
    load step (scipy's fractional_matrix_power costs ~2 ms; this ~20 µs), scipy otherwise."""
    norm = np.abs(g).sum(axis=1).max()
    if norm >= 0.3:
        return scipy.linalg.fractional_matrix_power(np.eye(3) + g, 1.0 / n).real - np.eye(3)
    log, term, k = np.zeros((3, 3)), np.eye(3), 1
    while True:  # log(I + g) = Σ (−1)^{k+1} g^k / k
        term = term @ g
        add = term / k if k % 2 else -term / k
        log += add
        if np.abs(add).max() < 1e-19 or k > 60:
            break
        k += 1
    a = log / n
    out, term, k = np.zeros((3, 3)), np.eye(3), 1
    while True:  # exp(a) − I = Σ a^k / k!
        term = term @ a / k
        out += term
        if np.abs(term).max() < 1e-19 or k > 30:
            break
        k += 1
    return out


def _check_increment(grad_du) -> np.ndarray:
    g = np.asarray(grad_du, dtype=float)
    if g.shape != (3, 3):
        raise ValueError(f"grad_du must be a 3×3 displacement-gradient increment, got shape {g.shape}")
    if not np.all(np.isfinite(g)):
        raise ValueError(f"grad_du must be finite, got {g.tolist()}")
    if np.linalg.det(np.eye(3) + g) <= 0:
        raise ValueError("grad_du inverts the cell: det(I + grad_du) <= 0")
    return g


class RVE:
    """One periodic packing resident in this process (one YADE scene).

    ``apply_increment`` deforms the periodic cell by a full displacement-gradient increment
    ∇Δu (rotation included) over ns DEM steps, with a constant cell velocity gradient chosen
    so that the cell ends exactly at (I + ∇Δu)·h₀; ``stress``/``tangent`` homogenize (eqs. 6, 9).
    """

    def __init__(self, packing_file: str | os.PathLike, *, steps_per_strain: float = 1e5,
                 min_steps: int = 2, label: str = ""):
        _check_positive("steps_per_strain", steps_per_strain)
        if int(min_steps) < 1:
            raise ValueError(f"min_steps must be >= 1, got {min_steps!r}")
        path = Path(packing_file)
        if not path.exists():
            raise FileNotFoundError(f"RVE packing file not found: {path}")
        y = _yade()
        self._scene = _acquire_scene()
        y.O.load(str(path))
        self.steps_per_strain = float(steps_per_strain)
        self.min_steps = int(min_steps)
        self.label = label or path.stem
        _mark_counter[0] += 1
        self._mark = f"femxdem-rve-{os.getpid()}-{_mark_counter[0]}"
        self._has_checkpoint = False
        self._radii = None
        self.closed = False

    # -- scene handling
    def _activate(self):
        if self.closed:
            raise RuntimeError(f"RVE {self.label} is closed")
        O = _yade().O
        if O.thisScene != self._scene:
            O.switchToScene(self._scene)
        return O

    def close(self):
        if not self.closed:
            _release_scene(self._scene)
            self.closed = True

    # -- state in memory
    def checkpoint(self) -> None:
        """Keep the current state in memory (YADE ``saveTmp``) as the start-of-step state."""
        self._activate().saveTmp(self._mark, quiet=True)
        self._has_checkpoint = True

    def restore(self) -> None:
        """Return to the last checkpoint (YADE ``loadTmp``)."""
        if not self._has_checkpoint:
            raise RuntimeError(f"RVE {self.label}: restore() before any checkpoint()")
        self._activate().loadTmp(self._mark, quiet=True)

    def to_bytes(self) -> bytes:
        """The whole scene serialized (the authors' transport: ``sceneToString``)."""
        return bytes(self._activate().sceneToString())

    def from_bytes(self, data: bytes) -> None:
        self._activate().stringToScene(data)
        self._radii = None

    def load_file(self, path: str | os.PathLike) -> None:
        """Replace this RVE's state by a saved packing or RVE state file."""
        self._activate().load(str(path))
        self._has_checkpoint = False
        self._radii = None

    def save(self, path: str | os.PathLike) -> None:
        self._activate().save(str(path))

    # -- deformation
    def apply_increment(self, grad_du) -> int:
        """Deform the cell by ∇Δu over ns steps (the RVE's boundary condition, Fig. 1)."""
        g = _check_increment(grad_du)
        O = self._activate()
        ns = steps_for_increment(g, self.steps_per_strain, self.min_steps)
        # (I + L dt)^ns = I + ∇Δu exactly, since YADE updates h ← (I + L dt) h each step
        step_map = matrix_root_increment(g, ns)
        O.cell.velGrad = _matrix3(step_map / O.dt)
        _advance(O, ns)
        # YADE's cell integrates the velocity gradient one step late (measured: after ns steps
        # the cell has moved (ns-1)/ns of the way; one step with L = 0 completes it exactly)
        O.cell.velGrad = _yade().Matrix3.Zero
        _advance(O, 1)
        return ns + 1

    def solve(self, grad_du, diagnostics=()) -> SolveResult:
        """Apply ∇Δu and return stress, tangent and the diagnostics asked for."""
        t0 = time.perf_counter()
        ns = self.apply_increment(grad_du)
        t1 = time.perf_counter()
        stress, tangent = self.stress_and_tangent()
        diag = self.diagnostics(diagnostics)
        return SolveResult(stress, tangent, ns, time.perf_counter() - t0, t1 - t0, diag)

    def run_steps(self, n: int) -> None:
        """Relax n DEM steps with the cell held fixed."""
        _advance(self._activate(), n)

    # -- homogenized response
    def stress_and_tangent(self) -> tuple[np.ndarray, np.ndarray]:
        """Symmetrized Love stress (eq. 6) and tangent (eq. 9) from YADE's C++ contact loop."""
        self._activate()
        s, t6 = _yade().utils.getStressAndTangent(symmetry=True)
        return symmetric(_array3(s)), _voigt_upper_to_full(t6)

    def love_stress_yade(self) -> np.ndarray:
        """YADE's own homogenized stress (``utils.getStress``), not symmetrized."""
        self._activate()
        return _array3(_yade().utils.getStress())

    def yade_stress_and_tangent_raw(self) -> tuple[np.ndarray, np.ndarray]:
        """YADE's ``getStressAndTangent`` output as returned: 3×3 stress and 6×6 upper triangle."""
        self._activate()
        s, t6 = _yade().utils.getStressAndTangent(symmetry=True)
        return _array3(s), np.array([[t6[i, j] for j in range(6)] for i in range(6)])

    def contacts(self) -> ContactSet:
        """The real contacts as numpy arrays (branch as in Shop::getStressAndTangent)."""
        O = self._activate()
        h = _array3(O.cell.hSize)
        pos = {b.id: np.array(b.state.pos) for b in O.bodies}
        rows = []
        for i in O.interactions:
            if not i.isReal:
                continue
            cd = np.array([i.cellDist[0], i.cellDist[1], i.cellDist[2]], dtype=float)
            branch = pos[i.id1] - pos[i.id2] - h @ cd
            rows.append((branch, np.array(i.geom.normal), np.array(i.phys.normalForce),
                         np.array(i.phys.shearForce), i.phys.kn, i.phys.ks, (i.id1, i.id2)))
        if not rows:
            z3 = np.zeros((0, 3))
            return ContactSet(z3, z3, z3, z3, np.zeros(0), np.zeros(0), np.zeros((0, 2), int))
        b, n, fn, fs, kn, ks, ids = zip(*rows)
        return ContactSet(np.array(b), np.array(n), np.array(fn), np.array(fs),
                          np.array(kn, float), np.array(ks, float), np.array(ids, int))

    @property
    def volume(self) -> float:
        return float(abs(self._activate().cell.hSize.determinant()))

    @property
    def cell(self) -> np.ndarray:
        """Current periodic cell h (columns are the cell vectors), m."""
        return _array3(self._activate().cell.hSize)

    @property
    def n_particles(self) -> int:
        return len(self._activate().bodies)

    @property
    def radii(self) -> np.ndarray:
        if self._radii is None:  # radii never change: read them once
            self._radii = np.array([b.shape.radius for b in self._activate().bodies])
        return self._radii

    @property
    def dt(self) -> float:
        return float(self._activate().dt)

    @property
    def iteration(self) -> int:
        return int(self._activate().iter)

    def engine_names(self) -> list[str]:
        """Class names of the scene's engines (to check that only requested physics runs)."""
        return [e.__class__.__name__ for e in self._activate().engines]

    def positions(self) -> np.ndarray:
        """Particle centres (n, 3), m, in the order of the bodies."""
        return np.array([b.state.pos for b in self._activate().bodies], float)

    def contact_functors(self) -> list[str]:
        """Class names of the geometry, physics and law functors of the contact loop."""
        loop = next(e for e in self._activate().engines if type(e).__name__ == "InteractionLoop")
        return [type(f).__name__ for d in (loop.geomDispatcher, loop.physDispatcher,
                                           loop.lawDispatcher) for f in d.functors]

    def unbalanced_force(self) -> float:
        self._activate()
        return float(_yade().utils.unbalancedForce())

    def particle_rotations(self) -> np.ndarray:
        """Accumulated rotation vector of every particle since its reference orientation."""
        O = self._activate()
        return np.array([np.array(b.state.rot()) for b in O.bodies])

    def diagnostics(self, names=()) -> dict:
        """Only the diagnostics named (see :data:`DIAGNOSTICS`); nothing else is computed."""
        names = check_diagnostics(names)
        if not names:
            return {}
        out = {}
        y = _yade()
        self._activate()
        if "void_ratio" in names:
            out["void_ratio"] = float(void_ratio(self.volume, self.radii))
        if "fabric" in names or "fabric_anisotropy" in names:
            # eq. 14 over the real contacts, by YADE's C++ loop (tested against fabric_tensor)
            phi = _array3(y.utils.fabricTensor(splitTensor=False)[0])
            if "fabric" in names:
                out["fabric"] = phi
            if "fabric_anisotropy" in names:
                out["fabric_anisotropy"] = float(fabric_anisotropy(phi))
        if "mean_rotation" in names:
            out["mean_rotation"] = mean_rotation(self.particle_rotations())
        if "coordination_number" in names:
            out["coordination_number"] = float(y.utils.avgNumInteractions())
        if "unbalanced_force" in names:
            out["unbalanced_force"] = self.unbalanced_force()
        if "contacts" in names:
            out["contacts"] = self.contacts()
        return out

    # -- stress-controlled paths (pure-DEM element tests)
    def mixed_control(self, stress_goal, strain_goal, stress_mask: tuple[bool, bool, bool],
                      max_strain_rate: float, callback=None, every: int = 100,
                      max_steps: int = 10_000_000) -> int:
        """Drive the cell's diagonal: axes in ``stress_mask`` held at ``stress_goal`` (Pa,
        tension positive), the others taken to the log strain ``strain_goal`` at
        ``max_strain_rate`` (1/s). YADE's ``PeriTriaxController`` does the servo.
        ``callback(rve)`` runs every ``every`` steps. Returns the DEM steps taken."""
        y = _yade()
        O = self._activate()
        goal = [stress_goal[i] if stress_mask[i] else strain_goal[i] for i in range(3)]
        mask = sum(1 << i for i in range(3) if stress_mask[i])
        ctrl = y.w.PeriTriaxController(
            dynCell=True, goal=y.Vector3(*goal), stressMask=mask, relStressTol=1e-3,
            maxUnbalanced=1.0,
            # stress-controlled axes may need to move faster than the driven one (dilation)
            maxStrainRate=y.Vector3(*[10 * max_strain_rate if m else max_strain_rate
                                      for m in stress_mask]),
            label="femxdem_mixed", doneHook="")
        # a light cell follows the lateral stress closely: with YADE's default mass the
        # confining stress drifts ~8% in a fast CTC, with 0.4% of the grains' mass ~0.5%
        ctrl.mass = 0.004 * sum(b.state.mass for b in O.bodies)
        engines = list(O.engines)
        O.engines = engines[:-1] + [ctrl] + engines[-1:]
        steps = 0
        try:
            target = np.array(strain_goal, float)
            while steps < max_steps:
                _advance(O, every)
                steps += every
                if callback is not None:
                    callback(self)
                f = self.cell_strain_log()
                free = [i for i in range(3) if not stress_mask[i]]
                if all(abs(f[i] - target[i]) < 1e-12 + max_strain_rate * O.dt for i in free):
                    break
        finally:
            O.engines = engines
            O.cell.velGrad = y.Matrix3.Zero
        return steps

    def cell_strain_log(self) -> np.ndarray:
        """Diagonal log strain of the cell since the packing's reference, ln F_ii."""
        trsf = _array3(self._activate().cell.trsf)
        return np.log(np.diag(trsf))

    def cell_deformation(self) -> np.ndarray:
        """Deformation gradient F of the cell since the packing's reference (cell.trsf)."""
        return _array3(self._activate().cell.trsf)


# --------------------------------------------------------------------------- consolidation

@dataclass
class ConsolidationResult:
    void_ratio: float
    pressure: float
    unbalanced_force: float
    dem_steps: int
    seconds: float
    consolidation_friction: float
    shear_stress_ratio: float  # max |σ_ij, i≠j| / p after consolidation


def consolidate(out_file: str | os.PathLike, *, radii: np.ndarray, seed: int, pressure: float,
                consolidation_friction: float, model: ContactModel, strain_rate: float = 0.2,
                unbalanced_tol: float = 0.01, stress_tol: float = 1e-3,
                max_steps: int = 2_000_000, initial_porosity: float = 0.75,
                log=None) -> ConsolidationResult:
    """Isotropic consolidation of a periodic cloud to p₀ (the RVE preparation of section 3).

    A random cloud of spheres with the given ``radii`` (placed with ``seed``) is compressed by
    ``PeriTriaxController`` with the contact friction set to ``consolidation_friction``
    (low → dense, high → loose); at p₀ the friction is raised to φ of the contact model, the
    packing relaxes at p₀, and the state is saved with the cell's reference (trsf = I) and the
    particles' reference orientations reset.
    """
    y = _yade()
    idx = _acquire_scene()
    O = y.O
    t0 = time.perf_counter()
    try:
        O.periodic = True
        mat = _material(model, consolidation_friction)
        O.materials.append(mat)
        sp = y.pack.SpherePack()
        radii = np.asarray(radii, float)
        # cell large enough that the cloud starts loose (given porosity)
        vs = 4.0 / 3.0 * math.pi * float(np.sum(radii ** 3))
        L = (vs / (1.0 - initial_porosity)) ** (1.0 / 3.0)
        sp.cellSize = (L, L, L)
        rng = np.random.default_rng([seed, 2])
        placed = _place_spheres(radii, L, rng)
        for c, r in placed:
            sp.add(y.Vector3(*c), float(r))
        sp.toSimulation(material=mat)
        O.cell.hSize = _matrix3(np.eye(3) * L)
        O.dt = model.timestep_safety * y.utils.PWaveTimeStep()
        tri = y.w.PeriTriaxController(
            dynCell=True, goal=y.Vector3(-pressure, -pressure, -pressure), stressMask=7,
            relStressTol=stress_tol, maxUnbalanced=unbalanced_tol,
            maxStrainRate=y.Vector3(strain_rate, strain_rate, strain_rate), label="consolidation")
        engines = _engines(model)
        O.engines = engines[:3] + [tri] + engines[3:]
        steps = 0
        chunk = 1000
        phase = "compress"
        gas = True  # no load-bearing skeleton yet: compress fast, the rate only matters near jamming
        tri.maxStrainRate = y.Vector3(*([10 * strain_rate] * 3))
        while steps < max_steps:
            _advance(O, chunk)
            steps += chunk
            s = _array3(y.utils.getStress())
            p = -np.trace(s) / 3.0
            if gas and p > 1e-3 * pressure:
                gas = False
                tri.maxStrainRate = y.Vector3(strain_rate, strain_rate, strain_rate)
            unb = y.utils.unbalancedForce()
            ok = abs(p - pressure) <= stress_tol * 5 * pressure and unb <= unbalanced_tol and \
                np.max(np.abs(np.diag(s) + pressure)) <= 0.01 * pressure
            if log is not None and steps % 20000 == 0:
                log(f"  consolidation[{phase}] step {steps}: p={p:.0f} Pa "
                    f"e={void_ratio(abs(O.cell.hSize.determinant()), radii):.4f} unbalanced={unb:.3g}")
            if ok and phase == "compress":
                y.utils.setContactFriction(model.friction)
                mat.frictionAngle = model.friction
                phase = "relax"
                relax_start = steps
            elif ok and phase == "relax" and steps - relax_start >= 2 * chunk:
                break
        else:
            raise RuntimeError(
                f"consolidation did not reach p0={pressure} Pa with unbalanced force <= "
                f"{unbalanced_tol} in {max_steps} steps (last p={p:.0f} Pa, unbalanced={unb:.3g})")
        O.engines = _engines(model)
        O.cell.velGrad = y.Matrix3.Zero
        O.cell.trsf = y.Matrix3.Identity
        for b in O.bodies:
            b.state.vel = y.Vector3.Zero
            b.state.angVel = y.Vector3.Zero
            b.state.refPos = b.state.pos
            b.state.refOri = b.state.ori
        s = symmetric(_array3(y.utils.getStress()))
        p = float(-np.trace(s) / 3.0)
        e = float(void_ratio(abs(O.cell.hSize.determinant()), radii))
        off = np.abs(s - np.diag(np.diag(s))).max() / p
        unb = float(y.utils.unbalancedForce())
        O.save(str(out_file))
        return ConsolidationResult(e, p, unb, steps, time.perf_counter() - t0,
                                   consolidation_friction, float(off))
    finally:
        _release_scene(idx)


def _material(model: ContactModel, friction: float):
    w = _yade().w
    common = dict(young=model.young, poisson=model.poisson, frictionAngle=friction,
                  density=model.density, label="granular")
    if not model.rolling:
        return w.FrictMat(**common)
    return w.CohFrictMat(isCohesive=False, momentRotationLaw=True, etaRoll=model.rolling_friction,
                         alphaKr=model.rolling_stiffness, **common)


def _engines(model: ContactModel) -> list:
    """The engine list of a granular RVE: contact detection, contact law, integration
    (the paper's linear Cundall–Strack law; with rolling resistance, the moment law too)."""
    w = _yade().w
    if model.rolling:
        loop = w.InteractionLoop(
            [w.Ig2_Sphere_Sphere_ScGeom6D()], [w.Ip2_CohFrictMat_CohFrictMat_CohFrictPhys()],
            [w.Law2_ScGeom6D_CohFrictPhys_CohesionMoment(useIncrementalForm=True,
                                                        always_use_moment_law=True)])
    else:
        loop = w.InteractionLoop([w.Ig2_Sphere_Sphere_ScGeom()], [w.Ip2_FrictMat_FrictMat_FrictPhys()],
                                 [w.Law2_ScGeom_FrictPhys_CundallStrack()])
    return [w.ForceResetter(), w.InsertionSortCollider([w.Bo1_Sphere_Aabb()]), loop,
            w.NewtonIntegrator(damping=model.damping)]


def _place_spheres(radii: np.ndarray, L: float, rng: np.random.Generator) -> list:
    """Random non-overlapping placement in a periodic cube (largest first), deterministic."""
    order = np.argsort(-radii, kind="stable")
    centres = np.empty((len(radii), 3))
    placed_r = np.empty(len(radii))
    n = 0
    for idx in order:
        r = radii[idx]
        for _ in range(10000):
            c = rng.uniform(0.0, L, size=3)
            if n:
                d = centres[:n] - c
                d -= L * np.round(d / L)
                if np.any(np.einsum("ij,ij->i", d, d) < (placed_r[:n] + r) ** 2):
                    continue
            centres[n], placed_r[n] = c, r
            n += 1
            break
        else:
            raise RuntimeError("could not place the spheres of the initial cloud; "
                               "raise initial_porosity")
    return list(zip(centres[:n].tolist(), placed_r[:n].tolist()))
