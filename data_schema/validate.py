"""The validator: record files (HDF5) and netCDF files (histories, run results) against the
schema.

``femxdem validate FILE`` calls :func:`main_validate`. Checks: schema_version present and of
the same major version; kind known; every required variable present; dims/shape, dtype and
units right; row counts consistent with ``n_rows_committed``; values finite where they must
be; symmetric tensors symmetric (tangent: major and minor) within ``SYMMETRY_RTOL`` of the
row's max |entry|; stored invariants consistent with stress and strain; no unknown
variables (only a warning when the file has a newer minor version). A path that is no data
file of the schema at all (a directory, a missing file, another format) raises
:class:`NotValidatable` with one line saying what is accepted.
"""
from __future__ import annotations

import argparse
import os
import sys
import warnings
from dataclasses import dataclass, field

import h5py
import numpy as np

from ._checks import BLOCK_ROWS, dtype_matches, root_problems, value_problems
from ._journal import journal_path
from .datasets import check_dataset_report, dedupe_problems
from .errors import NotValidatable, SchemaError
from .records import N_ROWS_ATTR, decode_attr, is_string_dtype, open_for_reading
from .variables import SCHEMA_VERSION, get_kind, kinds


@dataclass
class ValidationReport:
    """What :func:`validation_report` found; ``valid`` if no problems."""

    path: str
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    kind: str | None = None
    schema_version: str | None = None
    n_rows: int | None = None

    @property
    def valid(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        """One line: "FILE: valid (N rows, schema 1.0, kind rve_solve)" or the problems."""
        if self.valid:
            return (f"{self.path}: valid ({self.n_rows} rows, schema {self.schema_version}, "
                    f"kind {self.kind})")
        return (f"{self.path}: invalid ({len(self.problems)} problem(s))\n  - "
                + "\n  - ".join(self.problems))


def accepted() -> str:
    """What the validator takes, for messages: every kind with its files."""
    return "; ".join(f"{k} ({get_kind(k).files})" for k in kinds())


def _not_validatable(path: str, why: str) -> NotValidatable:
    return NotValidatable(f"{path}: {why}; femxdem validate takes the data files of the "
                          f"schema {SCHEMA_VERSION}, by kind: {accepted()}")


def check_validatable(path) -> None:
    """NotValidatable (one line: the path, why, what is accepted) unless ``path`` is an
    existing HDF5/netCDF4 file."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise _not_validatable(path, "is a directory, not a file")
    if not os.path.exists(path):
        raise _not_validatable(path, "no such file")
    # a record file with an interrupted commit is read through its journal (open_for_reading)
    if not h5py.is_hdf5(path) and not os.path.exists(journal_path(path)):
        raise _not_validatable(path, "not an HDF5/netCDF4 file")


def validate(path) -> list[str]:
    """Problems of a data file of the schema (empty list = valid); NotValidatable if the
    path is no such file at all."""
    return validation_report(path).problems


def validate_or_raise(path) -> ValidationReport:
    """The report of a valid file; SchemaError listing the problems otherwise."""
    report = validation_report(path)
    if not report.valid:
        raise SchemaError(f"{os.fspath(path)} does not conform to the schema", report.problems)
    return report


def validation_report(path) -> ValidationReport:
    """Validate ``path``; problems and warnings (rolled-back commits, ignored rows).

    Raises NotValidatable if ``path`` is no data file of the schema at all: a directory, a
    missing file, not HDF5/netCDF4, or a file with neither a ``kind`` nor a
    ``schema_version`` root attribute (e.g. a results.nc written before schema 1.2)."""
    path = os.fspath(path)
    check_validatable(path)
    report = ValidationReport(path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            with open_for_reading(path) as f:
                attrs = {k: decode_attr(v) for k, v in f.attrs.items()}
                if "kind" not in attrs and "schema_version" not in attrs:
                    raise _not_validatable(path, "no kind/schema_version root attribute")
                report.kind = attrs.get("kind")
                report.schema_version = attrs.get("schema_version")
                layout = _layout(report.kind)
                if layout == "records":
                    _check_record_file(f, attrs, report)
            if layout == "netcdf":
                _check_netcdf(path, report)
            elif layout is None:
                report.problems += root_problems(attrs)[0]
        except OSError as e:
            report.problems.append(f"{path}: not a readable HDF5/netCDF4 file ({e})")
    report.warnings += [str(w.message) for w in caught]
    report.problems = dedupe_problems(report.problems)
    return report


def _layout(kind):
    try:
        return get_kind(kind).layout
    except KeyError:
        return None


def _check_record_file(f: h5py.File, attrs: dict, report: ValidationReport):
    problems, newer_minor = root_problems(attrs)
    report.problems += problems
    k = get_kind(report.kind)
    for key in ("created",):
        if key not in attrs:
            report.problems.append(f"{key}: expected root attribute, found none")
    n = attrs.get(N_ROWS_ATTR)
    if not isinstance(n, (int, np.integer)) or n < 0:
        report.problems.append(f"{N_ROWS_ATTR}: expected a non-negative integer root "
                               f"attribute, found {n!r}")
        return
    n = int(n)
    report.n_rows = n
    for var in k.variables.values():
        if var.required and var.name not in f:
            report.problems.append(f"{var.name}: required variable missing (expected "
                                   f"{var.dtype} (n, {', '.join(map(str, var.shape))}) "
                                   f"[{var.units}])".replace("(n, )", "(n,)"))
    good = []
    for name, obj in f.items():
        if name not in k.variables:
            msg = (f"{name}: unknown variable for kind {report.kind!r} (schema "
                   f"{SCHEMA_VERSION}); allowed: {', '.join(k.variables)}")
            if newer_minor:
                report.warnings.append(msg)
            else:
                report.problems.append(msg)
            continue
        var = k.variables[name]
        if not isinstance(obj, h5py.Dataset):
            report.problems.append(f"{name}: expected a dataset, found a group")
            continue
        before = len(report.problems)
        want = (n, *var.shape)
        if obj.ndim != len(want) or obj.shape[1:] != var.shape:
            report.problems.append(f"{name}: expected shape (n, {', '.join(map(str, var.shape))})"
                                   f", found {obj.shape}".replace("(n, )", "(n,)"))
        elif obj.shape[0] < n:
            report.problems.append(f"{name}: expected at least {N_ROWS_ATTR}={n} rows, "
                                   f"found {obj.shape[0]}")
        elif obj.shape[0] > n:
            report.warnings.append(f"{name}: {obj.shape[0] - n} row(s) beyond "
                                   f"{N_ROWS_ATTR}={n} (an unfinished write); ignored")
        if not dtype_matches(var, obj.dtype, is_string_dtype):
            report.problems.append(f"{name}: expected dtype {var.dtype}, found {obj.dtype}")
        units = decode_attr(obj.attrs.get("units"))
        if units != var.units:
            report.problems.append(f"{name}: expected units {var.units!r}, found {units!r}")
        if len(report.problems) == before:
            good.append(var)
    for var in good:
        if var.dtype != "float64":
            continue
        ds = f[var.name]
        for start in range(0, n, BLOCK_ROWS):
            found = value_problems(var, ds[start:min(n, start + BLOCK_ROWS)], start)
            if found:
                report.problems += found
                break


def _check_netcdf(path, report: ValidationReport):
    import xarray as xr

    with xr.open_dataset(path, engine="h5netcdf", decode_cf=False) as ds:
        problems, notes = check_dataset_report(ds, report.kind)
        report.problems += problems
        report.warnings += notes
        report.n_rows = int(ds.sizes.get(get_kind(report.kind).row_dim, 0))


def main_validate(argv=None) -> int:
    """``femxdem validate FILE...``: print a line per file; 0 if all valid, 1 if one is
    invalid, 2 if one is no data file at all (one error line on stderr for it)."""
    parser = argparse.ArgumentParser(prog="femxdem validate",
                                     description="Check data files against the femxdem "
                                                 f"data schema {SCHEMA_VERSION}.")
    parser.add_argument("files", nargs="+", metavar="FILE")
    parser.add_argument("-q", "--quiet", action="store_true", help="do not print warnings")
    args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    status = 0
    for path in args.files:
        try:
            report = validation_report(path)
        except NotValidatable as e:
            sys.stdout.flush()
            print(f"femxdem validate: error: {e}", file=sys.stderr)
            status = 2
            continue
        print(report.summary())
        if not args.quiet:
            for w in report.warnings:
                print(f"{path}: warning: {w}", file=sys.stderr)
        if not report.valid:
            status = max(status, 1)
    sys.stdout.flush()
    return status
