"""Features of the learned Newton matrix: tensors <-> Mandel vectors, the scale-free input.

Mandel notation (xx, yy, zz, yz, xz, xy with √2 on the shear components) makes the double
contraction a matrix product: for symmetric ε, ``(D:ε)_M = D_M ε_M`` and ``ε:D:ε = ε_Mᵀ D_M
ε_M``, so positive definiteness and the energy of a direction are those of a 6×6 matrix.

The state of a Gauss point at a Newton iterate is its trial stress σ, the eq. 9 tangent D of
that trial and the increment H = ∇Δu from the start-of-step state (restore: every trial of a
step starts there). Inputs (``N_INPUTS`` = 35), scaled by p = −tr σ / 3 > 0 and h = |sym H|_M:

=============  ====  ================================================================
``sigma/p``       6  Mandel components of sym(σ) / p
``log_p``         1  ln(p / 100 kPa)
``D/p``          21  upper triangle (row-major) of D_M / p
``h_dir``         6  sym(H)_M / h (the direction the point is being loaded in)
``log_h``         1  ln(h / 1e-3)
=============  ====  ================================================================
"""
from __future__ import annotations

import numpy as np

MANDEL = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))
"""Mandel order: xx, yy, zz, yz, xz, xy."""
_W = np.array([1.0, 1.0, 1.0, np.sqrt(2.0), np.sqrt(2.0), np.sqrt(2.0)])
_I = np.array([a for a, _ in MANDEL])
_J = np.array([b for _, b in MANDEL])
_M = np.array([[0, 5, 4], [5, 1, 3], [4, 3, 2]])         # (i, j) -> Mandel index
_UPPER = np.triu_indices(6)
_NAMES = ("xx", "yy", "zz", "yz", "xz", "xy")
P_REF, H_REF = 1e5, 1e-3

N_INPUTS = 6 + 1 + 21 + 6 + 1
INPUT_NAMES = tuple(
    [f"sigma_{n}/p" for n in _NAMES] + ["log_p"]
    + [f"D_{_NAMES[a]}{_NAMES[b]}/p" for a, b in zip(*_UPPER)]
    + [f"h_dir_{n}" for n in _NAMES] + ["log_h"])


def sym(x: np.ndarray) -> np.ndarray:
    """Symmetric part of (..., 3, 3)."""
    return 0.5 * (x + np.swapaxes(x, -1, -2))


def to_mandel(x: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6) Mandel vector of the symmetric part."""
    return sym(x)[..., _I, _J] * _W


def from_mandel(v: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) symmetric tensor."""
    return (v / _W)[..., _M]


def tangent_to_mandel(d: np.ndarray) -> np.ndarray:
    """(..., 3, 3, 3, 3) -> (..., 6, 6): the minor-symmetrized tangent, D_M = W D W
    (not symmetrized in its major symmetry: callers that need it do so)."""
    d = 0.25 * (d + np.swapaxes(d, -3, -4) + np.swapaxes(d, -1, -2)
                + np.swapaxes(np.swapaxes(d, -3, -4), -1, -2))
    return d[..., _I[:, None], _J[:, None], _I[None, :], _J[None, :]] * np.outer(_W, _W)


def mandel_to_tangent(m: np.ndarray) -> np.ndarray:
    """(..., 6, 6) -> (..., 3, 3, 3, 3), major and minor symmetric if m is symmetric."""
    t = m / np.outer(_W, _W)
    return t[..., _M[:, :, None, None], _M[None, None, :, :]]


def mean_pressure(stress: np.ndarray) -> np.ndarray:
    return -np.trace(stress, axis1=-2, axis2=-1) / 3.0


def encode_state(stress: np.ndarray, tangent: np.ndarray, grad_du: np.ndarray):
    """(x (n, N_INPUTS), D_M (n,6,6) major-symmetrized, h_M (n,6), p (n,)).

    ValueError for p <= 0 or a zero increment (the features are scaled by both)."""
    stress, tangent, grad_du = (np.asarray(a, np.float64) for a in (stress, tangent, grad_du))
    p = mean_pressure(stress)
    h = to_mandel(grad_du)
    hn = np.linalg.norm(h, axis=-1)
    if np.any(p <= 0) or np.any(hn <= 0):
        raise ValueError("learned Newton matrix: every state needs p > 0 and a non-zero "
                         "increment sym(grad_du)")
    D = tangent_to_mandel(tangent)
    D = 0.5 * (D + np.swapaxes(D, -1, -2))
    x = np.concatenate([to_mandel(stress) / p[:, None], np.log(p / P_REF)[:, None],
                        D[:, _UPPER[0], _UPPER[1]] / p[:, None], h / hn[:, None],
                        np.log(hn / H_REF)[:, None]], axis=1)
    return x, D, h, p
