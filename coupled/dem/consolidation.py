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
                log(f"  consolidation[{phase}] step {steps}: p={p:.0f} Pa "
                    f"e={void_ratio(abs(scene.cell.hSize.determinant()), radii):.4f} unbalanced={unb:.3g}")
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
        return ConsolidationResult(e, p, unb, steps, time.perf_counter() - t0,
                                   consolidation_friction, float(off))
    finally:
        scene.close()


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
