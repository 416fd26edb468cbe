"""femxdem data schema: the one definition of every stored variable.

Name, shape, dtype, units, version of everything the project stores; the crash-safe record
writer, the readers and the validator; the stress and strain invariants (eqs. 7-8,
``data_schema.invariants``) every package computes them with. Reference:
docs/data_schema.md.

Record files (HDF5, kind ``rve_solve``)::

    with RecordWriter("rve_log.h5", "rve_solve", diagnostics=("void_ratio",),
                      attrs={"run_id": "r1"}) as log:
        log.append(rows)      # dict of (n, *shape) arrays, or a list of dicts
        log.commit()          # atomic; survives SIGKILL at any moment
    rows = read_records("rve_log.h5", ["stress", "tangent"], where={"committed": True})
    ds = to_xarray("rve_log.h5")

netCDF files (kinds ``rve_history``: rve_test.nc, ``coupled_run_results``: results.nc)::

    history_dataset({"stress": s, "strain": e}, {"scene": text}).to_netcdf(
        "rve_test.nc", engine="h5netcdf")
    results_dataset(arrays, {"scene": text}).to_netcdf("results.nc", engine="h5netcdf")

Validation: ``validate(path) -> list[str]``, ``validate_or_raise(path)``,
``main_validate(argv) -> exit code`` (``femxdem validate FILE``; also
``python -m data_schema FILE``); a path that is no data file raises ``NotValidatable``.

Module layers (each imports only those below it): ``invariants``, ``errors``, ``variables``
→ ``_checks``, ``_journal`` → ``records``, ``datasets`` → ``validate`` → ``history``,
``results``.
"""
from ._checks import CONSISTENCY_RTOL, SYMMETRY_RTOL
from ._journal import rollback
from .datasets import check_dataset
from .errors import NotValidatable, SchemaError, writing, written_path
from .history import history_dataset, open_history
from .invariants import (axial_deviator, axial_strain, deviatoric_strain, deviatoric_stress,
                         mean_stress, stress_invariants, volumetric_strain)
from .records import N_ROWS_ATTR, RecordWriter, n_rows, read_attrs, read_records, to_xarray
from .results import open_results, read_results, results_dataset
from .validate import (ValidationReport, main_validate, validate, validate_or_raise,
                       validation_report)
from .variables import (SCHEMA_VERSION, Kind, Variable, get_kind, kinds, optional_names,
                        parse_version, register_kind, variable, variables,
                        version_compatible)

# ``deviator`` is deliberately not re-exported here: until schema 1.2 ``data_schema.deviator``
# was the scalar σ_a − σ_r (now ``axial_deviator``); the tensor dev a is
# ``data_schema.invariants.deviator``. A silent change of meaning under the old name would
# turn old scalar code into tensor code.
__all__ = [
    "SCHEMA_VERSION", "Variable", "Kind", "kinds", "get_kind", "variable", "variables",
    "optional_names", "register_kind", "parse_version", "version_compatible",
    "RecordWriter", "read_records", "read_attrs", "n_rows", "to_xarray", "rollback",
    "N_ROWS_ATTR", "SchemaError", "NotValidatable", "writing", "written_path",
    "history_dataset", "check_dataset", "open_history",
    "results_dataset", "open_results", "read_results",
    "stress_invariants", "mean_stress", "deviatoric_stress", "volumetric_strain",
    "deviatoric_strain", "axial_strain", "axial_deviator",
    "SYMMETRY_RTOL", "CONSISTENCY_RTOL",
    "validate", "validate_or_raise", "validation_report", "ValidationReport", "main_validate",
]
