"""Surrogate-assisted Newton: a predictor answers the trials, the DEM judges every commit.

:class:`WarmStartPool` wraps an :class:`~coupled.pool.RVEPool` and implements the same
constitutive interface. In a load step the Newton iterations run on the predictor's stress
and tangent wherever it is trusted (pure DEM elsewhere, every iteration); once Newton has
converged, ``verify`` solves every predicted point by DEM from its committed state at the
converged increment, the FEM re-checks equilibrium with those responses, and from then on
until the commit every trial is DEM. Only DEM states are ever committed; the log marks the
solves of warm-started points with ``used_predictor``.

``coupled`` knows the predictor only through :class:`Predictor` below; ``surrogate``
provides one trained on ``rve_solve`` records.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Protocol

import numpy as np

from .constitutive import Material, MaterialStats, Response


class Predictor(Protocol):
    def predict(self, stress_before: np.ndarray, tangent_before: np.ndarray,
                grad_du: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n,3,3), (n,3,3,3,3), (n,3,3) -> stress (n,3,3), tangent (n,3,3,3,3), trusted (n,)."""


class TangentPredictor:
    """The simplest predictor: σ ≈ σ_n + D_n : sym(∇Δu) with the committed eq. 9 tangent,
    trusted everywhere (a baseline, and what a surrogate must beat)."""

    def predict(self, stress_before, tangent_before, grad_du):
        eps = 0.5 * (grad_du + np.swapaxes(grad_du, 1, 2))
        return (stress_before + np.einsum("nijkl,nkl->nij", tangent_before, eps),
                tangent_before, np.ones(len(grad_du), bool))


class WarmStartPool(Material):
    """``tangent``: the Newton matrix of predictor iterations uses the committed DEM tangent
    ("committed", default: it only steers the iterations, and a learned tangent can be far
    off) or the predicted one ("predicted")."""

    def __init__(self, pool, predictor: Predictor, tangent: str = "committed"):
        if tangent not in ("committed", "predicted"):
            raise ValueError(f"tangent must be 'committed' or 'predicted', got {tangent!r}")
        self.pool, self.predictor, self.tangent_source = pool, predictor, tangent
        self._exact = False
        self._predicted = np.zeros(pool.n_points, bool)
        self.predictions = 0        # predictor evaluations (trial rounds answered by it)
        self.verifications = 0
        self.rejections = 0         # verifications after which the step needed more DEM
        self._after_verify = None   # DEM trials since the verification of this step
        self._streak = 0            # consecutive rejected steps
        self._pure_steps = 0        # back-off: steps left to run as pure DEM
        self.backoff = (2, 4)       # after 2 rejected steps in a row, 4 steps without predictor

    # the committed state and the run's services are the pool's
    @property
    def n_points(self) -> int:
        return self.pool.n_points

    @property
    def stress(self) -> np.ndarray:
        return self.pool.stress

    @property
    def tangent(self) -> np.ndarray:
        return self.pool.tangent

    @property
    def diagnostics(self) -> dict:
        return self.pool.diagnostics

    def plan_diagnostics(self, points) -> None:
        self.pool.plan_diagnostics(points)

    def save_states(self, folder) -> None:
        self.pool.save_states(folder)

    def reload_states(self, folder) -> None:
        self.pool.reload_states(folder)

    def close(self) -> None:
        self.pool.close()

    def trial(self, grad_du: np.ndarray) -> Response:
        if self._pure_steps > 0:
            self._exact = True      # backing off: this step is pure DEM
        if self._exact:
            if self._after_verify is not None:
                self._after_verify += 1
            return self.pool.trial(grad_du)
        s, d, trusted = self.predictor.predict(self.pool.stress, self.pool.tangent, grad_du)
        s, d = np.array(s, float), np.array(d, float)
        if self.tangent_source == "committed":
            d = self.pool.tangent.copy()
        trusted = np.asarray(trusted, bool) & np.isfinite(s).all(axis=(1, 2)) & \
            np.isfinite(d).reshape(len(d), -1).all(axis=1)
        self.predictions += 1
        self._predicted |= trusted
        solves = {}
        if not trusted.all():       # the guard: pure DEM where the predictor is unsure
            dem = self.pool.trial(grad_du, points=np.flatnonzero(~trusted))
            s[~trusted], d[~trusted] = dem.stress[~trusted], dem.tangent[~trusted]
            solves = dem.solves
        return Response(s, d, solves=solves)

    def verify(self, grad_du: np.ndarray) -> Response | None:
        """The DEM's answer at the converged increment (None: the trial already was DEM)."""
        if self._exact or not self._predicted.any():
            return None
        self.verifications += 1
        self._exact = True
        self._after_verify = -1     # the verifying round itself is not a rejection
        return self.pool.trial(grad_du, used_predictor=self._predicted.copy())

    def commit(self) -> None:
        """Commit; a predictor whose verifications keep failing is set aside for a while
        (a warm start that does not pay must not keep costing)."""
        self.pool.commit()
        if self._pure_steps > 0:
            self._pure_steps -= 1
        elif self._after_verify is not None:
            rejected = self._after_verify > 0
            self.rejections += rejected
            self._streak = self._streak + 1 if rejected else 0
            if self._streak >= self.backoff[0]:
                self._pure_steps, self._streak = self.backoff[1], 0
        self._exact = False
        self._after_verify = None
        self._predicted[:] = False

    def stats(self) -> MaterialStats:
        return replace(self.pool.stats(), predictor={
            "predictions": self.predictions, "verifications": self.verifications,
            "rejections": self.rejections})
