"""Stress and strain invariants of Guo & Zhao (2016), eqs. 7–8: the project's one copy.

Every function works over the last two axes of (..., 3, 3) arrays. Tensors are stored
tension positive; the scalar invariants are reported compression positive, as the paper
plots them: p = −tr σ/3 and ε_v = −tr ε (eq. 7–8 with the paper's sign), ε_a = −ε[a, a].
q and ε_q are of the symmetric part and ≥ 0. The FEM (``coupled.fem.measures``), the RVE
engine, the run outputs and the schema's consistency checks all use these, so a stored p
and the p the validator recomputes are the same floating-point operations.
"""
from __future__ import annotations

import numpy as np

__all__ = ["symmetric", "deviator", "mean_stress", "deviatoric_stress", "stress_invariants",
           "volumetric_strain", "deviatoric_strain", "axial_strain", "axial_deviator"]


def symmetric(a: np.ndarray) -> np.ndarray:
    """sym a = (a + aᵀ)/2 over the last two axes."""
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def deviator(a: np.ndarray) -> np.ndarray:
    """The deviatoric tensor dev a = a − (tr a / 3) I (s = dev σ of eq. 7)."""
    return a - np.trace(a, axis1=-2, axis2=-1)[..., None, None] / 3.0 * np.eye(3)


def _double_dot(a: np.ndarray) -> np.ndarray:
    """a : a over the last two axes."""
    return np.einsum("...ij,...ij->...", a, a)


def mean_stress(stress: np.ndarray) -> np.ndarray:
    """p = −tr σ / 3, eq. 7, compression positive."""
    return -np.trace(stress, axis1=-2, axis2=-1) / 3.0


def deviatoric_stress(stress: np.ndarray) -> np.ndarray:
    """q = sqrt(3/2 s:s), s = dev sym σ, eq. 7 (a scalar ≥ 0)."""
    return np.sqrt(1.5 * _double_dot(deviator(symmetric(stress))))


def stress_invariants(stress: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(p, q) of eq. 7 of tension-positive stresses (..., 3, 3)."""
    stress = np.asarray(stress, dtype=float)
    return mean_stress(stress), deviatoric_stress(stress)


def volumetric_strain(strain: np.ndarray) -> np.ndarray:
    """ε_v = −tr ε, eq. 8, compression positive (−ΔV/V₀ to first order)."""
    return -np.trace(strain, axis1=-2, axis2=-1)


def deviatoric_strain(strain: np.ndarray) -> np.ndarray:
    """ε_q = sqrt(2/3 e:e), e = dev sym ε, eq. 8 (a scalar ≥ 0)."""
    return np.sqrt(2.0 / 3.0 * _double_dot(deviator(symmetric(strain))))


def axial_strain(strain: np.ndarray, axial_axis: int = 2) -> np.ndarray:
    """ε_a = −ε[a, a] along ``axial_axis`` (0 x, 1 y, 2 z), compression positive."""
    return -np.asarray(strain, dtype=float)[..., axial_axis, axial_axis]


def axial_deviator(stress: np.ndarray, axial_axis: int = 2) -> np.ndarray:
    """σ_a − σ_r = −(σ[a,a] − mean of the two lateral normal stresses), compression positive.

    A scalar: q with the sign of the loading path (negative in extension, Fig. 13b), not the
    deviatoric tensor (that is :func:`deviator`).
    """
    diag = np.diagonal(np.asarray(stress, dtype=float), axis1=-2, axis2=-1)
    lateral = [i for i in range(3) if i != axial_axis]
    return -(diag[..., axial_axis] - 0.5 * (diag[..., lateral[0]] + diag[..., lateral[1]]))
