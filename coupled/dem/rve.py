"""The RVE: one periodic packing resident in this process, deformed by ∇Δu and homogenized.

Each :class:`RVE` holds its packing as one YADE scene (:class:`~.yade_session.Scene`), so that
several RVEs live side by side in a worker. Everything it returns is plain numpy or small
dataclasses; YADE itself is reached only through :mod:`.yade_session`.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from data_schema.invariants import symmetric

from .homogenization import ContactSet, fabric_anisotropy, mean_rotation, void_ratio
from .increment import check_increment, matrix_root_increment, steps_for_increment
from .yade_session import Scene, array3, array6, matrix3, yade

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


_PAIRS = [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]  # YADE's Voigt order
_VOIGT = np.zeros((3, 3), int)
for _a, (_i, _j) in enumerate(_PAIRS):
    _VOIGT[_i, _j] = _VOIGT[_j, _i] = _a
_ROW = np.broadcast_to(_VOIGT[:, :, None, None], (3, 3, 3, 3))
_COL = np.broadcast_to(_VOIGT[None, None, :, :], (3, 3, 3, 3))
_UPPER = (np.minimum(_ROW, _COL), np.maximum(_ROW, _COL))


def voigt_upper_to_full(m6: np.ndarray) -> np.ndarray:
    """YADE's 6×6 (xx, yy, zz, yz, xz, xy; upper triangle filled) → 3×3×3×3 with symmetries."""
    return m6[_UPPER]


class RVE:
    """One periodic packing resident in this process (one YADE scene).

    ``apply_increment`` deforms the periodic cell by a full displacement-gradient increment
    ∇Δu (rotation included) over ns DEM steps, with a constant cell velocity gradient chosen
    so that the cell ends exactly at (I + ∇Δu)·h₀; ``stress_and_tangent`` homogenizes
    (eqs. 6, 9), ``diagnostics`` gives eqs. 14–16 and the void ratio on demand.
    """

    def __init__(self, packing_file: str | os.PathLike, *, steps_per_strain: float = 1e5,
                 min_steps: int = 2, label: str = ""):
        if not (isinstance(steps_per_strain, (int, float)) and math.isfinite(steps_per_strain)
                and steps_per_strain > 0):
            raise ValueError(f"steps_per_strain must be a finite number > 0, got {steps_per_strain!r}")
        if int(min_steps) < 1:
            raise ValueError(f"min_steps must be >= 1, got {min_steps!r}")
        path = Path(packing_file)
        if not path.exists():
            raise FileNotFoundError(f"RVE packing file not found: {path}")
        self.label = label or path.stem
        self.scene = Scene(label=f"RVE {self.label}")  # the YADE scene this RVE holds
        self.scene.load(path)
        self.steps_per_strain = float(steps_per_strain)
        self.min_steps = int(min_steps)
        self._has_checkpoint = False
        self._radii = None

    @property
    def closed(self) -> bool:
        return self.scene.closed

    def close(self) -> None:
        self.scene.close()

    # -- state in memory, in bytes, in files
    def checkpoint(self) -> None:
        """Keep the current state in memory (YADE ``saveTmp``) as the start-of-step state."""
        self.scene.save_tmp()
        self._has_checkpoint = True

    def restore(self) -> None:
        """Return to the last checkpoint (YADE ``loadTmp``)."""
        if not self._has_checkpoint:
            raise RuntimeError(f"RVE {self.label}: restore() before any checkpoint()")
        self.scene.load_tmp()

    def to_bytes(self) -> bytes:
        """The whole scene serialized (the authors' transport: ``sceneToString``)."""
        return self.scene.to_bytes()

    def from_bytes(self, data: bytes) -> None:
        self.scene.from_bytes(data)
        self._radii = None

    def load_file(self, path: str | os.PathLike) -> None:
        """Replace this RVE's state by a saved packing or RVE state file."""
        self.scene.load(path)
        self._has_checkpoint = False
        self._radii = None

    def save(self, path: str | os.PathLike) -> None:
        self.scene.save(path)

    # -- deformation
    def apply_increment(self, grad_du) -> int:
        """Deform the cell by ∇Δu over ns steps (the RVE's boundary condition, Fig. 1)."""
        g = check_increment(grad_du)
        scene = self.scene
        ns = steps_for_increment(g, self.steps_per_strain, self.min_steps)
        # (I + L dt)^ns = I + ∇Δu exactly, since YADE updates h ← (I + L dt) h each step
        step_map = matrix_root_increment(g, ns)
        scene.cell.velGrad = matrix3(step_map / scene.dt)
        scene.advance(ns)
        # YADE's cell integrates the velocity gradient one step late (measured: after ns steps
        # the cell has moved (ns-1)/ns of the way; one step with L = 0 completes it exactly)
        scene.cell.velGrad = yade().Matrix3.Zero
        scene.advance(1)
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
        self.scene.advance(n)

    # -- homogenized response
    def stress_and_tangent(self) -> tuple[np.ndarray, np.ndarray]:
        """Symmetrized Love stress (eq. 6) and tangent (eq. 9) from YADE's C++ contact loop
        (``Shop::getStressAndTangent``, the authors' function)."""
        s, t6 = self.scene.utils.getStressAndTangent(symmetry=True)
        return symmetric(array3(s)), voigt_upper_to_full(array6(t6))

    def contacts(self) -> ContactSet:
        """The real contacts as numpy arrays (branch as in Shop::getStressAndTangent)."""
        scene = self.scene
        h = array3(scene.cell.hSize)
        pos = {b.id: np.array(b.state.pos) for b in scene.bodies}
        rows = []
        for i in scene.interactions:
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
        return float(abs(self.scene.cell.hSize.determinant()))

    @property
    def cell(self) -> np.ndarray:
        """Current periodic cell h (columns are the cell vectors), m."""
        return array3(self.scene.cell.hSize)

    @property
    def n_particles(self) -> int:
        return len(self.scene.bodies)

    @property
    def radii(self) -> np.ndarray:
        if self._radii is None:  # radii never change: read them once
            self._radii = np.array([b.shape.radius for b in self.scene.bodies])
        return self._radii

    @property
    def dt(self) -> float:
        return float(self.scene.dt)

    @property
    def iteration(self) -> int:
        return self.scene.iteration

    def positions(self) -> np.ndarray:
        """Particle centres (n, 3), m, in the order of the bodies."""
        return np.array([b.state.pos for b in self.scene.bodies], float)

    def unbalanced_force(self) -> float:
        return float(self.scene.utils.unbalancedForce())

    def particle_rotations(self) -> np.ndarray:
        """Accumulated rotation vector of every particle since its reference orientation."""
        return np.array([np.array(b.state.rot()) for b in self.scene.bodies])

    def diagnostics(self, names=()) -> dict:
        """Only the diagnostics named (see :data:`DIAGNOSTICS`); nothing else is computed."""
        names = check_diagnostics(names)
        if not names:
            return {}
        out = {}
        utils = self.scene.utils
        if "void_ratio" in names:
            out["void_ratio"] = float(void_ratio(self.volume, self.radii))
        if "fabric" in names or "fabric_anisotropy" in names:
            # eq. 14 over the real contacts, by YADE's C++ loop (tested against fabric_tensor)
            phi = array3(utils.fabricTensor(splitTensor=False)[0])
            if "fabric" in names:
                out["fabric"] = phi
            if "fabric_anisotropy" in names:
                out["fabric_anisotropy"] = float(fabric_anisotropy(phi))  # eq. 15
        if "mean_rotation" in names:
            out["mean_rotation"] = mean_rotation(self.particle_rotations())  # eq. 16
        if "coordination_number" in names:
            out["coordination_number"] = float(utils.avgNumInteractions())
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
        y, scene = yade(), self.scene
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
        ctrl.mass = 0.004 * sum(b.state.mass for b in scene.bodies)
        engines = list(scene.engines)
        scene.engines = engines[:-1] + [ctrl] + engines[-1:]  # the servo before the integrator
        steps = 0
        try:
            target = np.array(strain_goal, float)
            while steps < max_steps:
                scene.advance(every)
                steps += every
                if callback is not None:
                    callback(self)
                f = self.cell_strain_log()
                free = [i for i in range(3) if not stress_mask[i]]
                if all(abs(f[i] - target[i]) < 1e-12 + max_strain_rate * scene.dt for i in free):
                    break
        finally:
            scene.engines = engines
            scene.cell.velGrad = y.Matrix3.Zero
        return steps

    def cell_strain_log(self) -> np.ndarray:
        """Diagonal log strain of the cell since the packing's reference, ln F_ii."""
        return np.log(np.diag(self.cell_deformation()))

    def cell_deformation(self) -> np.ndarray:
        """Deformation gradient F of the cell since the packing's reference (cell.trsf)."""
        return array3(self.scene.cell.trsf)
