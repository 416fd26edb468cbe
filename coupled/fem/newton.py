"""Incremental Newton–Raphson for the FEM boundary-value problem (section 2.1, eqs. 2–5).

One load step (``Solver.solve_step``), as in the authors' updated-Lagrangian scheme
(YADE ``FEMxDEM/msFEM3D.py``): the first iterate (coupled.fem.predictor); every iteration
evaluates the material at H = ∇Δu = ∂Δu/∂x_n (always measured on the start-of-step
geometry x_n, always from the committed state), integrates f_int = ∫ Bᵀσ dΩ and
K = ∫ BᵀDB dΩ on the trial geometry x_n + Δu (material tangent only; no geometric
stiffness), adds the follower confining pressure −p n on the current lateral faces (its
load stiffness included by default) and solves K δ = R on the free DOFs (Anderson-mixed,
optionally bounded: coupled.fem.acceleration), until the force residual ||R_free|| ≤ rtol_force · max(||reaction||,
||f_ext||); then geometry, material state and strain are committed.
An increment that fails (no convergence, an inverted element, a non-finite response, a
singular tangent) is retried from the committed state at half the size, up to
``max_cuts`` times. ``updated_geometry=False``: the small-strain, fixed-geometry problem.

The parts of the solver, their public names importable from here as before: ``stepping``
(the step loop and its cuts), ``predictor`` (the first iterate), ``residual``,
``convergence`` (the force criterion), ``matrices`` (the Newton matrix, its linear solve;
``secant``: the learned matrix's protocol), ``acceleration`` (the correction: Anderson, the
iterate bound), ``records``
(records, checkpoints), ``loading``, ``options``, ``errors``.
"""
from __future__ import annotations

import time
from dataclasses import replace
from typing import Callable, Iterable

import numpy as np

from ..observers import CommitEvent, Observer, Observers, TrialEvent
from .acceleration import Corrections
from .assembly import Assembler
from .boundary import BoundaryConditions
from .convergence import Convergence
from .element import HexS2Rule, volume_geometry
from .errors import (ElementInversion, FEMError, LinearSolverError, NonFiniteResponse,
                     NotConverged)
from .linear import Reuse
from .loading import Increment, axial_loading, load_schedule
from .matrices import SOFTENED_RISE, NewtonMatrices, isotropic_part
from .mesh import Specimen
from .options import SolverOptions
from .predictor import Predictors
from .records import Checkpointing, IterationInfo, StepRecord, TrialState
from .residual import Residuals
from .secant import NewtonMatrix
from .stepping import StepLoop

__all__ = ["ElementInversion", "FEMError", "Increment", "IterationInfo", "LinearSolverError",
           "NonFiniteResponse", "NotConverged", "SOFTENED_RISE", "Solver", "SolverOptions",
           "StepRecord", "axial_loading", "isotropic_part", "load_schedule"]


class Solver(NewtonMatrices, Corrections, Predictors, Residuals, Convergence, Checkpointing,
             StepLoop):
    """Quasi-static FEM driver on one specimen with one constitutive model.

    model: anything implementing ``coupled.constitutive.Constitutive`` with
    ``n_points = n_elements * rule.n_qp`` (element-major Gauss points).
    pressure: confining pressure already acting at the start (Pa, compression positive);
    the initial state should be in equilibrium with it (e.g. initial stress −p0 I).
    progress: optional callable(IterationInfo).
    observers: :class:`coupled.observers.Observer` instances told of every iteration, trial
    and commit (the solve log, progress).
    newton_matrix: a learned Newton matrix for the corrections (the warm start, kind
    "secant"); first_iterate_model: a learned response for the first iterate (kind
    "response"; coupled.fem.predictor).
    """

    def __init__(self, specimen: Specimen, model, bc: BoundaryConditions,
                 options: SolverOptions | None = None, rule: HexS2Rule | None = None,
                 pressure: float = 0.0, progress: Callable[[IterationInfo], None] | None = None,
                 observers: Iterable[Observer] = (), newton_matrix: NewtonMatrix | None = None,
                 first_iterate_model: NewtonMatrix | None = None):
        self.spec = specimen
        self.model = model
        self.bc = bc
        self.opt = options or SolverOptions()
        self.rule = rule or HexS2Rule()
        self.progress = progress
        self.observers = Observers(observers)
        self.newton_matrix = newton_matrix
        # a learned response: the step's first iterate (coupled.fem.predictor)
        self.first_iterate_model = first_iterate_model
        self._first_pair = None     # the attempt's first iterate (H used, H non-ML, trusted)
        self._shaped = None         # points whose current iterate a learned matrix shaped
        self._learned_ok = True     # a learned matrix may shape this attempt's iterates
        self._learned_used = False  # the last correction's matrix was learned (guarded)
        self.softened_dropped = 0   # attempts in which one made the residual rise (dropped)
        self.matrix_history: list[tuple[int, int, int]] = []   # (step, learned, fallback)
        self._step_trials = 0       # trials of the current (sub)step, failed attempts included
        self._step_xyz = None       # its Gauss point coordinates at the start
        self.bounded_corrections = 0   # Newton corrections iterate_bound scaled back
        # the cost since the last commit (StepRecord): DEM steps, trials of failed attempts;
        # the trials of this attempt
        self._step_dem_steps = self._failed_rounds = self._attempt_rounds = 0
        self._straight = getattr(model, "straight_dem_steps", None)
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
        self.kept_fraction = 1.0   # sub-step size a cut left (solver.keep_cut), of a load step
        self.records: list[StepRecord] = []
        self._last_increment = None   # (Δu, platen Δu_z) of the last committed (sub)step
        self.x_geom = self.x0
        self.failure: FEMError | None = None
        self.top_nodes = np.unique(bc.axial_dofs // 3)
        self.top_area0 = specimen.facet_area("top", self.x0, self.rule)
        self.height0 = specimen.height
        self._floor = (self.opt.tangent_floor * isotropic_part(np.mean(model.tangent, axis=0))
                       if self.opt.tangent_floor > 0 else None)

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

    def _attempt(self, dw: float, p_end: float, step: int, substep: int,
                 frac: float) -> TrialState:
        """One Newton attempt for one (sub)increment from the committed state, no commit:
        the trial that converged, or NotConverged (a FEMError: the step loop cuts). Every
        iterate is the material's own response (a learned Newton matrix shapes the iterates,
        never answers for the material)."""
        self._attempt_rounds = 0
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
        du = self._first_iterate(dw, p_end, step, substep, frac, prescribed, x_load, R)
        rd = 1.0                  # ||δ|| / ||Δu|| of the last correction (recorded)
        fh, dh = [], []
        xs, fs = [], []  # Anderson history: iterates and their Newton steps (free DOFs)
        self._shaped, self._learned_ok, self._learned_used = None, True, False
        back = None               # (iterate, residual, tangent, x) before a learned correction
        bound = None              # iterate_bound's trust radius in max|∇Δu| (set at round 1)
        for k in range(1, o.max_iter + 1):
            U = du.reshape(-1, 3)
            x_t = x_n + U if upd else x_n
            H = asm.gradient(self.geom, U)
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
            if self._converged(res):
                return TrialState(U.copy(), H, res.geom, x_t, res.reaction, self.top_uz + dw,
                                  p_end, fh, dh)
            if back is not None and res.rf > SOFTENED_RISE * back[1].rf:
                # a learned matrix that made the residual rise is not used again in this
                # attempt: the iterate before it is corrected with eq. 9 (a wrong model
                # costs a round, never convergence)
                self._learned_ok, self._shaped, self._learned_used = False, None, False
                self.softened_dropped += 1
                du, (res, tangent_b, x_b) = back[0], back[1:]
                xs.clear(), fs.clear()
                K, _ = asm.stiffness(res.geom, self._newton_tangent(tangent_b),
                                     x_b if (upd and o.pressure_stiffness) else None, p_end)
                du[asm.free_dofs] += self._solve(K, res.R[asm.free_dofs])
                back = None
                continue
            if self._diverged(res):
                raise NotConverged(fh, "diverged")
            if k >= o.max_iter:
                break
            K, _ = asm.stiffness(res.geom, self._newton_tangent(resp.tangent, resp.stress, H, step),
                                 x_t if (upd and o.pressure_stiffness) else None, p_end)
            back = (du.copy(), res, resp.tangent, x_t) if self._learned_used else None
            delta, bound = self._correction(K, res, du, (xs, fs), H, dw, bound)
            du[asm.free_dofs] += delta
            nu = np.linalg.norm(du)
            rd = float(np.linalg.norm(delta) / nu) if nu > 0 else 0.0
        raise NotConverged(fh, "maximum iterations reached")

    def _observe_trial(self, step, H, resp) -> None:
        if self._step_xyz is None:
            self._step_xyz = self.gauss_points()
        self.observers.on_trial(TrialEvent(
            len(self.records), self._step_trials, H, resp, self.model.stress,
            self.model.tangent, self._step_xyz))
        self._step_trials += 1
        self._attempt_rounds += 1
        self._step_dem_steps += sum(int(r.dem_steps) for r in resp.solves.values())

    def _commit(self, tr: TrialState, step, substep, frac, cuts, t0) -> StepRecord:
        self.model.commit()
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
                         time.perf_counter() - t0, self.trials_total,
                         dem_steps=self._step_dem_steps,
                         straight_dem_steps=int(self._straight(tr.H)) if self._straight else 0,
                         failed_rounds=self._failed_rounds,
                         **self._first_iterate_record(tr.H))
        self._step_dem_steps = self._failed_rounds = 0
        self.records.append(rec)
        return rec
