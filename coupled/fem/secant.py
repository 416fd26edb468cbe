"""A secant Newton matrix for a material whose tangent is too stiff along the loading path.

The eq. 9 tangent of an RVE is the contacts' elastic stiffness: along the direction a
packing is being loaded it is 3–4× too stiff before the peak and more than 10× after it, so
Newton with it contracts only linearly. Each Gauss point's matrix is softened along the
increments it has seen, by a positive-definite rank-one correction per pair (s, y) of a
strain increment s = sym(ΔH) and the stress change y = Δσ it caused:

    D_N = D − (1 − α) (D:s) ⊗ (s:D) / (s:D:s),     α = clip(s:y / s:D:s, floor, 1),

so that s:D_N:s = s:y — the secant's energy along s, never stiffer than D — and D_N stays
positive definite (Cauchy–Schwarz in the D inner product). A pair whose secant is below
``floor`` of D's stiffness along it (at and after the peak, where s:y ≤ 0, or where the DEM
noise swamps a small increment) is not trusted and leaves D as it is: measured on
300-particle RVEs, softening the matrix there (to the floor) made steps after the peak fail. Pairs come from the last committed increment (the finite-increment secant of the
step before) and from successive Newton trials of the current step (restore scheme: every
trial starts from the same state, so a difference of two trials is a secant of the map
∇Δu → σ). Pairs whose |s| is below ``min_rel`` of the increment are noise, not signal, and
are dropped. The stress never sees D_N: converged states are the material's own.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from data_schema.invariants import symmetric


class NewtonMatrix(Protocol):
    """A Newton matrix from outside the solver (the learned warm start, ``surrogate``):
    per Gauss point, at an iterate with trial stress (n,3,3), eq. 9 tangent (n,3,3,3,3) and
    increment ∇Δu from the start-of-step state (n,3,3), the matrix D_N (n,3,3,3,3) and where
    to trust it (n,) bool. The solver keeps its own matrix where it is not trusted.
    ``path``: where it came from (the model file), for the run's records. ``kind``: "secant"
    (a Newton matrix for the corrections) or "response" (the secant from the committed state:
    a first iterate, coupled.fem.predictor)."""

    path: str | None
    kind: str

    def matrix(self, stress: np.ndarray, tangent: np.ndarray,
               grad_du: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def _secant_ratio(D: np.ndarray, s: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s:y / s:D:s, whether it is defined: s:D:s > 0) per point."""
    sDs = np.einsum("nij,nij->n", s, np.einsum("nijkl,nkl->nij", D, s))
    ok = sDs > 0
    return np.einsum("nij,nij->n", s, y) / np.where(ok, sDs, 1.0), ok


def _soften(D: np.ndarray, v: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """D − (1 − α)(D:v)⊗(v:D)/(v:D:v) per point (D where v:D:v <= 0): the stiffness along v
    scaled by α, D unchanged on the directions D-orthogonal to v."""
    Dv = np.einsum("nijkl,nkl->nij", D, v)
    vD = np.einsum("nij,nijkl->nkl", v, D)
    vDv = np.einsum("nij,nij->n", v, Dv)
    ok = vDv > 0
    c = np.where(ok, (1.0 - alpha) / np.where(ok, vDv, 1.0), 0.0)
    return D - c[:, None, None, None, None] * np.einsum("nij,nkl->nijkl", Dv, vD)


def soften_along(D: np.ndarray, s: np.ndarray, y: np.ndarray, floor: float = 0.2,
                 valid: np.ndarray | None = None) -> np.ndarray:
    """One rank-one secant correction per point (see the module docstring).

    D (n,3,3,3,3); s, y (n,3,3) (s symmetric); ``valid`` (n,) the points to correct.
    """
    ratio, ok = _secant_ratio(D, s, y)
    if valid is not None:
        ok &= valid
    ok &= ratio >= floor            # softening or noise: not a secant to trust
    return _soften(D, s, np.where(ok, np.minimum(ratio, 1.0), 1.0))


MODES = ("committed", "iterate")


def soften_iterate(D: np.ndarray, h: np.ndarray, s: np.ndarray, y: np.ndarray,
                   floor: float) -> np.ndarray:
    """D softened along the iterate's increment h by the secant ratio of the point's last
    committed pair (s, y): D_N = D − (1 − α)(D:h)⊗(h:D)/(h:D:h), α = clip(s:y / s:D:s,
    floor, 1). Unlike :func:`soften_along`, a ratio below ``floor`` (the peak, softening)
    is applied at the floor rather than ignored: the solver's rise guard
    (coupled.fem.matrices.SOFTENED_RISE) drops a matrix whose correction made things worse."""
    ratio, ok = _secant_ratio(D, s, y)
    ok &= np.abs(s).reshape(len(s), -1).max(axis=1) > 0
    return _soften(D, h, np.where(ok, np.clip(ratio, floor, 1.0), 1.0))


class SecantPairs:
    """The (s, y) pairs of every Gauss point that shape its Newton matrix.

    ``committed``: the last committed increment of each point and the stress change it
    caused; ``trials``: the trials of the current step (∇Δu, σ), newest last, at most
    ``depth`` of them. ``floor``: pairs softer than this fraction of D's own stiffness along
    them are not used; ``min_rel``: pairs with |s| < min_rel · max|∇Δu| are dropped.
    """

    def __init__(self, depth: int = 0, floor: float = 0.2, min_rel: float = 1e-2,
                 mode: str = "committed"):
        if mode not in MODES:
            raise ValueError(f"secant mode must be {'|'.join(MODES)}, got {mode!r}")
        self.depth, self.floor, self.min_rel = int(depth), float(floor), float(min_rel)
        self.mode = mode
        self.committed = None          # (s (n,3,3), y (n,3,3))
        self.trials = []               # [(H (n,3,3), stress (n,3,3))]

    def add_trial(self, H: np.ndarray, stress: np.ndarray) -> None:
        if self.depth <= 0:
            return
        self.trials.append((H.copy(), stress.copy()))
        del self.trials[:-(self.depth + 1)]

    def commit(self, H: np.ndarray, stress_before: np.ndarray, stress_after: np.ndarray) -> None:
        self.committed = (symmetric(H), stress_after - stress_before)
        self.trials = []

    def reset_trials(self) -> None:
        """A new attempt (after a cut): the trials of a larger increment do not apply."""
        self.trials = []

    def matrix(self, D: np.ndarray, H: np.ndarray | None = None) -> np.ndarray:
        """D softened along the committed increment, then along the step's trial pairs
        (mode "committed"); or along the current iterate's increment H with the committed
        pair's secant ratio (mode "iterate", see :func:`soften_iterate`)."""
        if self.mode == "iterate":
            if self.committed is None or H is None:
                return D
            return soften_iterate(D, symmetric(H), *self.committed, self.floor)
        scale = max((float(np.abs(H).max()) for H, _ in self.trials[-1:]), default=0.0)
        D = self.along_committed(D)
        if self.committed is not None:
            scale = scale or float(np.abs(self.committed[0]).max())
        for (H0, s0), (H1, s1) in zip(self.trials[:-1], self.trials[1:]):
            s = symmetric(H1 - H0)
            size = np.abs(s).reshape(len(s), -1).max(axis=1)
            D = soften_along(D, s, s1 - s0, self.floor, valid=size >= self.min_rel * scale)
        return D

    def along_committed(self, D: np.ndarray) -> np.ndarray:
        """D softened along every point's last committed increment by that increment's
        secant (:func:`soften_along`: pairs below ``floor`` leave D); D before any commit."""
        if self.committed is None:
            return D
        s, y = self.committed
        size = np.abs(s).reshape(len(s), -1).max(axis=1)
        return soften_along(D, s, y, self.floor, valid=size > 0)

    def state(self) -> dict:
        c = self.committed
        return {"secant_s": c[0] if c else np.zeros(0), "secant_y": c[1] if c else np.zeros(0)}

    def load_state(self, st: dict) -> None:
        if "secant_s" in st and st["secant_s"].size:
            self.committed = (st["secant_s"].copy(), st["secant_y"].copy())
