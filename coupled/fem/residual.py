"""The residual of a trial (mixed into :class:`~coupled.fem.newton.Solver`): the trial
geometry's validity, the external loads (follower pressure, body force), f_int = ∫Bᵀσ and
the relative force residual of eqs. 2–5."""
from __future__ import annotations

import numpy as np

from .element import jacobian_quality, volume_geometry
from .errors import ElementInversion, NonFiniteResponse
from .records import Residual


class Residuals:
    """A trial's residual on its geometry (the solver's attributes are these methods')."""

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

    def _evaluate(self, H, resp, x_t, p_end, step, force_hist, disp_hist, rd) -> Residual:
        """Residual of a trial response on its geometry, relative to the larger of its
        reaction and f_ext; records the iteration."""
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
        ref = max(float(np.linalg.norm(R[self.bc.dirichlet_dofs])),
                  float(np.linalg.norm(f_ext)))
        rf = r_abs / ref if ref > 0 else (0.0 if r_abs == 0 else np.inf)
        force_hist.append(rf)
        disp_hist.append(rd)
        return Residual(R, rf, r_abs, ref, geom_t, f_int - f_ext)
