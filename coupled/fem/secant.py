"""The learned Newton matrix's protocol (the warm start, ``surrogate``) and the per-point
secant it is measured against.

The eq. 9 tangent of an RVE is the contacts' elastic stiffness: along the direction a
packing is being loaded it is 3–4× too stiff before the peak and more than 10× after it. The
per-point secant softens it along one pair (s, y) of a strain increment s = sym(ΔH) and the
stress change y = Δσ it caused, by a positive-definite rank-one correction:

    D_N = D − (1 − α) (D:s) ⊗ (s:D) / (s:D:s),     α = clip(s:y / s:D:s, floor, 1),

so that s:D_N:s = s:y — the secant's energy along s, never stiffer than D — and D_N stays
positive definite (Cauchy–Schwarz in the D inner product); a pair below ``floor`` (the peak,
softening, DEM noise) leaves D. It is the baseline of the warm start's validation
(surrogate/train.py). As the solver's own Newton matrix (solver.secant) it was measured and
retired: coupled.scene.RETIRED.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np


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
