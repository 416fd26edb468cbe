"""Features: tensors <-> the predictor's scale-free input and output vectors (numpy, float64).

Voigt order xx, yy, zz, yz, xz, xy (YADE's), no factor 2: ``v[I] = X[i, j]`` and
``D6[I, J] = D[i, j, k, l]``. Every tensor is rebuilt from Voigt components through one
index map, so the stresses returned are exactly symmetric and the tangents exactly major and
minor symmetric.

Scales of a row: p = −tr σ_before / 3 > 0 and the strain-increment size m = |sym ∇Δu| > 0.
Inputs (``N_INPUTS`` = 38):

=============  ====  ================================================================
``sigma/p``       6  Voigt components of sym(σ_before) / p
``log_p``         1  ln(p / 1 Pa)
``D/p``          21  upper triangle (row-major) of the Voigt matrix of D_before / p
``grad_du/m``     9  ∇Δu / m, row-major (the increment's direction, spin included)
``log_m``         1  ln m (the increment's size)
=============  ====  ================================================================

Outputs (``N_OUTPUTS`` = 27) are residuals of a first-order *baseline* that uses only the
committed state: Δσ_base = D_before : sym ∇Δu + W σ − σ W and D_base = D_before + its spin
rotation (W = skew ∇Δu), i.e. the eq. 9 tangent prediction every Newton iteration already
makes, made objective to first order. Outputs, scaled by p·m (a rate-independent response is
positively homogeneous of degree one in the increment, so they depend mostly on its
direction): (σ_after − σ_before − Δσ_base) / (p m) (6) and (D_after − D_base) / (p m) (21).
"""
from __future__ import annotations

import numpy as np

VOIGT = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))
"""Voigt order: xx, yy, zz, yz, xz, xy."""
_V = np.array([[0, 5, 4], [5, 1, 3], [4, 3, 2]])        # (i, j) -> Voigt index
_I, _J = np.array([a for a, _ in VOIGT]), np.array([b for _, b in VOIGT])
_UPPER = np.triu_indices(6)                              # the 21 independent D6 entries
_VNAMES = ("xx", "yy", "zz", "yz", "xz", "xy")

N_STRESS, N_TANGENT = 6, 21
N_INPUTS, N_OUTPUTS = 6 + 1 + 21 + 9 + 1, N_STRESS + N_TANGENT

INPUT_NAMES = tuple(
    [f"sigma_{n}/p" for n in _VNAMES] + ["log_p"]
    + [f"D_{_VNAMES[a]}{_VNAMES[b]}/p" for a, b in zip(*_UPPER)]
    + [f"grad_du_{'xyz'[i]}{'xyz'[j]}/m" for i in range(3) for j in range(3)] + ["log_m"])
OUTPUT_NAMES = tuple(
    [f"dsigma_{n}/pm" for n in _VNAMES]
    + [f"dD_{_VNAMES[a]}{_VNAMES[b]}/pm" for a, b in zip(*_UPPER)])


# ------------------------------------------------------------------ Voigt maps
def sym(x: np.ndarray) -> np.ndarray:
    """Symmetric part of (..., 3, 3)."""
    return 0.5 * (x + np.swapaxes(x, -1, -2))


def stress_to_voigt(s: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6) Voigt vector of the symmetric part."""
    return sym(s)[..., _I, _J]


def voigt_to_stress(v: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3), exactly symmetric."""
    return v[..., _V]


def tangent_to_voigt21(d: np.ndarray) -> np.ndarray:
    """(..., 3, 3, 3, 3) -> (..., 21): upper triangle of the symmetrized Voigt matrix."""
    d6 = d[..., _I[:, None], _J[:, None], _I[None, :], _J[None, :]]
    d6s = 0.5 * (d6 + np.swapaxes(d6, -1, -2))
    return d6s[..., _UPPER[0], _UPPER[1]]


def voigt21_to_tangent(v: np.ndarray) -> np.ndarray:
    """(..., 21) -> (..., 3, 3, 3, 3) with major and both minor symmetries exactly."""
    d6 = np.zeros(v.shape[:-1] + (6, 6))
    d6[..., _UPPER[0], _UPPER[1]] = v
    d6[..., _UPPER[1], _UPPER[0]] = v
    return d6[..., _V[:, :, None, None], _V[None, None, :, :]]


# ------------------------------------------------------------------ baseline
def mean_pressure(stress: np.ndarray) -> np.ndarray:
    """p = -tr σ / 3 (compression positive)."""
    return -np.trace(stress, axis1=-2, axis2=-1) / 3.0


def baseline(stress_before, tangent_before, grad_du):
    """First-order prediction from the committed state: (Δσ_base (n,3,3), D_base (n,3,3,3,3)).

    Δσ_base = D : sym ∇Δu + W σ − σ W; D_base = D + W·D (spin rotation of each index);
    W = skew ∇Δu. Both symmetric like their inputs.
    """
    s = sym(stress_before)
    d = voigt21_to_tangent(tangent_to_voigt21(tangent_before))
    eps = sym(grad_du)
    w = grad_du - eps
    ds = np.einsum("nijkl,nkl->nij", d, eps) + w @ s - s @ w
    dd = (np.einsum("nia,najkl->nijkl", w, d) + np.einsum("nja,niakl->nijkl", w, d)
          + np.einsum("nka,nijal->nijkl", w, d) + np.einsum("nla,nijka->nijkl", w, d))
    return ds, d + dd


# ------------------------------------------------------------------ encode / decode
def _check(stress_before, tangent_before, grad_du):
    s = np.asarray(stress_before, dtype=np.float64)
    d = np.asarray(tangent_before, dtype=np.float64)
    g = np.asarray(grad_du, dtype=np.float64)
    n = s.shape[0] if s.ndim == 3 else -1
    if s.shape != (n, 3, 3) or d.shape != (n, 3, 3, 3, 3) or g.shape != (n, 3, 3):
        raise ValueError("expected stress_before (n,3,3), tangent_before (n,3,3,3,3), "
                         f"grad_du (n,3,3); got {s.shape}, {d.shape}, {g.shape}")
    return s, d, g


def scales(stress_before, grad_du):
    """(p, m): mean pressure and strain-increment size m = |sym ∇Δu| (Frobenius)."""
    eps = sym(grad_du)
    return mean_pressure(stress_before), np.sqrt(np.einsum("nij,nij->n", eps, eps))


def encode_inputs(stress_before, tangent_before, grad_du):
    """(x (n, 38), valid (n,) bool). Rows with p <= 0, a zero increment or non-finite values
    are not valid (their x is zero): the predictor cannot scale them."""
    s, d, g = _check(stress_before, tangent_before, grad_du)
    p, m = scales(s, g)
    valid = (np.isfinite(s).all(axis=(1, 2)) & np.isfinite(d).all(axis=(1, 2, 3, 4))
             & np.isfinite(g).all(axis=(1, 2)) & (p > 0) & (m > 0))
    ps, ms = np.where(valid, p, 1.0)[:, None], np.where(valid, m, 1.0)[:, None]
    x = np.concatenate([stress_to_voigt(s) / ps, np.log(ps), tangent_to_voigt21(d) / ps,
                        g.reshape(-1, 9) / ms, np.log(ms)], axis=1)
    x[~valid] = 0.0
    return x, valid


def encode_outputs(stress_before, tangent_before, grad_du, stress, tangent):
    """Targets y (n, 27) for valid rows (see the module docstring)."""
    s, d, g = _check(stress_before, tangent_before, grad_du)
    ds, db = baseline(s, d, g)
    p, m = scales(s, g)
    pm = (p * m)[:, None]
    r_s = stress_to_voigt(np.asarray(stress, np.float64) - sym(s) - ds) / pm
    r_d = (tangent_to_voigt21(np.asarray(tangent, np.float64)) - tangent_to_voigt21(db)) / pm
    return np.concatenate([r_s, r_d], axis=1)


def decode_outputs(y, stress_before, tangent_before, grad_du):
    """(stress (n,3,3), tangent (n,3,3,3,3)) from outputs y (n, 27); symmetric exactly.
    Rows whose y is 0 get the baseline."""
    s, d, g = _check(stress_before, tangent_before, grad_du)
    ds, db = baseline(s, d, g)
    p, m = scales(s, g)
    pm = np.where(y.any(axis=1), p * m, 0.0)[:, None]
    stress = voigt_to_stress(stress_to_voigt(s + ds) + pm * y[:, :N_STRESS])
    tangent = voigt21_to_tangent(tangent_to_voigt21(db) + pm * y[:, N_STRESS:])
    return stress, tangent


# ------------------------------------------------------------------ frame rotation
def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """n rotation matrices (n, 3, 3), uniformly distributed (QR of Gaussian matrices)."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1
    return q


def rotate(q: np.ndarray, *tensors: np.ndarray) -> list[np.ndarray]:
    """Each (n, 3, 3) or (n, 3, 3, 3, 3) tensor seen in the frame rotated by q (n, 3, 3):
    X' = Q X Qᵀ, D'_ijkl = Q_ia Q_jb Q_kc Q_ld D_abcd."""
    out = []
    for t in tensors:
        if t.ndim == 3:
            out.append(np.einsum("nia,njb,nab->nij", q, q, t, optimize=True))
        else:
            out.append(np.einsum("nia,njb,nkc,nld,nabcd->nijkl", q, q, q, q, t,
                                 optimize=True))
    return out
