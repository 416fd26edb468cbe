"""Stress and strain invariants of Guo & Zhao (2016), eqs. 7–8, over the last two axes.

Tensors are stored tension positive; the invariants report compression positive, as the
paper does: p = −tr σ / 3, ε_v = −tr ε. The FEM, the RVE engine and the outputs all use these.
"""
from __future__ import annotations

import numpy as np


def symmetric(a: np.ndarray) -> np.ndarray:
    """Symmetric part over the last two axes."""
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def deviator(a: np.ndarray) -> np.ndarray:
    """dev a = a − (tr a / 3) I over the last two axes."""
    return a - np.trace(a, axis1=-2, axis2=-1)[..., None, None] / 3.0 * np.eye(3)


def mean_stress(stress: np.ndarray) -> np.ndarray:
    """p = −tr σ / 3, eq. (7), compression positive."""
    return -np.trace(stress, axis1=-2, axis2=-1) / 3.0


def deviatoric_stress(stress: np.ndarray) -> np.ndarray:
    """q = sqrt(3/2 dev σ : dev σ), eq. (7), of the symmetric part."""
    s = deviator(symmetric(stress))
    return np.sqrt(1.5 * np.einsum("...ij,...ij->...", s, s))


def volumetric_strain(strain: np.ndarray) -> np.ndarray:
    """ε_v = −tr ε, eq. (8), compression positive."""
    return -np.trace(strain, axis1=-2, axis2=-1)


def deviatoric_strain(strain: np.ndarray) -> np.ndarray:
    """ε_q = sqrt(2/3 dev ε : dev ε), eq. (8), of the symmetric part."""
    e = deviator(symmetric(strain))
    return np.sqrt(2.0 / 3.0 * np.einsum("...ij,...ij->...", e, e))
