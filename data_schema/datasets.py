"""In-memory xarray Datasets of the netCDF kinds: built from the registry, and checked.

:func:`build_dataset` makes a schema-conforming Dataset (dims, units, the description
attribute, coordinates, root attributes) from plain arrays; :func:`check_dataset` validates
any Dataset (one built here, one read back with ``decode_cf=False``, or a record file
converted by ``to_xarray``). The file validator (``validate``) and the writers of the
netCDF kinds (``history``, ``results``) both use this module; it imports neither.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ._checks import (BLOCK_ROWS, INVARIANT_ROLES, as_rows, consistency_problems, root_problems,
                      value_problems)
from .errors import SchemaError
from .variables import SCHEMA_VERSION, Kind, Variable, get_kind, root_attrs, variable

RESERVED_ROOT_ATTRS = ("schema_version", "kind", "created")


def _schema_dtype(var: Variable, arr: np.ndarray) -> np.ndarray:
    """``arr`` as the schema's dtype when that loses nothing (numbers to float64, integers to
    int64); anything else is left for the check to report."""
    if var.dtype == "float64" and arr.dtype.kind in "biuf":
        return arr.astype(np.float64, copy=False)
    if var.dtype == "int64" and arr.dtype.kind in "iu":
        return arr.astype(np.int64, copy=False)
    return arr


def build_dataset(kind: str, data: Mapping, attrs: Mapping | None = None):
    """A Dataset of ``kind`` from {name: array}: dims, units and the kind's description
    attribute from the registry, coordinate variables as coordinates, root attributes
    ``schema_version``, ``kind``, ``created`` and then ``attrs``. Values are not changed
    (beyond lossless dtype widening). Raises SchemaError if the result does not conform."""
    import xarray as xr

    k = get_kind(kind)
    for name in data:
        variable(name, kind)  # KeyError naming the allowed ones
    data_vars, coords = {}, {}
    for name, var in k.variables.items():  # schema order
        if name not in data:
            continue
        arr = _schema_dtype(var, np.asarray(data[name]))
        dims = k.file_dims(var)
        if arr.ndim != len(dims):
            raise SchemaError(f"{name}: expected dims {dims} (per-row shape {var.shape}), "
                              f"found shape {arr.shape}")
        xv = xr.Variable(dims, arr, attrs={"units": var.units, k.text_attr: var.description})
        (coords if var.coordinate else data_vars)[name] = xv
    root = root_attrs(kind)
    for key, value in (attrs or {}).items():
        if key in RESERVED_ROOT_ATTRS:
            raise ValueError(f"attribute {key!r} is set by the schema")
        root[key] = value
    ds = xr.Dataset(data_vars, coords=coords, attrs=root)
    problems = check_dataset(ds, kind)
    if problems:
        raise SchemaError(f"{kind} data does not conform to the schema", problems)
    return ds


def check_dataset(ds, kind: str | None = None) -> list[str]:
    """Problems of an in-memory xarray Dataset against the schema (empty = valid)."""
    return check_dataset_report(ds, kind)[0]


def _string_like(dtype) -> bool:
    return np.dtype(dtype).kind in "OUS"


def coordinate_names(ds) -> set[str]:
    """Variables marked as coordinates: xarray coords, or listed in a CF ``coordinates``
    attribute (of a variable or of the root) of a Dataset read with ``decode_cf=False``."""
    names = {str(c) for c in ds.coords}
    for attrs in [ds.attrs, *(v.attrs for v in ds.variables.values())]:
        text = attrs.get("coordinates")
        if isinstance(text, bytes):
            text = text.decode()
        if isinstance(text, str):
            names.update(text.split())
    return names


def _variable_problems(k: Kind, var: Variable, xv, coords: set[str]) -> list[str]:
    """Dims, shape, dtype, units, description attribute and coordinate role of one variable."""
    problems = []
    name = var.name
    want_dims = k.file_dims(var)
    if tuple(xv.dims) != want_dims:
        problems.append(f"{name}: expected dims {want_dims}, found {tuple(xv.dims)}")
    elif var.shape and tuple(xv.shape[-len(var.shape):]) != var.shape:
        problems.append(f"{name}: expected shape (n, {', '.join(map(str, var.shape))}), "
                        f"found {tuple(xv.shape)}")
    ok = _string_like(xv.dtype) if var.dtype == "str" else xv.dtype == np.dtype(var.dtype)
    if not ok:
        problems.append(f"{name}: expected dtype {var.dtype}, found {xv.dtype}")
    units = xv.attrs.get("units")
    if units != var.units:
        problems.append(f"{name}: expected units {var.units!r}, found {units!r}")
    if k.text_attr == "long_name" and not xv.attrs.get("long_name"):
        problems.append(f"{name}: expected a long_name attribute, found none")
    if var.coordinate and name not in coords:
        problems.append(f"{name}: expected a coordinate (CF 'coordinates' attribute), found a "
                        "data variable")
    return problems


def _blocks(k: Kind, arrays: Mapping):
    """(row0, {name: (n, *shape) rows}) over slices of BLOCK_ROWS along the first dim, which
    all of ``arrays`` share; further row dims (e.g. ``tracked``) are flattened into rows."""
    first = next(iter(arrays))
    xv, shape = arrays[first], k.variables[first].shape
    rows_per_index = int(np.prod(xv.shape[1:xv.ndim - len(shape)]))
    for start in range(0, xv.shape[0], BLOCK_ROWS):
        yield start * rows_per_index, {
            name: as_rows(np.asarray(a[start:start + BLOCK_ROWS].values), k.variables[name].shape)
            for name, a in arrays.items()}


def check_dataset_report(ds, kind: str | None = None) -> tuple[list[str], list[str]]:
    """(problems, warnings) of an xarray Dataset; ``kind`` defaults to its ``kind`` attr."""
    problems, newer_minor = root_problems(ds.attrs, kind)
    notes: list[str] = []
    if kind is None:
        kind = ds.attrs.get("kind")
        kind = kind.decode() if isinstance(kind, bytes) else kind
    try:
        k = get_kind(kind)
    except KeyError:
        return problems, notes
    for var in k.variables.values():
        if var.required and var.name not in ds.variables:
            problems.append(f"{var.name}: required variable missing (expected "
                            f"{var.dtype} {k.file_dims(var)} [{var.units}])")
    if ds.variables and k.row_dim not in ds.dims:
        problems.append(f"{k.row_dim}: expected dimension, found dims {tuple(ds.dims)}")
    coords = coordinate_names(ds)
    good = {}
    for name, xv in ds.variables.items():
        name = str(name)
        if name not in k.variables:
            msg = (f"{name}: unknown variable for kind {kind!r} (schema {SCHEMA_VERSION}); "
                   f"allowed: {', '.join(k.variables)}")
            (notes if newer_minor else problems).append(msg)
            continue
        found = _variable_problems(k, k.variables[name], xv, coords)
        problems += found
        if not found:
            good[name] = xv
    for name, xv in good.items():
        for row0, block in _blocks(k, {name: xv}):
            problems += value_problems(k.variables[name], block[name], row0)
    axial_axis = ds.attrs.get("axial_axis")
    for prefix in k.invariant_groups:
        group = {n: xv for n, xv in good.items()
                 if n.startswith(prefix) and n[len(prefix):] in INVARIANT_ROLES}
        if prefix + "stress" not in group and prefix + "strain" not in group:
            continue
        for row0, block in _blocks(k, group):
            problems += consistency_problems(block, prefix, axial_axis, row0)
    return dedupe_problems(problems), notes


def dedupe_problems(problems: list[str]) -> list[str]:
    """One message per variable and check (the first block that fails)."""
    seen, out = set(), []
    for p in problems:
        key = p.split(", found")[0] if " row(s) " in p else p
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out
