"""The first iterate of a Newton attempt (mixed into :class:`~coupled.fem.newton.Solver`).

``solver.predictor`` (coupled.fem.options):

* ``tangent``: K_n δ = R_n with the committed tangent (the Newton matrix's, as the authors);
* ``extrapolate``: the last committed increment scaled to this step's platen increment
  ("tangent" at the first step).

A learned first iterate (``first_iterate_model``, the warm start of issue 23: a model of
kind "response" from ``femxdem train --kind response``) replaces the non-ML one: the step is
solved with the model as the material, Δσ = D_L(σ_n, D_n, H) : H at every point where it is
trusted (the committed eq. 9 tangent elsewhere), D_L re-evaluated at the new H
``LEARNED_SWEEPS`` times; the DEM then evaluates that iterate as any other. At every commit
the first iterate's distance to the committed increment is recorded (StepRecord
.first_distance), and with the model also the distance the non-ML iterate would have had
(.nonml_distance: free, since it is computed but not solved). After ``LEARNED_STRIKES``
committed steps whose learned iterate lay farther than the non-ML one, the model is off for
the rest of the run. (The issue words the test as "first residual higher"; the non-ML
iterate's residual would cost a DEM solve per step, its distance to where the step
committed costs nothing and is what a first iterate is for.)

An ensemble member perturbs the first iterate (``solver.perturbation``) after all of this.
"""
from __future__ import annotations

import numpy as np

LEARNED_SWEEPS = 3
"""Re-evaluations of the learned matrix at the learned iterate (it depends on H's direction
and size)."""
LEARNED_STRIKES = 2
"""Committed steps whose learned first iterate lay farther from the committed increment than
the non-ML one after which the model is off for the run."""


def learned_lost(records) -> list[int]:
    """The load steps of the committed (sub)steps whose learned first iterate lay farther
    from the committed increment than the non-ML one would have."""
    return [r.step for r in records
            if r.nonml_distance is not None and r.first_distance > r.nonml_distance]


class Predictors:
    """The solver's first iterates (whose attributes these methods use)."""

    def _first_iterate(self, dw: float, p_end: float, step: int, substep: int, frac: float,
                       prescribed: np.ndarray, x_load, R: np.ndarray) -> np.ndarray:
        """Δu (all DOFs) of the attempt's first trial."""
        o, asm = self.opt, self.asm
        free = asm.free_dofs
        du = prescribed.copy()
        last, kind = self._last_increment, o.predictor
        if kind != "tangent" and last is not None and last[1] != 0 and dw != 0:
            du[free] = last[0][free] * (dw / last[1])
        else:
            K, lift = asm.stiffness(self.geom, self._newton_tangent(self.model.tangent), x_load,
                                    p_end, prescribed)
            du[free] = self._solve(K, R[free] - lift)
        nonml, trusted = None, None
        if self.learned_on:
            nonml = asm.gradient(self.geom, du.reshape(-1, 3))
            du, trusted = self._learned_first(du, prescribed, x_load, p_end, R)
        if o.perturbation:
            xi = np.random.default_rng([o.perturbation_seed, step, substep,
                                        int(round(frac * 2**20))])
            du[free] *= 1 + o.perturbation * xi.standard_normal(len(free))
        self._first_pair = (asm.gradient(self.geom, du.reshape(-1, 3)), nonml, trusted)
        return du

    @property
    def learned_on(self) -> bool:
        """A learned first iterate is given and has not lost LEARNED_STRIKES steps yet."""
        return (self.first_iterate_model is not None
                and len(learned_lost(self.records)) < LEARNED_STRIKES)

    def _learned_first(self, du, prescribed, x_load, p_end, R):
        """The step solved with the learned response as the material (the module's doc):
        (Δu, share of the points where the model was trusted at the last sweep)."""
        asm, free = self.asm, self.asm.free_dofs
        stress, tangent = self.model.stress, self.model.tangent
        for _ in range(LEARNED_SWEEPS):
            H = asm.gradient(self.geom, du.reshape(-1, 3))
            D, trusted = self.first_iterate_model.matrix(stress, tangent, H)
            D = np.where(np.asarray(trusted, bool)[:, None, None, None, None], D, tangent)
            K, lift = asm.stiffness(self.geom, D if self._floor is None else D + self._floor,
                                    x_load, p_end, prescribed)
            du = prescribed.copy()
            du[free] = self._solve(K, R[free] - lift)
        return du, float(np.mean(trusted))

    def _first_iterate_record(self, H_committed) -> dict:
        """StepRecord fields of the committed attempt's first iterate (the module's doc)."""
        if self._first_pair is None:
            return {}
        used, nonml, trusted = self._first_pair
        n = float(np.linalg.norm(H_committed)) or 1.0
        dist = lambda h: float(np.linalg.norm(h - H_committed) / n)  # noqa: E731
        return dict(first_distance=dist(used),
                    nonml_distance=None if nonml is None else dist(nonml),
                    learned_trusted=trusted)
