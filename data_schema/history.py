"""Element-test histories (``rve_history``) as xarray Datasets saved to netCDF.

Build with :func:`history_dataset`, save with ``ds.to_netcdf(path, engine="h5netcdf")``,
read with :func:`open_history`. :func:`check_dataset` validates any in-memory Dataset
(history, or a record file converted by ``to_xarray``).
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ._checks import (BLOCK_ROWS, axial_strain, history_consistency_problems,
                      stress_invariants, value_problems, volumetric_strain)
from .records import SchemaError, utc_now
from .variables import SCHEMA_VERSION, get_kind, parse_version, variable


def history_dataset(data: Mapping, attrs: Mapping | None = None, *, axial_axis: int = 2,
                    kind: str = "rve_history"):
    """A schema-conforming Dataset from {name: array with a leading increment dimension}.

    ``stress`` and ``strain`` (tension positive) are needed; ``p``, ``q`` (eq. 7),
    ``axial_strain`` and ``volumetric_strain`` (compression positive) are derived from them
    when not given (ε_v as -tr ε: pass -ΔV/V_0 when it is known). The axial direction is
    ``axial_axis`` (0 x, 1 y, 2 z; stored as a root attribute). Optional variables are
    included when given. Raises SchemaError if the result does not conform.
    """
    import xarray as xr

    k = get_kind(kind)
    values = {name: np.asarray(v) for name, v in data.items()}
    for name in values:
        variable(name, kind)  # KeyError naming the allowed ones
    if "stress" in values:
        p, q = stress_invariants(values["stress"])
        values.setdefault("p", p)
        values.setdefault("q", q)
    if "strain" in values:
        values.setdefault("volumetric_strain", volumetric_strain(values["strain"]))
        values.setdefault("axial_strain", axial_strain(values["strain"], axial_axis))
    data_vars = {}
    for name, var in k.variables.items():  # schema order
        if name not in values:
            continue
        arr = values[name]
        if var.dtype == "float64" and arr.dtype.kind in "biuf":
            arr = arr.astype(np.float64, copy=False)
        elif var.dtype == "int64" and arr.dtype.kind in "iu":
            arr = arr.astype(np.int64, copy=False)
        dims = (k.row_dim, *var.dims) if arr.ndim == len(var.shape) + 1 else None
        if dims is None:
            raise SchemaError(f"{name}: expected shape (n_{k.row_dim}, "
                              f"{', '.join(map(str, var.shape))}), found {arr.shape}")
        data_vars[name] = xr.Variable(dims, arr, attrs={"units": var.units,
                                                        "description": var.description})
    root = {"schema_version": SCHEMA_VERSION, "kind": kind, "created": utc_now(),
            "axial_axis": np.int64(axial_axis)}
    for key, value in (attrs or {}).items():
        if key in ("schema_version", "kind"):
            raise ValueError(f"attribute {key!r} is set by history_dataset")
        root[key] = value
    ds = xr.Dataset(data_vars, attrs=root)
    problems, _ = check_dataset_report(ds, kind)
    if problems:
        raise SchemaError("history does not conform to the schema", problems)
    return ds


def check_dataset(ds, kind: str | None = None) -> list[str]:
    """Problems of an in-memory xarray Dataset against the schema (empty = valid)."""
    return check_dataset_report(ds, kind)[0]


def _string_like(dtype) -> bool:
    return np.dtype(dtype).kind in "OUS"


def check_dataset_report(ds, kind: str | None = None) -> tuple[list[str], list[str]]:
    """(problems, warnings) of an xarray Dataset; ``kind`` defaults to its ``kind`` attr."""
    problems: list[str] = []
    notes: list[str] = []
    version = ds.attrs.get("schema_version")
    newer_minor = False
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
    file_kind = ds.attrs.get("kind")
    if isinstance(file_kind, bytes):
        file_kind = file_kind.decode()
    if kind is None:
        kind = file_kind
    elif file_kind is not None and file_kind != kind:
        problems.append(f"kind: expected {kind!r}, found {file_kind!r}")
    if file_kind is None:
        problems.append(f"kind: expected root attribute (one of rve_solve, rve_history), "
                        "found none")
    try:
        k = get_kind(kind)
    except KeyError as e:
        problems.append(f"kind: {e.args[0]}")
        return problems, notes
    for var in k.variables.values():
        if var.required and var.name not in ds.variables:
            problems.append(f"{var.name}: required variable missing (expected "
                            f"{var.dtype} {(k.row_dim, *var.dims)} [{var.units}])")
    if ds.variables and k.row_dim not in ds.dims:
        problems.append(f"{k.row_dim}: expected dimension, found dims {tuple(ds.dims)}")
    good = {}
    for name, xv in ds.variables.items():
        name = str(name)
        if name not in k.variables:
            msg = (f"{name}: unknown variable for kind {kind!r} (schema {SCHEMA_VERSION}); "
                   f"allowed: {', '.join(k.variables)}")
            (notes if newer_minor else problems).append(msg)
            continue
        var = k.variables[name]
        n_before = len(problems)
        want_dims = (k.row_dim, *var.dims)
        if tuple(xv.dims) != want_dims:
            problems.append(f"{name}: expected dims {want_dims}, found {tuple(xv.dims)}")
        elif tuple(xv.shape[1:]) != var.shape:
            problems.append(f"{name}: expected shape (n, {', '.join(map(str, var.shape))}), "
                            f"found {tuple(xv.shape)}")
        ok = _string_like(xv.dtype) if var.dtype == "str" else xv.dtype == np.dtype(var.dtype)
        if not ok:
            problems.append(f"{name}: expected dtype {var.dtype}, found {xv.dtype}")
        units = xv.attrs.get("units")
        if units != var.units:
            problems.append(f"{name}: expected units {var.units!r}, found {units!r}")
        if len(problems) == n_before:
            good[name] = xv
    n = ds.sizes.get(k.row_dim, 0)
    for start in range(0, n, BLOCK_ROWS):
        block = {name: np.asarray(xv[start:start + BLOCK_ROWS].values)
                 for name, xv in good.items()}
        for name, values in block.items():
            problems += value_problems(k.variables[name], values, start)
        if k.name == "rve_history":
            problems += history_consistency_problems(block, ds.attrs.get("axial_axis"), start)
    return _dedupe(problems), notes


def _dedupe(problems):
    """One message per variable and check (the first block that fails)."""
    seen, out = set(), []
    for p in problems:
        key = p.split(", found")[0] if " row(s) " in p else p
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


def open_history(path, validate: bool = True):
    """A history file (netCDF) as an xarray Dataset, checked against the schema first."""
    import xarray as xr

    if validate:
        from .validate import validate_or_raise
        validate_or_raise(path)
    return xr.open_dataset(path, engine="h5netcdf")
