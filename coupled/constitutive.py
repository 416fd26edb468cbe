"""The constitutive interface between the FEM and whatever answers at its Gauss points.

The FEM (``coupled.fem``) sees only this interface; the DEM RVE pool (``coupled.pool``) and
the analytic materials of ``coupled.fem.materials`` implement it.

Semantics (one load step, Guo & Zhao 2016 section 2, Fig. 1):

* ``stress`` / ``tangent`` are the *committed* state: the Cauchy stress σ (tension positive,
  Pa) and the tangent D (eq. 9 for an RVE) at the start of the current step.
* ``trial(grad_du)`` evaluates the response at the end of the step for the
  displacement-gradient increment ∇Δu (n, 3, 3) measured on the start-of-step configuration
  (rotation included), *always from the committed state*: calling it twice with different
  increments is two independent trials, never an accumulation.
* ``commit()`` makes the last trial the committed state (after Newton converged).

:class:`Material` adds the optional parts a run uses, each with a no-op default, so that
the run loop never probes its material: ``plan_diagnostics``, ``save_states`` /
``reload_states`` (restart checkpoints), ``stats`` and ``close``; and one a solver uses:
``straight_dem_steps`` (what one straight solve of given increments costs, the unit of the
run's cost in full-solve equivalents).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class TrialResult:
    """One RVE solve of a Newton round, as its worker reports it (one Gauss point)."""

    stress: np.ndarray       # (3, 3) Love stress, eq. 6, Pa
    tangent: np.ndarray      # (3, 3, 3, 3) eq. 9, Pa
    dem_steps: int           # DEM steps the solve cost (steps replayed after a restore included)
    seconds: float           # worker wall seconds (restore, stepping, homogenization)
    step_seconds: float      # of which DEM stepping
    worker: int
    restored: bool = False   # started by restoring the start-of-step state
    repeated: bool = False   # the same ∇Δu as the point's previous trial: answered, not solved


@dataclass(frozen=True)
class Response:
    """Stress and tangent at every Gauss point at the end of a trial increment.

    ``solves``: the DEM solves behind it, by Gauss point (only the points solved this round;
    empty for analytic materials). ``used_predictor``: (n,) points whose iterate the warm
    start's learned Newton matrix shaped (the solver sets it; the solve log stores it);
    None when no learned matrix was involved.
    """

    stress: np.ndarray   # (n, 3, 3) Cauchy stress, Pa, tension positive
    tangent: np.ndarray  # (n, 3, 3, 3, 3) dσ_ij / d(∇Δu)_kl, Pa
    solves: Mapping[int, TrialResult] = field(default_factory=dict)
    used_predictor: np.ndarray | None = None

    def __post_init__(self):
        n = self.stress.shape[0]
        if self.stress.shape != (n, 3, 3) or self.tangent.shape != (n, 3, 3, 3, 3):
            raise ValueError(
                f"Response shapes must be (n,3,3) and (n,3,3,3,3), got "
                f"{self.stress.shape} and {self.tangent.shape}")


@dataclass(frozen=True)
class MaterialStats:
    """What a material's work cost so far (zeros for analytic materials)."""

    solves: int = 0            # DEM solves (repeated trials not counted)
    dem_steps: int = 0
    rounds: int = 0            # worker rounds of any kind
    wall: float = 0.0          # master seconds waiting for rounds
    worker_wall: float = 0.0   # the busiest worker's command seconds, summed over rounds
    dem_wall: float = 0.0      # the busiest worker's DEM stepping seconds, summed over rounds
    restores: int = 0          # RVE restores to the start-of-step state
    workers: int = 0

    @property
    def transport(self) -> float:
        """Seconds the master waited beyond the busiest worker (messages, load imbalance)."""
        return max(0.0, self.wall - self.worker_wall)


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


class Material:
    """A :class:`Constitutive` with the optional parts a run uses, as no-op defaults.

    Subclasses keep their committed state in ``self._stress`` (n, 3, 3) and
    ``self._tangent`` (n, 3, 3, 3, 3) and implement ``trial`` and ``commit``.
    """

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

    @property
    def diagnostics(self) -> dict:
        """Microstructure of the committed state by name, (n, ...) arrays (none here)."""
        return {}

    def straight_dem_steps(self, grad_du: np.ndarray) -> int:
        """The DEM steps of one straight solve of every point at ``grad_du`` (n, 3, 3) from
        the committed state (0: no DEM)."""
        return 0

    def plan_diagnostics(self, points: np.ndarray | None) -> None:
        """Which points the next commit diagnoses (None: all)."""

    def save_states(self, folder) -> None:
        """Committed states to files in ``folder`` (restart checkpoints)."""

    def reload_states(self, folder) -> None:
        """Continue from the files of :meth:`save_states`, as a resumed run does."""

    def stats(self) -> MaterialStats:
        return MaterialStats()

    def close(self) -> None:
        """Release workers and files."""


# the committed-state read side, for models that want only that part
CommittedState = Material
