"""The results of a coupled run (``coupled_run_results``, ``results.nc``) as xarray Datasets.

Build with :func:`results_dataset` (the run's writer, ``coupled/outputs.py``), save with
``ds.to_netcdf(path, engine="h5netcdf")``; read with :func:`open_results` or, as plain
arrays, :func:`read_results`. Row dims: ``step_index`` (one row per committed (sub)step, row
0 the initial state; coordinates ``step`` and ``axial_strain``), ``tracked``,
``output_step``, ``gauss_point``, ``node``. Reference: docs/data_schema.md.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .datasets import build_dataset
from .validate import validate_or_raise

KIND = "coupled_run_results"


def results_dataset(data: Mapping, attrs: Mapping | None = None):
    """A schema-conforming results Dataset from {name: array}: dims, CF ``units`` and
    ``long_name`` from the registry, ``step`` and ``axial_strain`` as coordinates; the
    values are stored as given. Raises SchemaError if the result does not conform."""
    return build_dataset(KIND, data, attrs)


def open_results(path, validate: bool = True):
    """A results file as an xarray Dataset, checked against the schema first."""
    import xarray as xr

    if validate:
        validate_or_raise(path)
    return xr.open_dataset(path, engine="h5netcdf")


def read_results(path, validate: bool = True) -> dict[str, np.ndarray]:
    """Every variable of a results file, coordinates included, as {name: array}."""
    with open_results(path, validate) as ds:
        return {str(name): xv.values for name, xv in ds.variables.items()}
