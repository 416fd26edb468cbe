"""Incremental Newton–Raphson for the FEM boundary-value problem (section 2.1, eqs. 2–5).

One load step (``Solver.solve_step``), as in the authors' updated-Lagrangian scheme
(YADE ``FEMxDEM/msFEM3D.py``):

* iteration 0 uses the committed stress and tangent on the start-of-step geometry x_n and
  the prescribed platen increment: K_n δ = R_n gives the first trial Δu;
* every further iteration evaluates the material at H = ∇Δu = ∂Δu/∂x_n (always measured on
  x_n, always from the committed state), integrates f_int = ∫ Bᵀσ dΩ and K = ∫ BᵀDB dΩ on
  the trial geometry x_n + Δu (material tangent only; no geometric stiffness), adds the
  follower confining pressure −p n on the current lateral faces (its load stiffness is
  included by default), and solves K δ = R on the free DOFs;
* convergence: force residual ||R_free|| ≤ rtol_force · max(||reaction||, ||f_ext||) and/or
  the authors' displacement criterion ||δ|| / ||Δu|| ≤ rtol_disp;
* on convergence the geometry, the material state and the accumulated strain are committed.

An increment that does not converge (or inverts an element, or makes the material return
non-finite values, or gives a singular tangent) is retried from the committed state with
half the size, up to ``max_cuts`` times; converged sub-steps are committed one by one.
When cutting is exhausted the last exception is raised with the last committed state kept.

``updated_geometry=False`` gives the small-strain, fixed-geometry problem (closed-form
verification): everything on the reference configuration.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Callable, Iterable, Iterator

import numpy as np

from ..observers import CommitEvent, Observer, Observers, TrialEvent
from .assembly import Assembler
from .boundary import BoundaryConditions
from .element import HexS2Rule, jacobian_quality, volume_geometry
from .linear import KINDS as LINEAR_KINDS, LinearSolveFailed, Reuse, solve_linear
from .mesh import Specimen
from .secant import NewtonMatrix, SecantPairs


# ---- errors ----------------------------------------------------------------------------
class FEMError(RuntimeError):
    """Base of the FEM's recoverable failures (the committed state is always intact)."""


class ElementInversion(FEMError):
    """det J ≤ 0 at a Gauss point (inverted) or a per-element Jacobian ratio min/max det J
    below ``min_jacobian_ratio`` (badly distorted).  ``value`` is the smallest volume ratio
    det F = det J / det J_ref (inverted) or the smallest Jacobian ratio (distorted)."""

    def __init__(self, elements, value, inverted=True, n_qp=8):
        self.elements = np.asarray(elements)
        self.value = float(value)
        self.inverted = inverted
        what = ("inverted (det J <= 0), min det F %.3g" % self.value if inverted
                else "badly distorted, min Jacobian ratio %.3g" % self.value)
        shown = ", ".join(map(str, self.elements[:10])) + (" ..." if self.elements.size > 10 else "")
        super().__init__(f"{self.elements.size} element(s) {what}: elements [{shown}] "
                         f"(Gauss points e*{n_qp}+q)")


class NonFiniteResponse(FEMError):
    """The material returned NaN/inf stress or tangent."""

    def __init__(self, gauss_points, n_qp=8):
        self.gauss_points = np.asarray(gauss_points)
        g = self.gauss_points[:10]
        shown = ", ".join(f"{i} (element {i // n_qp}, point {i % n_qp})" for i in g)
        more = " ..." if self.gauss_points.size > 10 else ""
        super().__init__(f"non-finite stress/tangent at {self.gauss_points.size} Gauss "
                         f"point(s): {shown}{more}")


class NotConverged(FEMError):
    def __init__(self, history, reason="maximum iterations reached"):
        self.history = list(history)
        last = f"{self.history[-1]:.3e}" if self.history else "n/a"
        super().__init__(f"Newton did not converge ({reason}); last relative force "
                         f"residual {last}")


class LinearSolverError(FEMError):
    """Singular or failed linear solve of the tangent system."""


# ---- data ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Increment:
    """One load step: platen displacement increment and end-of-step confining pressure.

    top_uz: increment of the top platen's vertical displacement, m (negative compresses).
    pressure: confining pressure at the end of the step, Pa, compression positive
              (None = unchanged); within sub-steps it varies linearly.
    """

    top_uz: float = 0.0
    pressure: float | None = None


def _schedule(axial_strain: float, n_steps: int, first_step: float = 0.0,
              growth: float = 2.0, targets=None) -> tuple[list[float], float, int]:
    """The load steps as (graded or listed |ε_a| steps, the strain left, uniform steps that
    share it): :func:`load_schedule` and :func:`axial_loading` both read it (one schedule)."""
    a, n = abs(float(axial_strain)), int(n_steps)
    if targets:
        t = [0.0, *map(float, targets[:-1]), a]   # the last target is the final strain itself
        return [y - x for x, y in zip(t, t[1:])], 0.0, 0
    uniform, done, prefix = a / n, 0.0, []
    s = float(first_step)
    while 0 < s < uniform and done + s < a:   # graded: first_step, ×growth, ... below uniform
        prefix.append(s)
        done += s
        s *= float(growth)
    if not prefix:
        return [], a, n
    # the rest in equal steps no larger than the uniform one (the tolerance keeps
    # round-off from adding a step: 3.0000000001 uniform steps are 3)
    rest = a - done
    return prefix, rest, max(1, math.ceil(rest / uniform * (1 - 1e-9)))


def load_schedule(axial_strain: float, n_steps: int, first_step: float = 0.0,
                  growth: float = 2.0, targets=None) -> list[float]:
    """The |ε_a| increment of every load step, summing to |axial_strain|:

    * uniform (``first_step = 0``, no ``targets``): ``n_steps`` steps of u = |axial_strain| / n_steps;
    * graded (``first_step > 0``, < u): first_step, first_step·growth, first_step·growth², …
      while below u (and the strain not reached), then the strain left in
      ⌈left / u⌉ equal steps (each <= u, so the run ends exactly at axial_strain);
    * listed (``targets``: increasing |ε_a| at the end of each step, the last = axial_strain):
      their differences (``n_steps``, first_step and growth unused).

    A pure function of the scene's [loading]: a resumed run gets the same steps."""
    prefix, rest, m = _schedule(axial_strain, n_steps, first_step, growth, targets)
    return prefix + [rest / m] * m if m else prefix


def axial_loading(height: float, axial_strain: float, n_steps: int,
                  pressure: float | None = None, first_step: float = 0.0, growth: float = 2.0,
                  targets=None) -> list[Increment]:
    """The increments of :func:`load_schedule` to a nominal axial strain (compression
    positive: +0.1 is CTC to 10 %, −0.1 is CTE), at constant confining ``pressure``.
    The uniform steps' platen increment is −axial_strain·height/n as it always was (a
    uniform scene's increments are bit-identical to those before graded steps existed)."""
    prefix, rest, m = _schedule(axial_strain, n_steps, first_step, growth, targets)
    sign, h = math.copysign(1.0, float(axial_strain)), float(height)
    incs = [Increment(-sign * s * h, pressure) for s in prefix]
    return incs + [Increment(-sign * rest * h / m, pressure) for _ in range(m)]


SOFTENED_RISE = 1.2
"""A softened Newton matrix (learned, or the "iterate" secant) whose correction raised the
residual by more than this factor is dropped for the rest of the attempt."""


@dataclass
class SolverOptions:
    """Newton and step-control options. The defaults of the options a scene sets ([solver]
    keys) are the scene's: coupled/scene.py reads them from here, so there is one source
    (they suit a noisy DEM material; analytic verification passes its own)."""

    rtol_force: float = 3e-2      # ||R_free|| / max(||reaction||, ||f_ext||)
    atol_force: float = 0.0       # N, absolute alternative
    rtol_disp: float = 1e-2       # ||δ|| / ||Δu|| (the authors' criterion)
    criterion: str = "force"      # force | disp | both | either
    max_iter: int = 12
    max_cuts: int = 4
    min_step_fraction: float = 1.0 / 64
    updated_geometry: bool = True
    pressure_stiffness: bool = True   # follower-load stiffness in the Newton matrix
    min_jacobian_ratio: float = 0.02  # per element min/max det J at Gauss points
    divergence: float = 1e6       # stop an attempt when the relative residual exceeds this
    # auto | splu (direct) | bicgstab | cg (Jacobi-preconditioned) | lu-reuse | amg
    # (coupled/fem/linear.py). auto: splu up to splu_max_dofs free DOFs; lu-reuse up to
    # direct_max_dofs (the attempt's first factorization preconditions GMRES at its later
    # iterations: measured at the paper's 1024 elements 1.9 s per factorization, 0.22 s per
    # later solve, against 1.9 s per SuperLU and 0.9 s per Jacobi-BiCGSTAB solve —
    # docs/results_projection.md); bicgstab above
    linear_solver: str = "auto"
    splu_max_dofs: int = 5000
    direct_max_dofs: int = 20000
    iterative_rtol: float = 1e-10
    # Anderson acceleration of the Newton steps (depth m; 0 = plain Newton). The RVE tangent
    # (eq. 9) is the contacts' elastic stiffness, far stiffer than a yielding packing, so plain
    # iterations contract only linearly; mixing the last m steps restores fast convergence.
    anderson: int = 4
    # first iterate of a step: "tangent" solves K_n δ = R_n with the committed tangent;
    # "extrapolate" scales the previous step's converged Δu to this step's platen increment
    # (monotonic loading: the pattern of the last step is a far better guess than the
    # elastic tangent of a yielding material), falling back to "tangent" at the first step
    predictor: str = "extrapolate"
    # an ensemble member's perturbation (studies/ensemble.py): every free DOF of a step's
    # first iterate scaled by 1 + perturbation·ξ, ξ standard normal seeded by
    # (perturbation_seed, step, sub-step); 0: none. The first iterate is free (only the
    # converged increment's straight DEM solve commits), so this changes no physics
    perturbation: float = 0.0
    perturbation_seed: int = 0
    # Newton-matrix regularization: add this fraction of the isotropic part of the initial
    # mean tangent to every Gauss point's tangent in K (never to the stress, so converged
    # states are unchanged). An RVE that loses its contacts (extension at low mean stress)
    # has a near-zero eq. 9 tangent: without a floor K turns singular and the step fails
    tangent_floor: float = 0.0
    # secant Newton matrix (coupled.fem.secant): soften every point's tangent along its last
    # committed increment and the step's trial pairs, never below secant_floor of eq. 9
    secant: bool = False
    secant_floor: float = 0.2
    secant_min_rel: float = 1e-2   # pairs with |s| below this of max|∇Δu| are noise
    # trial pairs of the current step also soften the matrix (0: only the committed pair;
    # measured on 300-particle RVEs: trial pairs, whose Δσ is mostly DEM noise, cost rounds)
    secant_trials: int = 0
    # "committed": soften along the last committed increment (pairs below secant_floor left
    # as eq. 9); "iterate": along the current iterate's increment with the committed pair's
    # secant ratio, clipped to [secant_floor, 1] (coupled.fem.secant.soften_iterate)
    secant_mode: str = "committed"
    # noise-aware convergence. A tail is stalled after `stagnation` iterations that improved
    # the best rf by less than σ̂ (0.1·rtol_force until σ̂ is known). At a stalled tail within
    # the cap and above the band of the σ̂ known (or none yet), σ̂ — the residual noise of
    # the material map at the size of the tail's Newton corrections, which grows as the
    # packing yields — is measured (at most once every noise_every steps): the tail's
    # increment ± δ in seeded random directions at every point, δ = the median relative
    # size of the tail's last corrections (within [1, 10]·noise_rel: beyond that the second
    # difference is the map's curvature, not its noise) times max|∇Δu|; the part of the
    # residual no tangent predicts. A stalled tail with rf <= rtol_force + noise_k·σ̂ is
    # accepted, and a step is cut only above that band. noise_cap bounds the band at
    # (1 + noise_cap)·rtol_force whatever σ̂ says: σ̂ grows with the corrections, and an
    # unbounded band would let loose states make the next steps' corrections, and σ̂, larger
    noise_every: int = 0
    noise_rel: float = 1e-2
    noise_k: float = 2.0
    noise_cap: float = 1.0
    stagnation: int = 2            # measured: 1, 2, 3 -> 1152, 1072, 1248 rounds (docs/results.md)
    noise_seed: int = 1
    # Anderson against the noise: drop ΔF columns within σ̂ and Tikhonov-regularize with σ̂²
    # (anderson_noise), and restart the history when rf rises by more than this factor
    # (anderson_restart; 0: never)
    anderson_noise: bool = True
    anderson_restart: float = 0.0

    def __post_init__(self):
        if self.criterion not in ("force", "disp", "both", "either"):
            raise ValueError("criterion must be force|disp|both|either")
        if self.predictor not in ("tangent", "extrapolate"):
            raise ValueError("predictor must be tangent|extrapolate")
        if self.linear_solver not in ("auto", *LINEAR_KINDS):
            raise ValueError(f"linear_solver must be auto|{'|'.join(LINEAR_KINDS)}")
        if not 0.0 <= self.tangent_floor <= 1.0:
            raise ValueError(f"tangent_floor must be in [0, 1], got {self.tangent_floor!r}")


def isotropic_part(tangent: np.ndarray) -> np.ndarray:
    """3K J + 2G K of a 3×3×3×3 tensor: K = C_iijj/9, G = (C_ijij − C_iijj/3)/10."""
    eye = np.eye(3)
    bulk = np.einsum("iijj->", tangent) / 9.0
    shear = (np.einsum("ijij->", tangent) - 3.0 * bulk) / 10.0
    vol = np.einsum("ij,kl->ijkl", eye, eye) / 3.0
    sym = 0.5 * (np.einsum("ik,jl->ijkl", eye, eye) + np.einsum("il,jk->ijkl", eye, eye))
    return 3.0 * bulk * vol + 2.0 * shear * (sym - vol)


@dataclass
class IterationInfo:
    """Passed to the progress callback after every material evaluation."""

    step: int
    substep: int
    fraction: float
    iteration: int
    force_residual: float
    disp_residual: float
    seconds: float


@dataclass
class StepRecord:
    """One committed (sub)step.  Axial quantities are compression positive (as the paper)."""

    step: int
    substep: int
    fraction: float                 # of the requested increment
    cuts: int                       # halvings so far in this step
    iterations: int                 # material evaluations (trials) of the converged attempt
    force_residuals: list[float]
    disp_residuals: list[float]
    reaction_top: np.ndarray        # (3,) force of the platen on the specimen, N, code sign
    axial_force: float              # −reaction_top[2], N
    top_area: float                 # current top area, m²
    nominal_axial_stress: float     # axial_force / initial top area, Pa
    axial_stress: float             # axial_force / current top area, Pa
    axial_strain: float             # −top_uz_total / h0
    top_uz: float                   # total top displacement, m, code sign
    pressure: float                 # confining pressure, Pa
    seconds: float
    trials_total: int               # material evaluations including failed attempts
    completes_step: bool = False    # the last sub-step of its load step


@dataclass
class _Trial:
    du: np.ndarray
    H: np.ndarray
    geom: object
    x: np.ndarray
    reaction_full: np.ndarray
    top_uz: float
    pressure: float
    force_hist: list = field(default_factory=list)
    disp_hist: list = field(default_factory=list)


@dataclass
class _Residual:
    R: np.ndarray           # f_ext − f_int, all DOFs
    rf: float               # relative force residual
    r_abs: float            # ||R_free||
    ref: float              # the force scale of rf
    geom: object            # the trial geometry
    reaction: np.ndarray    # f_int − f_ext


@dataclass
class _Outcome:
    trial: _Trial | None    # the converged trial, or None
    H: np.ndarray | None    # the last increment evaluated
    force_hist: list
    reason: str = ""        # why it failed, or "stagnation" for a noise-band exit
    ref: float = 0.0        # the force scale of the last trial's residual


# ---- solver ----------------------------------------------------------------------------
class Solver:
    """Quasi-static FEM driver on one specimen with one constitutive model.

    model: anything implementing ``coupled.constitutive.Constitutive`` with
    ``n_points = n_elements * rule.n_qp`` (element-major Gauss points).
    pressure: confining pressure already acting at the start (Pa, compression positive);
    the initial state should be in equilibrium with it (e.g. initial stress −p0 I).
    progress: optional callable(IterationInfo).
    observers: :class:`coupled.observers.Observer` instances told of every iteration, trial
    and commit (the solve log, progress).
    """

    def __init__(self, specimen: Specimen, model, bc: BoundaryConditions,
                 options: SolverOptions | None = None, rule: HexS2Rule | None = None,
                 pressure: float = 0.0, progress: Callable[[IterationInfo], None] | None = None,
                 observers: Iterable[Observer] = (), newton_matrix: NewtonMatrix | None = None):
        self.spec = specimen
        self.model = model
        self.bc = bc
        self.opt = options or SolverOptions()
        self.rule = rule or HexS2Rule()
        self.progress = progress
        self.observers = Observers(observers)
        self.newton_matrix = newton_matrix
        self._shaped = None         # points whose current iterate a learned matrix shaped
        self._soften_ok = True     # softened matrices may shape this attempt's iterates
        self._softened = False      # the last correction's matrix was softened (guarded)
        self.softened_dropped = 0   # attempts in which one made the residual rise (dropped)
        self.matrix_history: list[tuple[int, int, int]] = []   # (step, learned, fallback)
        self._step_trials = 0       # trials of the current (sub)step, failed attempts included
        self._step_xyz = None       # its Gauss point coordinates at the start
        self.secant = (SecantPairs(depth=self.opt.secant_trials, floor=self.opt.secant_floor,
                                   min_rel=self.opt.secant_min_rel, mode=self.opt.secant_mode)
                       if self.opt.secant else None)
        self.noise = float("nan")   # σ̂: the pooled measured residual noise (relative)
        self.noise_history: list[tuple[int, float]] = []   # (step, σ̂)
        self.stagnation_exits = 0   # steps committed by the noise-aware stagnation rule
        self.n_qp = self.rule.n_qp
        self.n_gauss = specimen.n_elements * self.n_qp
        if model.n_points != self.n_gauss:
            raise ValueError(f"model has {model.n_points} points, mesh has {self.n_gauss} "
                             f"Gauss points ({specimen.n_elements} elements x {self.n_qp})")
        self.asm = Assembler(specimen.conn, specimen.n_nodes, self.rule, bc.dirichlet_dofs,
                             bc.pressure_facets)
        # what a linear solve may reuse within one Newton attempt (coupled/fem/linear.py);
        # reset at every attempt, so that a resumed run solves exactly as an uninterrupted one
        self._linear = Reuse(coordinates=specimen.nodes, free_dofs=self.asm.free_dofs)
        self.x0 = specimen.nodes.copy()
        self.u = np.zeros_like(self.x0)                 # committed total displacement
        self.geom0 = volume_geometry(self.x0[specimen.conn], self.rule)
        if np.any(self.geom0.detJ <= 0):
            bad = np.flatnonzero((self.geom0.detJ <= 0).any(1))
            raise ElementInversion(bad, self.geom0.detJ.min(), n_qp=self.n_qp)
        self.geom = self.geom0                          # committed configuration
        self.f_body = (np.zeros(self.asm.n_dofs) if bc.body_force is None
                       else self.asm.body_force(self.geom0, bc.body_force))
        self.pressure = float(pressure)
        self.top_uz = 0.0
        self.grad_acc = np.zeros((self.n_gauss, 3, 3))  # Σ ∇Δu over committed steps
        self.step_count = 0
        self.trials_total = 0
        self.records: list[StepRecord] = []
        self._last_increment = None   # (Δu, platen Δu_z) of the last committed (sub)step
        self.x_geom = self.x0
        self.failure: FEMError | None = None
        self.top_nodes = np.unique(bc.axial_dofs // 3)
        self.top_area0 = specimen.facet_area("top", self.x0, self.rule)
        self.height0 = specimen.height
        self._floor = (self.opt.tangent_floor * isotropic_part(np.mean(model.tangent, axis=0))
                       if self.opt.tangent_floor > 0 else None)

    def _newton_tangent(self, tangent: np.ndarray, stress: np.ndarray | None = None,
                        H: np.ndarray | None = None, step: int | None = None) -> np.ndarray:
        """The Newton matrix's tangent: secant-softened (if asked), replaced by a learned
        matrix where one is given and trusted (at an iterate H with its trial stress), and
        floored (if asked); the stress never sees it."""
        self._softened = False
        eq9 = tangent
        if self.secant is not None and self._soften_ok:
            tangent = self.secant.matrix(tangent, H)
            self._softened = self.secant.mode == "iterate" and H is not None
        if self.newton_matrix is not None and H is not None and self._soften_ok:
            # the model's input is the eq. 9 tangent it was trained on; the secant (if any)
            # is the fall-back where it is not trusted
            learned, trusted = self.newton_matrix.matrix(stress, eq9, H)
            tangent = np.where(trusted[:, None, None, None, None], learned, tangent)
            self._shaped = np.asarray(trusted, bool)
            self._softened = bool(self._shaped.any()) or self._softened
            n = int(self._shaped.sum())
            if self.matrix_history and self.matrix_history[-1][0] == step:
                _, a, b = self.matrix_history[-1]
                self.matrix_history[-1] = (step, a + n, b + len(trusted) - n)
            else:
                self.matrix_history.append((step, n, len(trusted) - n))
        return tangent if self._floor is None else tangent + self._floor

    def _within_noise_band(self, rf: float) -> bool:
        """σ̂ is known and rf <= rtol_force + noise_k·σ̂ (the band, at most
        (1 + noise_cap)·rtol_force)."""
        o = self.opt
        return bool(np.isfinite(self.noise)) and \
            rf <= o.rtol_force + min(o.noise_k * self.noise, o.noise_cap * o.rtol_force)

    # ---- state views -------------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        """Current (committed) nodal coordinates."""
        return self.x0 + self.u

    @property
    def stress(self) -> np.ndarray:
        return self.model.stress

    @property
    def strain(self) -> np.ndarray:
        """Accumulated small-strain measure ε = Σ sym(∇Δu) (G,3,3), as the authors' code."""
        return 0.5 * (self.grad_acc + self.grad_acc.transpose(0, 2, 1))

    def gauss_points(self, x: np.ndarray | None = None) -> np.ndarray:
        """Coordinates (G,3) of the Gauss points (element-major) on x (default current)."""
        x = self.x if x is None else x
        return np.einsum("qa,eai->eqi", self.rule.N, x[self.spec.conn]).reshape(-1, 3)

    # ---- pieces --------------------------------------------------------------------------
    def _solve(self, K, rhs) -> np.ndarray:
        o = self.opt
        kind = o.linear_solver
        if kind == "auto":
            n = K.shape[0]
            kind = ("splu" if n <= o.splu_max_dofs else
                    "lu-reuse" if n <= o.direct_max_dofs else "bicgstab")
        try:
            sol = solve_linear(K, rhs, kind, o.iterative_rtol, reuse=self._linear)
        except LinearSolveFailed as err:
            raise LinearSolverError(str(err)) from err
        if not np.all(np.isfinite(sol)):
            raise LinearSolverError("tangent system gave a non-finite solution (singular?)")
        nb = np.linalg.norm(rhs)
        if nb > 0 and np.linalg.norm(K @ sol - rhs) > 1e-6 * nb:
            raise LinearSolverError("tangent system is (nearly) singular: check the boundary "
                                    "conditions; with 2x2x2 points a mesh needs >= 2 elements "
                                    "across (zero-energy modes)")
        return sol

    def _check_geometry(self, x_trial, H) -> None:
        if self.opt.updated_geometry:
            detJ, ratio = jacobian_quality(x_trial[self.spec.conn], self.rule)
            detF = detJ / self.geom0.detJ
        else:  # small strain: the accumulated deformation gradient must stay invertible
            detF = np.linalg.det(np.eye(3) + self.grad_acc + H).reshape(-1, self.n_qp)
            ratio = np.where(detF.max(1) > 0, detF.min(1) / detF.max(1), -np.inf)
        bad = np.flatnonzero((detF <= 0).any(axis=1))
        if bad.size:
            raise ElementInversion(bad, detF[bad].min(), inverted=True, n_qp=self.n_qp)
        bad = np.flatnonzero(ratio < self.opt.min_jacobian_ratio)
        if bad.size:
            raise ElementInversion(bad, ratio[bad].min(), inverted=False, n_qp=self.n_qp)

    def _external(self, x, p) -> np.ndarray:
        return self.asm.pressure_force(x, p) + self.f_body

    def _converged(self, rf, rd, r_abs) -> bool:
        o = self.opt
        f_ok = rf <= o.rtol_force or r_abs <= o.atol_force
        d_ok = rd <= o.rtol_disp
        return {"force": f_ok, "disp": d_ok, "both": f_ok and d_ok, "either": f_ok or d_ok}[o.criterion]

    def _attempt(self, dw: float, p_end: float, step: int, substep: int, frac: float) -> _Trial:
        """Newton iterations for one (sub)increment from the committed state; no commit.
        Every iterate is the material's own response (a learned Newton matrix shapes the
        iterates, never answers for the material)."""
        out = self._iterate(dw, p_end, step, substep, frac)
        if out.trial is None:
            raise NotConverged(out.force_hist, out.reason)
        return out.trial

    def _evaluate(self, H, resp, x_t, p_end, step, force_hist, disp_hist, rd, ref=None):
        """Residual of a trial response on its geometry; records the iteration. ``ref``: the
        force scale of the relative residual (default: this response's reaction or f_ext)."""
        asm, upd = self.asm, self.opt.updated_geometry
        self._observe_trial(step, H, resp)
        bad = ~(np.isfinite(resp.stress).all(axis=(1, 2))
                & np.isfinite(resp.tangent).reshape(self.n_gauss, -1).all(axis=1))
        if bad.any():
            raise NonFiniteResponse(np.flatnonzero(bad), n_qp=self.n_qp)
        geom_t = volume_geometry(x_t[self.spec.conn], self.rule) if upd else self.geom
        f_ext = self._external(x_t, p_end)
        f_int = asm.internal_force(geom_t, resp.stress)
        R = f_ext - f_int
        r_abs = float(np.linalg.norm(R[asm.free_dofs]))
        if ref is None:
            ref = max(float(np.linalg.norm(R[self.bc.dirichlet_dofs])),
                      float(np.linalg.norm(f_ext)))
        rf = r_abs / ref if ref > 0 else (0.0 if r_abs == 0 else np.inf)
        force_hist.append(rf)
        disp_hist.append(rd)
        return _Residual(R, rf, r_abs, ref, geom_t, f_int - f_ext)

    def _iterate(self, dw: float, p_end: float, step: int, substep: int, frac: float) -> _Outcome:
        """One Newton attempt: the trial that converged, or None with the reason."""
        o, asm, t0 = self.opt, self.asm, time.perf_counter()
        self._linear.reset()
        upd = o.updated_geometry
        x_n = self.x if upd else self.x0
        D = self.bc.dirichlet_dofs
        prescribed = np.zeros(asm.n_dofs)
        prescribed[D] = dw * self.bc.dirichlet_pattern
        # iteration 0: committed stress and tangent on x_n
        x_load = x_n if (upd and o.pressure_stiffness) else None
        R = self._external(x_n, p_end) - asm.internal_force(self.geom, self.model.stress)
        du = prescribed.copy()
        last = self._last_increment
        if o.predictor == "extrapolate" and last is not None and last[1] != 0 and dw != 0:
            du[asm.free_dofs] = last[0][asm.free_dofs] * (dw / last[1])
        else:
            K, lift = asm.stiffness(self.geom, self._newton_tangent(self.model.tangent), x_load,
                                    p_end, prescribed)
            du[asm.free_dofs] = self._solve(K, R[asm.free_dofs] - lift)
        if o.perturbation:
            xi = np.random.default_rng([o.perturbation_seed, step, substep,
                                        int(round(frac * 2**20))])
            du[asm.free_dofs] *= 1 + o.perturbation * xi.standard_normal(len(asm.free_dofs))
        rd = 1.0
        fh, dh = [], []
        xs, fs = [], []  # Anderson history: iterates and their Newton steps (free DOFs)
        H = None
        best, stall = np.inf, 0   # the stagnation rule's progress count
        best_trial = None
        self._shaped, self._soften_ok, self._softened = None, True, False
        back = None               # (iterate, residual, tangent, x) before a softened correction
        corrections = []          # relative size max|ΔH| / max|H| of each Newton correction
        if self.secant is not None:
            self.secant.reset_trials()
        for k in range(1, o.max_iter + 1):
            U = du.reshape(-1, 3)
            x_t = x_n + U if upd else x_n
            H_prev, H = H, asm.gradient(self.geom, U)
            if H_prev is not None:
                corrections.append(float(np.abs(H - H_prev).max())
                                   / max(float(np.abs(H).max()), 1e-300))
            self._check_geometry(x_t, H)
            resp = self.model.trial(H)
            if self._shaped is not None:
                resp = replace(resp, used_predictor=self._shaped)
            self.trials_total += 1
            res = self._evaluate(H, resp, x_t, p_end, step, fh, dh, rd)
            info = IterationInfo(step, substep, frac, k, res.rf, rd, time.perf_counter() - t0)
            if self.progress is not None:
                self.progress(info)
            self.observers.on_iteration(info)
            trial = _Trial(U.copy(), H, res.geom, x_t, res.reaction, self.top_uz + dw, p_end,
                           fh, dh)
            if self._converged(res.rf, rd, res.r_abs):
                return _Outcome(trial, H, fh, ref=res.ref)
            if back is not None and res.rf > SOFTENED_RISE * back[1].rf:
                # a softened (learned or secant) matrix that made the residual rise is not
                # used again in this attempt: the iterate before it is corrected with eq. 9
                # (a wrong model costs a round, never convergence)
                self._soften_ok, self._shaped, self._softened = False, None, False
                self.softened_dropped += 1
                du, (res, tangent_b, x_b) = back[0], back[1:]
                xs.clear(), fs.clear()
                K, _ = asm.stiffness(res.geom, self._newton_tangent(tangent_b),
                                     x_b if (upd and o.pressure_stiffness) else None, p_end)
                du[asm.free_dofs] += self._solve(K, res.R[asm.free_dofs])
                back = None
                continue
            if not np.isfinite(res.rf) or res.rf > o.divergence:
                return _Outcome(None, H, fh, "diverged")
            # noise-aware stagnation: no progress beyond σ̂ for a while, within the band
            progress = self.noise if np.isfinite(self.noise) else 0.1 * o.rtol_force
            stall = stall + 1 if best - res.rf < progress else 0
            if res.rf < best:
                best, best_trial = res.rf, trial
            if o.noise_every and (stall >= o.stagnation or k == o.max_iter):
                cap = o.rtol_force * (1.0 + o.noise_cap)
                # σ̂ is measured where it decides: none yet, or a stalled tail above its band
                if res.rf <= cap and self._noise_due(step) and not self._within_noise_band(res.rf):
                    tail = corrections[-o.stagnation:] or [0.0]
                    rel = min(max(o.noise_rel, float(np.median(tail))), 10.0 * o.noise_rel)
                    self._measure_noise(trial, res.ref, step, rel)
                if self._within_noise_band(res.rf):
                    self.stagnation_exits += 1
                    return _Outcome(trial, H, fh, ref=res.ref, reason="stagnation")
                if self._within_noise_band(best):
                    # the tail left the band it had reached (a correction the rough map did
                    # not follow): one round re-solves its best iterate, which then commits
                    self.stagnation_exits += 1
                    return self._resolve(best_trial, step, p_end, fh, dh)
            if k == o.max_iter:
                break
            if self.secant is not None:
                self.secant.add_trial(H, resp.stress)
            K, _ = asm.stiffness(res.geom, self._newton_tangent(resp.tangent, resp.stress, H, step),
                                 x_t if (upd and o.pressure_stiffness) else None, p_end)
            back = (du.copy(), res, resp.tangent, x_t) if self._softened else None
            delta = self._solve(K, res.R[asm.free_dofs])
            if o.anderson > 0:
                if o.anderson_restart and len(fh) > 1 and fh[-1] > o.anderson_restart * fh[-2]:
                    xs.clear(), fs.clear()    # the mixing made it worse: restart the history
                eta = (self.noise / res.rf if o.anderson_noise and np.isfinite(self.noise)
                       and res.rf > 0 else 0.0)
                delta = _anderson(xs, fs, du[asm.free_dofs], delta, o.anderson, noise=eta)
            du[asm.free_dofs] += delta
            nu = np.linalg.norm(du)
            rd = float(np.linalg.norm(delta) / nu) if nu > 0 else 0.0
        return _Outcome(None, H, fh, "maximum iterations reached", ref=res.ref)

    def _resolve(self, tr: _Trial, step, p_end, fh, dh) -> _Outcome:
        """Solve an earlier iterate of the attempt again, so that it is the last trial (under
        restore updates its response is bit-identical) and may commit."""
        resp = self.model.trial(tr.H)
        self.trials_total += 1
        res = self._evaluate(tr.H, resp, tr.x, p_end, step, fh, dh, dh[-1])
        return _Outcome(replace(tr, geom=res.geom, reaction_full=res.reaction), tr.H, fh,
                        ref=res.ref, reason="stagnation")

    def _pooled_noise(self, last: int = 3) -> float:
        """σ̂ from the last measurements, pooled as variances (one ±δ pair is a single sample
        of the noise: measured, two consecutive steps gave 0.007 and 0.021)."""
        v = np.array([x for _, x in self.noise_history[-last:]])
        return float(np.sqrt(np.mean(v ** 2)))

    def _noise_due(self, step: int) -> bool:
        """No σ̂ yet, or the last one is at least noise_every steps old."""
        o, hist = self.opt, self.noise_history
        return bool(o.noise_every) and (not hist or step - hist[-1][0] >= o.noise_every)

    def _measure_noise(self, tr: _Trial, ref: float, step: int, rel: float) -> None:
        """σ̂ at the tail's increment H: the residuals of H ± δ (δ = rel·max|H| in
        seeded random directions at every point) and of H give the second difference
        R⁺ + R⁻ − 2R⁰, which no tangent predicts (the linear part cancels); for independent
        noise of standard deviation σ per evaluation its norm is √6 σ. Then H is solved once
        more, so that the converged state is the last trial (restore updates: bit-identical)."""
        asm, o = self.asm, self.opt
        H = tr.H
        rng = np.random.default_rng([o.noise_seed, step])
        Z = rng.standard_normal(H.shape)
        Z /= np.abs(Z).reshape(len(Z), -1).max(axis=1)[:, None, None]
        delta = rel * float(np.abs(H).max()) * Z
        geom_t = tr.geom
        f_int = []
        for g in (H + delta, H - delta):
            resp = self.model.trial(g)
            self.trials_total += 1
            self._observe_trial(step, g, resp)
            f_int.append(asm.internal_force(geom_t, resp.stress))
        again = self.model.trial(H)
        self.trials_total += 1
        self._observe_trial(step, H, again)
        f0 = asm.internal_force(geom_t, again.stress)
        second = (f_int[0] + f_int[1] - 2.0 * f0)[asm.free_dofs]
        sigma = float(np.linalg.norm(second)) / (np.sqrt(6.0) * ref) if ref > 0 else 0.0
        self.noise_history.append((step, sigma))
        self.noise = self._pooled_noise()
        # the committed reaction is that of the state that commits (the re-solve)
        tr.reaction_full = f0 - self._external(tr.x, tr.pressure)

    def _observe_trial(self, step, H, resp) -> None:
        if self._step_xyz is None:
            self._step_xyz = self.gauss_points()
        self.observers.on_trial(TrialEvent(
            len(self.records), self._step_trials, H, resp, self.model.stress,
            self.model.tangent, self._step_xyz))
        self._step_trials += 1

    def _commit(self, tr: _Trial, step, substep, frac, cuts, t0) -> StepRecord:
        stress_before = self.model.stress
        self.model.commit()
        if self.secant is not None:
            self.secant.commit(tr.H, stress_before, self.model.stress)
        self.observers.on_commit(CommitEvent(len(self.records),
                                             getattr(self.model, "diagnostics", {})))
        self._step_trials, self._step_xyz = 0, None
        self._last_increment = (tr.du.reshape(-1).copy(), tr.top_uz - self.top_uz)
        if self.opt.updated_geometry:
            self.x_geom = tr.x  # the coordinates self.geom was computed on (for restarts)
        self.u += tr.du
        if self.opt.updated_geometry:
            self.geom = tr.geom
        self.grad_acc += tr.H
        self.top_uz, self.pressure = tr.top_uz, tr.pressure
        rtop = tr.reaction_full.reshape(-1, 3)[self.top_nodes].sum(axis=0)
        area = self.spec.facet_area("top", self.x if self.opt.updated_geometry else self.x0,
                                    self.rule)
        fa = -float(rtop[2])
        rec = StepRecord(step, substep, frac, cuts, len(tr.force_hist), tr.force_hist,
                         tr.disp_hist, rtop, fa, area, fa / self.top_area0, fa / area,
                         -self.top_uz / self.height0, self.top_uz, self.pressure,
                         time.perf_counter() - t0, self.trials_total)
        self.records.append(rec)
        return rec

    # ---- restart checkpoints ---------------------------------------------------------------
    def state(self) -> dict:
        """The committed state as arrays (``np.savez``-able): what :meth:`load_state` needs to
        continue exactly as an uninterrupted run (the material keeps its own)."""
        last = self._last_increment
        return dict(u=self.u, grad_acc=self.grad_acc, top_uz=self.top_uz, pressure=self.pressure,
                    step_count=self.step_count, trials_total=self.trials_total,
                    x_geom=self.x_geom,
                    last_du=last[0] if last else np.zeros(0), last_dw=last[1] if last else 0.0,
                    tangent_floor=self._floor if self._floor is not None else np.zeros(0),
                    records=json.dumps([_record_dict(r) for r in self.records]),
                    noise_history=np.array(self.noise_history, float).reshape(-1, 2),
                    matrix_history=np.array(self.matrix_history, np.int64).reshape(-1, 3),
                    **(self.secant.state() if self.secant is not None else {}))

    def load_state(self, st: dict) -> None:
        """Continue from :meth:`state` (arrays as ``np.load`` gives them back)."""
        self.u = st["u"].copy()
        self.grad_acc = st["grad_acc"].copy()
        self.top_uz, self.pressure = float(st["top_uz"]), float(st["pressure"])
        self.step_count, self.trials_total = int(st["step_count"]), int(st["trials_total"])
        if self.opt.updated_geometry:  # exactly the committed geometry, not x0 + u re-rounded
            self.x_geom = st["x_geom"].copy()
            self.geom = volume_geometry(self.x_geom[self.spec.conn], self.rule)
        if "tangent_floor" in st and st["tangent_floor"].size:
            self._floor = st["tangent_floor"].copy()   # from the run's initial tangent
        if st["last_du"].size:
            self._last_increment = (st["last_du"].copy(), float(st["last_dw"]))
        self.records = [StepRecord(**{**d, "reaction_top": np.array(d["reaction_top"])})
                        for d in json.loads(str(st["records"]))]
        if "noise_history" in st and len(st["noise_history"]):
            self.noise_history = [(int(a), float(b)) for a, b in st["noise_history"]]
            self.noise = self._pooled_noise()
        if "matrix_history" in st and len(st["matrix_history"]):
            self.matrix_history = [tuple(int(v) for v in row) for row in st["matrix_history"]]
        if self.secant is not None:
            self.secant.load_state(st)

    # ---- drivers -------------------------------------------------------------------------
    def solve_step(self, inc: Increment) -> list[StepRecord]:
        """Apply one increment with automatic step cutting; returns the committed sub-steps."""
        return list(self.iter_step(inc))

    def iter_step(self, inc: Increment) -> Iterator[StepRecord]:
        """As :meth:`solve_step`, yielding each sub-step record as soon as it is committed."""
        o = self.opt
        step = self.step_count + 1
        p_target = self.pressure if inc.pressure is None else float(inc.pressure)
        remaining, size, cuts, substep = 1.0, 1.0, 0, 0
        t0 = time.perf_counter()
        while remaining > 1e-12:
            f = min(size, remaining)
            p_end = self.pressure + (f / remaining) * (p_target - self.pressure)
            try:
                tr = self._attempt(f * inc.top_uz, p_end, step, substep, f)
            except FEMError as err:
                cuts += 1
                size = 0.5 * f
                if cuts > o.max_cuts or size < o.min_step_fraction:
                    last = (f"step {self.records[-1].step}" if self.records else "the initial state")
                    strain = -self.top_uz / self.height0 + 0.0
                    err.args = (f"step {step}: {err.args[0]} — gave up after {cuts - 1} cut(s) "
                                f"(sub-step {f:.4g} of the increment); last committed state "
                                f"kept ({last}, axial strain {strain:.4%})",)
                    err.step = step
                    raise err
                continue
            rec = self._commit(tr, step, substep, f, cuts, t0)
            t0 = time.perf_counter()
            remaining -= f
            substep += 1
            if remaining <= 1e-12:
                self.step_count = step
                rec.completes_step = True
            yield rec

    def run_loading(self, increments: Iterable[Increment], on_failure: str = "raise",
                    ) -> Iterator[StepRecord]:
        """Apply the increments in turn, yielding every committed (sub)step record.

        on_failure: ``"raise"`` re-raises a :class:`FEMError` (every committed sub-step has
        been yielded before); ``"stop"`` stores it in ``self.failure`` and ends cleanly.
        """
        for inc in increments:
            try:
                yield from self.iter_step(inc)
            except FEMError as err:
                if on_failure == "stop":
                    self.failure = err
                    return
                raise


def _anderson(xs: list, fs: list, x: np.ndarray, f: np.ndarray, depth: int,
              noise: float = 0.0) -> np.ndarray:
    """Anderson-accelerated step (type II, mixing 1) from the iterate x and its Newton step f.

    With ΔX, ΔF the differences of the last ``depth`` iterates and steps, γ minimizes
    ||f − ΔF γ|| and the step becomes f − (ΔX + ΔF) γ (Walker & Ni 2011).
    ``noise`` (η = σ̂ / rf, the material's noise relative to the current residual): columns of
    ΔF within η·||f|| are noise and dropped, and γ is Tikhonov-regularized with
    λ = η² · mean ||ΔF_j||², so that secants dominated by noise are not trusted.
    """
    xs.append(x.copy())
    fs.append(f.copy())
    del xs[:-depth - 1], fs[:-depth - 1]
    if len(fs) < 2:
        return f
    dF = np.diff(np.array(fs), axis=0).T
    dX = np.diff(np.array(xs), axis=0).T
    if noise > 0:
        keep = np.linalg.norm(dF, axis=0) > noise * np.linalg.norm(f)
        if not keep.any():
            return f
        dF, dX = dF[:, keep], dX[:, keep]
        lam = noise ** 2 * float(np.mean(np.sum(dF ** 2, axis=0)))
        gamma = np.linalg.solve(dF.T @ dF + lam * np.eye(dF.shape[1]), dF.T @ f)
    else:
        gamma, *_ = np.linalg.lstsq(dF, f, rcond=None)
    return f - (dX + dF) @ gamma


def _record_dict(r: StepRecord) -> dict:
    d = asdict(r)
    d["reaction_top"] = np.asarray(d["reaction_top"]).tolist()
    return {k: (float(v) if isinstance(v, np.floating) else v) for k, v in d.items()}
