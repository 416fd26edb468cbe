"""Checks shared by the writers (at append time) and the validator (on stored files)."""
from __future__ import annotations

import numpy as np

from .variables import Variable

SYMMETRY_RTOL = 1e-6
"""Allowed asymmetry of symmetric tensors, relative to the row's largest |entry|:
|X - X^T| <= SYMMETRY_RTOL * max|X| elementwise (rank 4: major ijkl<->klij and both minor
symmetries ijkl<->jikl, ijkl<->ijlk)."""

CONSISTENCY_RTOL = 1e-6
"""Allowed mismatch of a history's invariants (p, q, deviator, ε_a) against the tensors they
derive from, relative to the row's largest |tensor entry| (plus 1e-300 to allow zeros)."""

BLOCK_ROWS = 65536
"""Rows the validator holds in memory at a time."""


def dtype_matches(var: Variable, dtype: np.dtype, string_ok) -> bool:
    """Whether a stored dtype is the schema's dtype (``string_ok(dtype)`` decides for str)."""
    if var.dtype == "str":
        return bool(string_ok(dtype))
    return np.dtype(dtype) == np.dtype(var.dtype)


def _rows(mask: np.ndarray, row0: int) -> str:
    idx = np.flatnonzero(mask)
    return f"{idx.size} row(s) (first row {row0 + idx[0]})"


def value_problems(var: Variable, values: np.ndarray, row0: int = 0) -> list[str]:
    """Problems of the values of ``var`` in rows ``row0 ..``: finiteness and symmetry."""
    problems = []
    if values.shape[0] == 0 or var.dtype != "float64":
        return problems
    axes = tuple(range(1, values.ndim))
    finite = np.isfinite(values).all(axis=axes) if axes else np.isfinite(values)
    if var.finite and not finite.all():
        problems.append(f"{var.name}: expected finite values, found NaN/inf in "
                        f"{_rows(~finite, row0)}")
    if var.symmetric and len(var.shape) in (2, 4):
        x = values[finite]
        if x.shape[0]:
            scale = np.abs(x).max(axis=axes)
            if len(var.shape) == 2:
                checks = {"symmetry X_ij = X_ji": x.transpose(0, 2, 1)}
            else:
                checks = {"major symmetry D_ijkl = D_klij": x.transpose(0, 3, 4, 1, 2),
                          "minor symmetry D_ijkl = D_jikl": x.transpose(0, 2, 1, 3, 4),
                          "minor symmetry D_ijkl = D_ijlk": x.transpose(0, 1, 2, 4, 3)}
            rows_finite = np.flatnonzero(finite)
            for what, xt in checks.items():
                dev = np.abs(x - xt).max(axis=axes)
                bad = dev > SYMMETRY_RTOL * scale
                if bad.any():
                    worst = float((dev[bad] / scale[bad]).max())
                    mask = np.zeros(values.shape[0], bool)
                    mask[rows_finite[bad]] = True
                    problems.append(
                        f"{var.name}: expected {what} within rtol {SYMMETRY_RTOL:g} of "
                        f"max|{var.name}|, found relative asymmetry up to {worst:.3g} in "
                        f"{_rows(mask, row0)}")
    return problems


# ------------------------------------------------------------------ history invariants
def stress_invariants(stress: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(p, q) of tension-positive stresses (..., 3, 3): p = -tr σ/3, q = sqrt(3/2 s:s)."""
    stress = np.asarray(stress, dtype=float)
    sym = 0.5 * (stress + np.swapaxes(stress, -1, -2))
    tr = np.trace(sym, axis1=-2, axis2=-1)
    dev = sym - tr[..., None, None] / 3.0 * np.eye(3)
    return -tr / 3.0, np.sqrt(1.5 * np.einsum("...ij,...ij->...", dev, dev))


def volumetric_strain(strain: np.ndarray) -> np.ndarray:
    """ε_v = -tr ε (compression positive) of tension-positive strains (..., 3, 3)."""
    return -np.trace(np.asarray(strain, dtype=float), axis1=-2, axis2=-1)


def axial_strain(strain: np.ndarray, axial_axis: int = 2) -> np.ndarray:
    """ε_a = -ε[a, a] (compression positive) along ``axial_axis`` (0 x, 1 y, 2 z)."""
    return -np.asarray(strain, dtype=float)[..., axial_axis, axial_axis]


def deviator(stress: np.ndarray, axial_axis: int = 2) -> np.ndarray:
    """σ_a - σ_r = -(σ[a,a] - mean of the two lateral normal stresses), compression positive."""
    stress = np.asarray(stress, dtype=float)
    diag = np.diagonal(stress, axis1=-2, axis2=-1)
    lateral = [i for i in range(3) if i != axial_axis]
    return -(diag[..., axial_axis] - 0.5 * (diag[..., lateral[0]] + diag[..., lateral[1]]))


def history_consistency_problems(values: dict, axial_axis=None, row0: int = 0) -> list[str]:
    """Problems of a history's invariants against its stress and strain tensors.

    Checked: p and q (eq. 7) against stress; with ``axial_axis``, deviator against stress and
    axial_strain against strain. volumetric_strain is not checked: it is -ΔV/V_0, equal to
    -tr ε only to first order.
    """
    problems = []
    expected = {}
    if "stress" in values:
        s = np.asarray(values["stress"], float)
        p, q = stress_invariants(s)
        scale = np.abs(s).max(axis=(-2, -1), initial=0.0) if s.size else np.zeros(0)
        expected["p"] = (p, scale, "-tr(stress)/3 (compression positive)")
        expected["q"] = (q, scale, "sqrt(3/2 dev(sym stress):dev(sym stress))")
        if axial_axis is not None:
            a = int(axial_axis)
            expected["deviator"] = (deviator(s, a), scale,
                                    f"-(stress[{a},{a}] - mean lateral stress) "
                                    "(compression positive)")
    if "strain" in values:
        e = np.asarray(values["strain"], float)
        scale = np.abs(e).max(axis=(-2, -1), initial=0.0) if e.size else np.zeros(0)
        if axial_axis is not None:
            a = int(axial_axis)
            expected["axial_strain"] = (axial_strain(e, a), scale,
                                        f"-strain[{a},{a}] (compression positive)")
    for name, (want, scale, formula) in expected.items():
        if name not in values:
            continue
        got = np.asarray(values[name], float)
        if got.shape != want.shape:
            continue  # the shape problem is reported elsewhere
        with np.errstate(invalid="ignore"):
            bad = ~(np.abs(got - want) <= CONSISTENCY_RTOL * scale + 1e-300)
        if bad.any():
            r = int(np.flatnonzero(bad)[0])
            problems.append(
                f"{name}: expected {formula} within rtol {CONSISTENCY_RTOL:g}, found "
                f"{got[r]:.6g} instead of {want[r]:.6g} in {_rows(bad, row0)}")
    return problems
