"""When a Newton attempt has converged (mixed into :class:`~coupled.fem.newton.Solver`): the
force criterion, the one the solver has (docs/fem.md; the authors' displacement criterion
and the noise-aware acceptance were measured and retired: coupled.scene.RETIRED)."""
from __future__ import annotations

import numpy as np

from .records import Residual


class Convergence:
    """The convergence test of the solver (whose options these methods use)."""

    def _converged(self, res: Residual) -> bool:
        """||R_free|| <= rtol_force · max(||reaction||, ||f_ext||) (eqs. 3–5), or
        ||R_free|| <= atol_force."""
        o = self.opt
        return res.rf <= o.rtol_force or res.r_abs <= o.atol_force

    def _diverged(self, res: Residual) -> bool:
        """A non-finite residual, or one beyond ``divergence``: the attempt is lost."""
        return not np.isfinite(res.rf) or res.rf > self.opt.divergence
