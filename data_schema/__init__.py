"""femxdem data schema: the one definition of every stored variable.

Name, shape, dtype, units, version of everything the project stores; the crash-safe record
writer, the readers and the validator. Reference: docs/data_schema.md.

Record files (HDF5, kind ``rve_solve``)::

    with RecordWriter("rve_log.h5", "rve_solve", diagnostics=("void_ratio",),
                      attrs={"run_id": "r1"}) as log:
        log.append(rows)      # dict of (n, *shape) arrays, or a list of dicts
        log.commit()          # atomic; survives SIGKILL at any moment
    rows = read_records("rve_log.h5", ["stress", "tangent"], where={"committed": True})
    ds = to_xarray("rve_log.h5")

History files (netCDF, kind ``rve_history``)::

    history_dataset({"stress": s, "strain": e}, {"scene": text}).to_netcdf(
        "rve_test.nc", engine="h5netcdf")

Validation: ``validate(path) -> list[str]``, ``validate_or_raise(path)``,
``main_validate(argv) -> exit code`` (``femxdem validate FILE``; also
``python -m data_schema FILE``).
"""
from ._checks import (CONSISTENCY_RTOL, SYMMETRY_RTOL, axial_strain, deviator,
                      stress_invariants, volumetric_strain)
from ._journal import rollback
from .history import check_dataset, history_dataset, open_history
from .records import (N_ROWS_ATTR, RecordWriter, SchemaError, n_rows, read_attrs,
                      read_records, to_xarray)
from .validate import (ValidationReport, main_validate, validate, validate_or_raise,
                       validation_report)
from .variables import (SCHEMA_VERSION, Kind, Variable, get_kind, kinds, optional_names,
                        parse_version, register_kind, variable, variables,
                        version_compatible)

__all__ = [
    "SCHEMA_VERSION", "Variable", "Kind", "kinds", "get_kind", "variable", "variables",
    "optional_names", "register_kind", "parse_version", "version_compatible",
    "RecordWriter", "read_records", "read_attrs", "n_rows", "to_xarray", "rollback",
    "N_ROWS_ATTR", "SchemaError",
    "history_dataset", "check_dataset", "open_history",
    "stress_invariants", "volumetric_strain", "axial_strain", "deviator",
    "SYMMETRY_RTOL", "CONSISTENCY_RTOL",
    "validate", "validate_or_raise", "validation_report", "ValidationReport", "main_validate",
]
