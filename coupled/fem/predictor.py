"""The first iterate of a Newton attempt (mixed into :class:`~coupled.fem.newton.Solver`).

``solver.predictor`` (coupled.fem.options):

* ``tangent``: K_n δ = R_n with the committed tangent (the Newton matrix's, as the authors);
* ``extrapolate``: the last committed increment scaled to this step's platen increment
  ("tangent" at the first step);
* ``secant``: K_n δ = R_n with every point's committed eq. 9 tangent softened along its last
  committed increment by that increment's secant (coupled.fem.secant.SecantPairs.
  along_committed), the step solved once with a cheap material model built from what the
  material did last ("extrapolate" at the first step).

A failed attempt may hand its best iterate to the next one (``solver.stall_cut``): the
halved sub-step then starts from it, scaled to the sub-step, whatever the predictor. An
ensemble member perturbs the first iterate (``solver.perturbation``) after all of this.
"""
from __future__ import annotations

import numpy as np


class Predictors:
    """The solver's first iterates (whose attributes these methods use)."""

    def _first_iterate(self, dw: float, p_end: float, step: int, substep: int, frac: float,
                       prescribed: np.ndarray, x_load, R: np.ndarray, seed=None) -> np.ndarray:
        """Δu (all DOFs) of the attempt's first trial. ``seed``: (Δu, platen Δu_z) of an
        earlier attempt's best iterate, scaled to this one instead of any predictor."""
        o, asm = self.opt, self.asm
        free = asm.free_dofs
        du = prescribed.copy()
        last = self._last_increment if seed is None else seed
        kind = o.predictor if seed is None else "extrapolate"
        if kind == "secant" and self._pairs.committed is not None:
            D = self._pairs.along_committed(self.model.tangent)
            K, lift = asm.stiffness(self.geom, D if self._floor is None else D + self._floor,
                                    x_load, p_end, prescribed)
            du[free] = self._solve(K, R[free] - lift)
        elif kind != "tangent" and last is not None and last[1] != 0 and dw != 0:
            du[free] = last[0][free] * (dw / last[1])
        else:
            K, lift = asm.stiffness(self.geom, self._newton_tangent(self.model.tangent), x_load,
                                    p_end, prescribed)
            du[free] = self._solve(K, R[free] - lift)
        if o.perturbation:
            xi = np.random.default_rng([o.perturbation_seed, step, substep,
                                        int(round(frac * 2**20))])
            du[free] *= 1 + o.perturbation * xi.standard_normal(len(free))
        return du
