"""Checks shared by the writers (at append time) and the validator (on stored files)."""
from __future__ import annotations

import numpy as np

from .invariants import axial_deviator, axial_strain, stress_invariants
from .variables import SCHEMA_VERSION, Variable, kinds, parse_version

SYMMETRY_RTOL = 1e-6
"""Allowed asymmetry of symmetric tensors, relative to the row's largest |entry|:
|X - X^T| <= SYMMETRY_RTOL * max|X| elementwise (rank 4: major ijkl<->klij and both minor
symmetries ijkl<->jikl, ijkl<->ijlk)."""

CONSISTENCY_RTOL = 1e-6
"""Allowed mismatch of stored invariants (p, q, deviator, ε_a) against the tensors they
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


def as_rows(values: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """(n, *shape) rows of values with one or more leading dims (they count in C order)."""
    return values.reshape(-1, *shape) if values.ndim > len(shape) + 1 else values


def value_problems(var: Variable, values: np.ndarray, row0: int = 0) -> list[str]:
    """Problems of the values of ``var`` in rows ``row0 ..``: finiteness and symmetry.

    ``values`` is (n, *var.shape), or has more leading dims, flattened into rows.
    """
    problems = []
    if values.size == 0 or var.dtype != "float64":
        return problems
    values = as_rows(values, var.shape)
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


def _text(value):
    return value.decode() if isinstance(value, bytes) else value


def root_problems(attrs, expected_kind: str | None = None) -> tuple[list[str], bool]:
    """Problems of the root attributes ``schema_version`` and ``kind`` (``expected_kind``:
    the one the caller wants), and whether the file's minor version is newer than ours."""
    problems = []
    newer_minor = False
    version = _text(attrs.get("schema_version"))
    if version is None:
        problems.append(f"schema_version: expected root attribute (e.g. {SCHEMA_VERSION!r}), "
                        "found none")
    else:
        try:
            major, minor = parse_version(version)
            ours = parse_version(SCHEMA_VERSION)
            if major != ours[0]:
                problems.append(f"schema_version: expected major version {ours[0]} "
                                f"(this code reads {SCHEMA_VERSION}), found {version!r}")
            newer_minor = major == ours[0] and minor > ours[1]
        except ValueError as e:
            problems.append(f"schema_version: {e}")
    kind = _text(attrs.get("kind"))
    if expected_kind is not None and kind is not None and kind != expected_kind:
        problems.append(f"kind: expected {expected_kind!r}, found {kind!r}")
    elif kind not in kinds():
        problems.append(f"kind: expected one of {', '.join(kinds())}, found {kind!r}")
    return problems, newer_minor


# ------------------------------------------------------------------ invariants vs tensors
INVARIANT_ROLES = ("stress", "strain", "p", "q", "deviator", "axial_strain")
"""The names (after a kind's prefix) :func:`consistency_problems` reads."""


def _row_scale(tensor: np.ndarray) -> np.ndarray:
    return np.abs(tensor).max(axis=(-2, -1), initial=0.0) if tensor.size else np.zeros(0)


def consistency_problems(values: dict, prefix: str = "", axial_axis=None,
                         row0: int = 0) -> list[str]:
    """Problems of stored invariants against the stress and strain they derive from.

    ``values``: {name: rows}; the names checked are ``prefix`` + p, q (eq. 7, from
    ``prefix`` + stress) and, with ``axial_axis``, deviator (σ_a - σ_r, from stress) and
    axial_strain (from strain). A volumetric strain is not checked: -ΔV/V_0 equals -tr ε
    only to first order.
    """
    stress, strain = values.get(prefix + "stress"), values.get(prefix + "strain")
    expected = {}
    if stress is not None:
        s = np.asarray(stress, float)
        p, q = stress_invariants(s)
        expected["p"] = (p, _row_scale(s), f"-tr({prefix}stress)/3 (compression positive)")
        expected["q"] = (q, _row_scale(s),
                         f"sqrt(3/2 dev(sym {prefix}stress):dev(sym {prefix}stress))")
        if axial_axis is not None:
            a = int(axial_axis)
            expected["deviator"] = (axial_deviator(s, a), _row_scale(s),
                                    f"-({prefix}stress[{a},{a}] - mean lateral stress) "
                                    "(compression positive)")
    if strain is not None and axial_axis is not None:
        e = np.asarray(strain, float)
        a = int(axial_axis)
        expected["axial_strain"] = (axial_strain(e, a), _row_scale(e),
                                    f"-{prefix}strain[{a},{a}] (compression positive)")
    problems = []
    for role, (want, scale, formula) in expected.items():
        name = prefix + role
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
