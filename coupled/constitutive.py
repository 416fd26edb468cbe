"""The constitutive interface between the FEM and whatever answers at its Gauss points.

The FEM (``coupled.fem``) sees only this protocol; a DEM RVE pool, the analytic materials
in ``coupled.fem.materials`` and, later, a surrogate-assisted pool all implement it.

Semantics (one load step, Guo & Zhao 2016 section 2, Fig. 1):

* ``stress`` / ``tangent`` are the *committed* state: the Cauchy stress σ (tension positive,
  Pa) and the tangent D (eq. 9 for an RVE) at the start of the current step.
* ``trial(grad_du)`` evaluates the response at the end of the step for the
  displacement-gradient increment ∇Δu (n, 3, 3) measured on the start-of-step configuration
  (rotation included), *always from the committed state*: calling it twice with different
  increments is two independent trials, never an accumulation.
* ``commit()`` makes the last trial the committed state (after Newton converged).
* optional ``verify(grad_du) -> Response | None``: a model whose trials are approximate
  (incremental RVE updates, a surrogate predictor) re-solves the converged increment exactly;
  the FEM re-checks equilibrium with that response and only it may commit. ``None`` means
  the last trial already was exact.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Response:
    """Stress and tangent at every Gauss point at the end of a trial increment."""

    stress: np.ndarray   # (n, 3, 3) Cauchy stress, Pa, tension positive
    tangent: np.ndarray  # (n, 3, 3, 3, 3) dσ_ij / d(∇Δu)_kl, Pa

    def __post_init__(self):
        n = self.stress.shape[0]
        if self.stress.shape != (n, 3, 3) or self.tangent.shape != (n, 3, 3, 3, 3):
            raise ValueError(
                f"Response shapes must be (n,3,3) and (n,3,3,3,3), got "
                f"{self.stress.shape} and {self.tangent.shape}")


@runtime_checkable
class Constitutive(Protocol):
    """What the FEM needs from a material at its n Gauss points."""

    @property
    def n_points(self) -> int: ...

    @property
    def stress(self) -> np.ndarray: ...

    @property
    def tangent(self) -> np.ndarray: ...

    def trial(self, grad_du: np.ndarray) -> Response: ...

    def commit(self) -> None: ...


class CommittedState:
    """The read side of the protocol for models that keep their committed state in
    ``self._stress`` (n, 3, 3) and ``self._tangent`` (n, 3, 3, 3, 3)."""

    _stress: np.ndarray
    _tangent: np.ndarray

    @property
    def n_points(self) -> int:
        return self._stress.shape[0]

    @property
    def stress(self) -> np.ndarray:
        return self._stress

    @property
    def tangent(self) -> np.ndarray:
        return self._tangent
