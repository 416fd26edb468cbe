"""The Newton matrix and its linear solve (mixed into :class:`~coupled.fem.newton.Solver`):
eq. 9, replaced by a learned matrix where it is trusted (the warm start,
coupled.fem.secant.NewtonMatrix), floored by the isotropic part of the initial tangent;
K δ = R by the linear solver of coupled.fem.linear."""
from __future__ import annotations

from itertools import accumulate

import numpy as np

from .errors import LinearSolverError
from .linear import LinearSolveFailed, solve_linear


SOFTENED_RISE = 1.2
"""A learned Newton matrix whose correction raised the residual by more than this factor is
dropped for the rest of the attempt."""


def isotropic_part(tangent: np.ndarray) -> np.ndarray:
    """3K J + 2G K of a 3×3×3×3 tensor: K = C_iijj/9, G = (C_ijij − C_iijj/3)/10."""
    eye = np.eye(3)
    bulk = np.einsum("iijj->", tangent) / 9.0
    shear = (np.einsum("ijij->", tangent) - 3.0 * bulk) / 10.0
    vol = np.einsum("ij,kl->ijkl", eye, eye) / 3.0
    sym = 0.5 * (np.einsum("ik,jl->ijkl", eye, eye) + np.einsum("il,jk->ijkl", eye, eye))
    return 3.0 * bulk * vol + 2.0 * shear * (sym - vol)


class NewtonMatrices:
    """The solver's Newton matrix (whose attributes these methods use)."""

    def _newton_tangent(self, tangent: np.ndarray, stress: np.ndarray | None = None,
                        H: np.ndarray | None = None, step: int | None = None) -> np.ndarray:
        """The Newton matrix's tangent: eq. 9, replaced by a learned matrix where one is
        given and trusted (at an iterate H with its trial stress), and floored (if asked);
        the stress never sees it."""
        self._learned_used = False
        if (self.newton_matrix is not None and H is not None and self._learned_ok
                and not self.past_peak):
            learned, trusted = self.newton_matrix.matrix(stress, tangent, H)
            tangent = np.where(trusted[:, None, None, None, None], learned, tangent)
            self._shaped = np.asarray(trusted, bool)
            self._learned_used = bool(self._shaped.any())
            n = int(self._shaped.sum())
            if self.matrix_history and self.matrix_history[-1][0] == step:
                _, a, b = self.matrix_history[-1]
                self.matrix_history[-1] = (step, a + n, b + len(trusted) - n)
            else:
                self.matrix_history.append((step, n, len(trusted) - n))
        return tangent if self._floor is None else tangent + self._floor

    @property
    def past_peak(self) -> bool:
        """A committed (sub)step's deviatoric axial stress |σ_a − p| fell below an earlier
        one's (derived from the records, so a resumed run decides as the uninterrupted one).
        A learned matrix shapes the iterates only before that: past the peak equally valid
        equilibrium paths part (a localized one among them), and a matrix softer than eq. 9
        steered Newton onto another branch than the reference's — measured on the small
        default scene at rtol_force 0.01, 4 sub-steps: 7.5x the converged members' median
        DEM steps, one sub-step's iterates at max|∇Δu| 0.07 against the reference's ≤ 0.001
        (docs/surrogate.md)."""
        dev = [abs(r.nominal_axial_stress - r.pressure) for r in self.records]
        return any(d < top for d, top in zip(dev[1:], accumulate(dev, max)))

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

