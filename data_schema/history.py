"""Element-test histories (``rve_history``) as xarray Datasets saved to netCDF.

Build with :func:`history_dataset`, save with ``ds.to_netcdf(path, engine="h5netcdf")``,
read with :func:`open_history`.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .datasets import build_dataset
from .invariants import axial_strain, stress_invariants, volumetric_strain
from .validate import validate_or_raise
from .variables import variable


def history_dataset(data: Mapping, attrs: Mapping | None = None, *, axial_axis: int = 2,
                    kind: str = "rve_history"):
    """A schema-conforming Dataset from {name: array with a leading increment dimension}.

    ``stress`` and ``strain`` (tension positive) are needed; ``p``, ``q`` (eq. 7),
    ``axial_strain`` and ``volumetric_strain`` (compression positive, eq. 8) are derived from
    them when not given (ε_v as -tr ε: pass -ΔV/V_0 when it is known). The axial direction is
    ``axial_axis`` (0 x, 1 y, 2 z; stored as a root attribute). Optional variables are
    included when given. Raises SchemaError if the result does not conform.
    """
    values = {name: np.asarray(v) for name, v in data.items()}
    for name in values:
        variable(name, kind)  # KeyError naming the allowed ones, before any derivation
    if "stress" in values:
        p, q = stress_invariants(values["stress"])
        values.setdefault("p", p)
        values.setdefault("q", q)
    if "strain" in values:
        strain = np.asarray(values["strain"], dtype=float)
        values.setdefault("volumetric_strain", volumetric_strain(strain))
        values.setdefault("axial_strain", axial_strain(strain, axial_axis))
    root = {"axial_axis": np.int64(axial_axis)}
    for key, value in (attrs or {}).items():
        if key in ("schema_version", "kind"):
            raise ValueError(f"attribute {key!r} is set by history_dataset")
        root[key] = value
    return build_dataset(kind, values, root)


def open_history(path, validate: bool = True):
    """A history file (netCDF) as an xarray Dataset, checked against the schema first."""
    import xarray as xr

    if validate:
        validate_or_raise(path)
    return xr.open_dataset(path, engine="h5netcdf")
