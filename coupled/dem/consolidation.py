"""Isotropic consolidation of a periodic cloud to p₀: the RVE preparation of section 3.

The engines built here (:func:`_granular_engines`) are those of every RVE: the packing file
saves them, and an RVE runs what it loads.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

import numpy as np

from data_schema.invariants import symmetric

from .contact_model import ContactModel
from .homogenization import void_ratio
from .yade_session import Scene, array3, matrix3, yade


@dataclass
class ConsolidationResult:
    void_ratio: float
    pressure: float
    unbalanced_force: float
    dem_steps: int
    seconds: float
    consolidation_friction: float
    shear_stress_ratio: float  # max |σ_ij, i≠j| / p after consolidation
    method: str = "friction"   # "friction" (consolidate) or "densified" (densify)
    cycles: int = 0            # strain cycles of the densification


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
    y = yade()
    scene = Scene(label="consolidation")
    t0 = time.perf_counter()
    try:
        scene.periodic = True
        mat = _material(model, consolidation_friction)
        scene.materials.append(mat)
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
        scene.add_spheres(sp, mat)
        scene.cell.hSize = matrix3(np.eye(3) * L)
        scene.dt = model.timestep_safety * scene.utils.PWaveTimeStep()
        tri = y.w.PeriTriaxController(
            dynCell=True, goal=y.Vector3(-pressure, -pressure, -pressure), stressMask=7,
            relStressTol=stress_tol, maxUnbalanced=unbalanced_tol,
            maxStrainRate=y.Vector3(strain_rate, strain_rate, strain_rate), label="consolidation")
        engines = _granular_engines(model)
        scene.engines = engines[:3] + [tri] + engines[3:]  # the servo before the integrator
        utils = scene.utils
        steps = 0
        chunk = 1000
        phase = "compress"
        gas = True  # no load-bearing skeleton yet: compress fast, the rate only matters near jamming
        tri.maxStrainRate = y.Vector3(*([10 * strain_rate] * 3))
        while steps < max_steps:
            scene.advance(chunk)
            steps += chunk
            s = array3(utils.getStress())
            p = -np.trace(s) / 3.0
            if gas and p > 1e-3 * pressure:
                gas = False
                tri.maxStrainRate = y.Vector3(strain_rate, strain_rate, strain_rate)
            unb = utils.unbalancedForce()
            ok = abs(p - pressure) <= stress_tol * 5 * pressure and unb <= unbalanced_tol and \
                np.max(np.abs(np.diag(s) + pressure)) <= 0.01 * pressure
            if log is not None and steps % 20000 == 0:
                log(f"  consolidation[{phase}] step {steps}: "
                    + _progress(scene, p, void_ratio(abs(scene.cell.hSize.determinant()), radii), unb))
            if ok and phase == "compress":
                utils.setContactFriction(model.friction)
                mat.frictionAngle = model.friction
                phase = "relax"
                relax_start = steps
            elif ok and phase == "relax" and steps - relax_start >= 2 * chunk:
                break
        else:
            raise RuntimeError(
                f"consolidation did not reach p0={pressure} Pa with unbalanced force <= "
                f"{unbalanced_tol} in {max_steps} steps (last p={p:.0f} Pa, unbalanced={unb:.3g})")
        e, p, unb, off = _finish(scene, out_file, radii, model)
        return ConsolidationResult(e, p, unb, steps, time.perf_counter() - t0,
                                   consolidation_friction, off)
    finally:
        scene.close()


def densify(out_file: str | os.PathLike, *, start_file: str | os.PathLike, radii: np.ndarray,
            pressure: float, void_ratio_target: float, model: ContactModel,
            strain_rate: float = 0.2, unbalanced_tol: float = 0.01, stress_tol: float = 1e-3,
            cycle_strain: float = 0.02, cycle_rate: float = 0.5, settle_unbalanced: float = 0.05,
            max_cycles: int = 30, plateau_cycles: int = 6, plateau_gain: float = 5e-4,
            max_steps: int = 3_000_000, log=None) -> ConsolidationResult:
    """Densify a consolidated packing below what frictionless compression reaches, to e₀.

    ``start_file`` is a packing of :func:`consolidate` (the frictionless one: the densest that
    friction control gives). Its contacts are made frictionless again and, at p₀, the cell
    goes through triaxial strain cycles: along one axis (z, x, y in turn) the log strain goes
    −a, +2a, −a at ``cycle_rate`` while the two other axes are held at p₀, then the packing
    settles at p₀ isotropically (unbalanced force ≤ ``settle_unbalanced``) and e is measured.
    Frictionless grains rearrange a little at every cycle and the packing compacts (a = 2 %:
    e drops by 0.001–0.01 per cycle, measured, until a plateau: the densest state of the cell).
    The cycles stop at the first e ≤ e₀ (of this state and the one before the last cycle, the
    closer to e₀ is kept: YADE ``saveTmp``/``loadTmp``), on a plateau (e not lowered by
    ``plateau_gain`` in ``plateau_cycles`` cycles) or after ``max_cycles``. Then the friction
    is set to φ (one step: the grains are at rest, so it moves nothing; e changed by < 1e-4,
    measured), the packing relaxes at p₀ until the unbalanced force is ≤ ``unbalanced_tol``
    and it is saved as :func:`consolidate` saves. The caller checks whether e₀ was reached.
    """
    y = yade()
    scene = Scene(label="densification")
    t0 = time.perf_counter()
    chunk = 1000
    try:
        scene.load(start_file)
        utils = scene.utils
        utils.setContactFriction(0.0)  # the material and every existing contact
        tri = y.w.PeriTriaxController(
            dynCell=True, goal=y.Vector3(-pressure, -pressure, -pressure), stressMask=7,
            relStressTol=stress_tol, maxUnbalanced=unbalanced_tol,
            maxStrainRate=y.Vector3(cycle_rate, cycle_rate, cycle_rate), label="densification")
        engines = _granular_engines(model)
        scene.engines = engines[:3] + [tri] + engines[3:]  # the servo before the integrator

        def settle(unb_tol, p_tol, min_steps=0):
            return _settle(scene, radii, pressure, unb_tol, p_tol, max_steps - steps, min_steps,
                           chunk)

        steps = 0
        steps += settle(settle_unbalanced, 10 * stress_tol)
        e = e_start = _void_ratio(scene, radii)
        if log is not None:
            log(f"  densification: frictionless at p0, e={e:.4f}, target {void_ratio_target:.4f}")
        cycles = 0
        best, since_best = e, 0
        before = e
        while e > void_ratio_target and cycles < max_cycles and since_best < plateau_cycles:
            scene.save_tmp()
            before = e
            axis = (2, 0, 1)[cycles % 3]
            steps += _strain_cycle(scene, tri, axis, cycle_strain, pressure, max_steps - steps)
            steps += settle(settle_unbalanced, 10 * stress_tol)
            cycles += 1
            e = _void_ratio(scene, radii)
            if e < best - plateau_gain:
                best, since_best = e, 0
            else:
                best, since_best = min(best, e), since_best + 1
            if log is not None:
                log(f"  densification cycle {cycles} ({'xyz'[axis]}, ±{100 * cycle_strain:g} %): "
                    f"e={e:.4f}, {steps} DEM steps")
        if e < void_ratio_target and before - void_ratio_target < void_ratio_target - e:
            scene.load_tmp()  # the state before the last cycle is the closer to e0
            tri = scene.engines[3]
            cycles -= 1
            e = before
            if log is not None:
                log(f"  densification: back to the state before the last cycle (e={e:.4f})")
        utils = scene.utils
        utils.setContactFriction(model.friction)
        tri.maxStrainRate = y.Vector3(strain_rate, strain_rate, strain_rate)
        steps += settle(unbalanced_tol, 5 * stress_tol, min_steps=2 * chunk)
        e, p, unb, off = _finish(scene, out_file, radii, model)
        if log is not None:
            log(f"  densification: {cycles} cycles, e {e_start:.4f} -> {e:.4f} at friction φ, "
                f"p={p:.0f} Pa, unbalanced={unb:.3g}, {steps} DEM steps")
        return ConsolidationResult(e, p, unb, steps, time.perf_counter() - t0, 0.0, off,
                                   method="densified", cycles=cycles)
    finally:
        scene.close()


def _void_ratio(scene: Scene, radii: np.ndarray) -> float:
    return float(void_ratio(abs(scene.cell.hSize.determinant()), radii))


def _progress(scene: Scene, p: float, e: float, unb: float) -> str:
    """A progress line's state; before contacts carry load there is no p nor unbalanced force
    to print (YADE's stress is 0, its unbalanced force 0/0)."""
    n = scene.contact_count()
    if n == 0:
        return f"no contacts yet (e={e:.4f})"
    if not (math.isfinite(unb) and p > 0):
        return f"{n} contacts, no load-bearing skeleton yet (e={e:.4f})"
    return f"p={p:.0f} Pa e={e:.4f} unbalanced={unb:.3g}"


def _settle(scene: Scene, radii: np.ndarray, pressure: float, unbalanced_tol: float,
            pressure_tol: float, max_steps: int, min_steps: int = 0, chunk: int = 1000) -> int:
    """Run (the cell servo holding p₀) until |p − p₀| ≤ pressure_tol·p₀, every normal stress
    within 1 % (2 % when pressure_tol is above 1 %) of p₀ and unbalanced force ≤ the
    tolerance, after at least ``min_steps``; the DEM steps run."""
    utils = scene.utils
    steps = 0
    diag_tol = 0.01 if pressure_tol <= 0.01 else 0.02
    while steps < max_steps:
        scene.advance(chunk)
        steps += chunk
        s = array3(utils.getStress())
        p = -np.trace(s) / 3.0
        unb = utils.unbalancedForce()
        if (steps >= min_steps and abs(p - pressure) <= pressure_tol * pressure
                and unb <= unbalanced_tol
                and np.max(np.abs(np.diag(s) + pressure)) <= diag_tol * pressure):
            return steps
    raise RuntimeError(
        f"densification did not settle at p0={pressure} Pa with unbalanced force <= "
        f"{unbalanced_tol} (last {_progress(scene, p, _void_ratio(scene, radii), unb)})")


def _strain_cycle(scene: Scene, tri, axis: int, amplitude: float, pressure: float,
                  max_steps: int) -> int:
    """One triaxial strain cycle: the log strain of ``axis`` goes −a, +2a, −a (back) at the
    servo's maximum strain rate, the two other axes held at p₀; the DEM steps run."""
    y = yade()
    steps = 0
    for d in (-amplitude, 2 * amplitude, -amplitude):
        goal = [-pressure] * 3
        goal[axis] = float(tri.strain[axis]) + d
        tri.stressMask = 7 & ~(1 << axis)
        tri.goal = y.Vector3(*goal)
        while abs(tri.strain[axis] - goal[axis]) > 1e-7:
            if steps >= max_steps:
                raise RuntimeError(f"densification: a strain cycle did not end in {max_steps} steps")
            scene.advance(200)
            steps += 200
    tri.stressMask = 7
    tri.goal = y.Vector3(-pressure, -pressure, -pressure)
    return steps


def _finish(scene: Scene, out_file, radii: np.ndarray, model: ContactModel):
    """The packing as it is saved: the granular engines alone, the cell at rest with its
    reference (trsf = I), particles at rest with reference positions and orientations reset.
    Returns e, p, the unbalanced force and max |σ_ij, i≠j| / p."""
    y = yade()
    utils = scene.utils
    scene.engines = _granular_engines(model)
    scene.cell.velGrad = y.Matrix3.Zero
    scene.cell.trsf = y.Matrix3.Identity
    for b in scene.bodies:
        b.state.vel = y.Vector3.Zero
        b.state.angVel = y.Vector3.Zero
        b.state.refPos = b.state.pos
        b.state.refOri = b.state.ori
    s = symmetric(array3(utils.getStress()))
    p = float(-np.trace(s) / 3.0)
    e = float(void_ratio(abs(scene.cell.hSize.determinant()), radii))
    off = np.abs(s - np.diag(np.diag(s))).max() / p
    unb = float(utils.unbalancedForce())
    scene.save(out_file)
    return e, p, unb, float(off)


def _material(model: ContactModel, friction: float):
    """The particles' YADE material: ``FrictMat`` (eqs. 10, 12), or ``CohFrictMat`` without
    cohesion when the model has rolling resistance."""
    w = yade().w
    common = dict(young=model.young, poisson=model.poisson, frictionAngle=friction,
                  density=model.density, label="granular")
    if not model.rolling:
        return w.FrictMat(**common)
    return w.CohFrictMat(isCohesive=False, momentRotationLaw=True, etaRoll=model.rolling_friction,
                         alphaKr=model.rolling_stiffness, **common)


def _granular_engines(model: ContactModel) -> list:
    """The engine list of a granular RVE: contact detection, contact law, integration
    (the paper's linear Cundall–Strack law; with rolling resistance, the moment law too)."""
    w = yade().w
    if model.rolling:
        loop = w.InteractionLoop(
            [w.Ig2_Sphere_Sphere_ScGeom6D()], [w.Ip2_CohFrictMat_CohFrictMat_CohFrictPhys()],
            [w.Law2_ScGeom6D_CohFrictPhys_CohesionMoment(useIncrementalForm=True,
                                                        always_use_moment_law=True)])
    else:
        loop = w.InteractionLoop([w.Ig2_Sphere_Sphere_ScGeom()], [w.Ip2_FrictMat_FrictMat_FrictPhys()],
                                 [w.Law2_ScGeom_FrictPhys_CundallStrack()])
    return [w.ForceResetter(), w.InsertionSortCollider([w.Bo1_Sphere_Aabb()]), loop,
            w.NewtonIntegrator(damping=model.damping)]  # local damping α, eq. 13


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
