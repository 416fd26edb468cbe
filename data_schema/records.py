"""Record files (HDF5): the crash-safe writer and the readers.

Layout of a record file (e.g. ``rve_log.h5``)::

    /                root attrs: schema_version, kind, created, n_rows_committed, user attrs
    /<variable>      one dataset per stored variable, shape (N, *variable.shape),
                     chunked (chunk_rows, *shape), resizable along axis 0, gzip level 4;
                     attrs units, description; strings are variable-length UTF-8

Crash-safety contract: the file is closed between commits; :meth:`RecordWriter.commit` opens
it, extends every dataset, writes the rows, sets ``n_rows_committed`` last, and closes, all
through an undo journal (``<file>.journal``, see ``_journal``). A process killed at any
moment (SIGKILL included) leaves a file holding exactly the rows of the commits that
returned: an interrupted commit is rolled back by the next writer and hidden from readers.
Readers use only rows < ``n_rows_committed`` and warn about any rows beyond it.
"""
from __future__ import annotations

import contextlib
import os
import warnings
from collections.abc import Mapping, Sequence

import h5py
import numpy as np

from . import _journal
from ._checks import value_problems
from .errors import SchemaError, writing
from .variables import (SCHEMA_VERSION, Variable, get_kind, root_attrs, variable,
                        version_compatible)

N_ROWS_ATTR = "n_rows_committed"
RESERVED_ATTRS = ("schema_version", "kind", "created", N_ROWS_ATTR)
STRING_DTYPE = h5py.string_dtype("utf-8")


# ------------------------------------------------------------------------- opening
@contextlib.contextmanager
def open_for_reading(path):
    """h5py.File of ``path`` as last committed (an interrupted commit is hidden)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(path)
    if os.path.exists(_journal.journal_path(path)):
        warnings.warn(f"{path}: an interrupted commit was found; reading the file as it "
                      "was before it (the next writer will roll it back)", stacklevel=3)
        view = _journal.RolledBackView(path)
        try:
            with h5py.File(view, "r") as f:
                yield f
        finally:
            view.close()
    else:
        try:
            f = h5py.File(path, "r", locking=False)
        except OSError:
            if not os.path.exists(_journal.journal_path(path)):
                raise
            # a commit started while we opened: read the file as it was before it
            with open_for_reading(path) as f:
                yield f
            return
        with f:
            yield f


def is_string_dtype(dtype) -> bool:
    """Whether an HDF5 dataset dtype holds strings."""
    return h5py.check_string_dtype(dtype) is not None


def read_column(ds: h5py.Dataset, sel=slice(None)) -> np.ndarray:
    """Rows ``sel`` of a dataset; strings as an object array of str."""
    if is_string_dtype(ds.dtype):
        return np.asarray(ds.asstr()[sel], dtype=object)
    return ds[sel]


def decode_attr(value):
    """An HDF5 attribute as a Python value (bytes and string arrays decoded, numpy scalars
    as Python scalars)."""
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.ndarray) and value.dtype.kind in "SO":
        return [v.decode() if isinstance(v, bytes) else v for v in value.tolist()]
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_attrs(path) -> dict:
    """Root attributes of a record file (schema_version, kind, created, user attrs, ...)."""
    with open_for_reading(path) as f:
        return {k: decode_attr(v) for k, v in f.attrs.items()}


def n_rows(path) -> int:
    """Number of committed rows of a record file."""
    with open_for_reading(path) as f:
        return int(f.attrs[N_ROWS_ATTR])


# ------------------------------------------------------------------------- conversion
def _as_rows(var: Variable, value) -> np.ndarray:
    """``value`` as an array of rows (n, *shape) of the schema dtype, or one row (*shape)."""
    if var.dtype == "str":
        arr = np.asarray(value, dtype=object)
        flat = arr.reshape(-1)
        for i, v in enumerate(flat):
            if isinstance(v, bytes):
                flat[i] = v.decode("utf-8")
            elif not isinstance(v, str):
                raise SchemaError(f"{var.name}: expected str, found {type(v).__name__}")
        return arr
    arr = np.asarray(value)
    if var.dtype == "float64":
        if arr.dtype.kind not in "biuf":
            raise SchemaError(f"{var.name}: expected float64, found {arr.dtype}")
        return arr.astype(np.float64, copy=False)
    if var.dtype == "int64":
        if arr.dtype.kind == "f" and not np.all(np.equal(np.mod(arr, 1), 0)):
            raise SchemaError(f"{var.name}: expected int64, found non-integer floats")
        if arr.dtype.kind not in "biuf":
            raise SchemaError(f"{var.name}: expected int64, found {arr.dtype}")
        return arr.astype(np.int64)
    # bool
    if arr.dtype.kind == "b":
        return arr
    if arr.dtype.kind in "iu" and np.isin(arr, (0, 1)).all():
        return arr.astype(bool)
    raise SchemaError(f"{var.name}: expected bool, found {arr.dtype}")


def normalize_rows(kind: str, names: Sequence[str], records, what="records") -> dict:
    """Schema-conforming {name: (n, *shape) array} from a dict of arrays or a list of dicts.

    Every name in ``names`` must be given; a value with exactly the per-row shape (a scalar
    for scalar variables) is broadcast to all rows.
    """
    if isinstance(records, Mapping):
        columns = dict(records)
    else:
        rows = list(records)
        keys = []
        for r in rows:
            keys.extend(k for k in r if k not in keys)
        missing = [(i, k) for i, r in enumerate(rows) for k in keys if k not in r]
        if missing:
            i, k = missing[0]
            raise SchemaError(f"{k}: missing from row {i} of the {what} (list of dicts)")
        columns = {k: [r[k] for r in rows] for k in keys}
        if not rows:
            return {n: np.zeros((0, *variable(n, kind).shape), variable(n, kind).numpy_dtype)
                    for n in names}
    allowed = set(names)
    unknown = [k for k in columns if k not in allowed]
    if unknown:
        k = unknown[0]
        try:
            var = variable(k, kind)
        except KeyError as e:
            raise SchemaError(str(e.args[0])) from None
        raise SchemaError(f"{var.name}: optional variable not configured for this file; "
                          f"configured: {', '.join(names)}")
    missing = [n for n in names if n not in columns]
    if missing:
        raise SchemaError(f"{missing[0]}: required in the {what} but missing "
                          f"(missing: {', '.join(missing)})")
    arrays = {n: _as_rows(variable(n, kind), columns[n]) for n in names}
    counts = {}
    for n, a in arrays.items():
        shape = variable(n, kind).shape
        if a.shape == shape:
            continue
        if a.shape[1:] != shape:
            raise SchemaError(f"{n}: expected shape (n, {', '.join(map(str, shape))}) or "
                              f"{shape}, found {a.shape}".replace("(n, )", "(n,)"))
        counts[n] = a.shape[0]
    sizes = set(counts.values())
    if len(sizes) > 1:
        raise SchemaError(f"inconsistent row counts: {counts}")
    n = sizes.pop() if sizes else 1
    for name, a in arrays.items():
        shape = variable(name, kind).shape
        if a.shape == shape and name not in counts:
            arrays[name] = np.broadcast_to(a, (n, *shape)).copy()
    return arrays


def _check_values(kind, arrays, row0=0):
    problems = []
    for name, a in arrays.items():
        problems += value_problems(variable(name, kind), a, row0)
    if problems:
        raise SchemaError("records do not conform to the schema", problems)


# ------------------------------------------------------------------------- writer
class RecordWriter:
    """Buffers rows in memory; :meth:`commit` appends them to the HDF5 file atomically.

    ``mode``: "a" create or continue an existing file (resume), "w" start a new file,
    "x" fail if the file exists. ``diagnostics``: the optional variables to store; on reopen
    ``None`` means "whatever the file has", anything else must match it.
    ``durable=True`` also fsyncs (survives power loss, not only a killed process).
    One writer per file at a time.
    """

    def __init__(self, path, kind: str = "rve_solve", diagnostics: Sequence[str] | None = None,
                 attrs: Mapping | None = None, *, mode: str = "a", chunk_rows: int = 1024,
                 compression: str | None = "gzip", durable: bool = False):
        self.path = os.fspath(path)
        self.kind = kind
        k = get_kind(kind)
        if k.layout != "records":
            raise ValueError(f"kind {kind!r} is stored as {k.layout}, not as a record file; "
                             "use history_dataset")
        if mode not in ("a", "w", "x"):
            raise ValueError(f"mode must be 'a', 'w' or 'x', got {mode!r}")
        self.durable = durable
        self._pending_attrs = dict(attrs or {})
        for key in self._pending_attrs:
            if key in RESERVED_ATTRS:
                raise ValueError(f"attribute {key!r} is set by the writer")
        self._buffer: list[dict] = []
        self._closed = False
        exists = os.path.exists(self.path)
        if exists and mode == "x":
            raise FileExistsError(self.path)
        if exists and mode == "a":
            self._reopen(diagnostics)
        else:
            self.diagnostics = self._check_diagnostics(diagnostics or ())
            self._create(chunk_rows, compression)
        self.names = tuple(v for v in k.variables
                           if k.variables[v].required or v in self.diagnostics)

    # -- setup
    def _check_diagnostics(self, diagnostics) -> tuple[str, ...]:
        if isinstance(diagnostics, str):
            diagnostics = (diagnostics,)
        out = []
        for name in diagnostics:
            var = variable(name, self.kind)
            if var.required:
                raise ValueError(f"{name}: required variable, not a diagnostic")
            out.append(name)
        return tuple(n for n in get_kind(self.kind).variables if n in out)

    def _create(self, chunk_rows, compression):
        tmp = f"{self.path}.tmp-{os.getpid()}"
        # persistent free-space tracking: space of chunks rewritten by later commits is
        # reused instead of leaking (the file would otherwise grow several-fold)
        with writing(self.path), h5py.File(tmp, "w", libver=("v110", "latest"),
                                           fs_strategy="fsm", fs_persist=True) as f:
            for key, value in root_attrs(self.kind).items():
                f.attrs[key] = value
            _set_user_attrs(f, self._pending_attrs)
            for var in get_kind(self.kind).variables.values():
                if not (var.required or var.name in self.diagnostics):
                    continue
                dtype = STRING_DTYPE if var.dtype == "str" else np.dtype(var.dtype)
                ds = f.create_dataset(var.name, shape=(0, *var.shape),
                                      maxshape=(None, *var.shape),
                                      chunks=(max(1, int(chunk_rows)), *var.shape),
                                      dtype=dtype, compression=compression)
                ds.attrs["units"] = var.units
                ds.attrs["description"] = var.description
            f.attrs[N_ROWS_ATTR] = np.int64(0)
        if self.durable:
            _fsync_path(tmp)
        # an interrupted commit of the file being replaced is undone first, so that no
        # moment exists where its journal could be applied to the new file
        _journal.rollback(self.path, self.durable)
        os.replace(tmp, self.path)
        self._pending_attrs = {}
        self._n_committed = 0

    def _reopen(self, diagnostics):
        if _journal.rollback(self.path, self.durable):
            warnings.warn(f"{self.path}: rolled back an interrupted commit", stacklevel=3)
        with h5py.File(self.path, "r", locking=False) as f:
            kind = decode_attr(f.attrs.get("kind"))
            version = decode_attr(f.attrs.get("schema_version"))
            if kind != self.kind:
                raise SchemaError(f"{self.path}: kind is {kind!r}, writer is {self.kind!r}")
            if version is None or not version_compatible(version):
                raise SchemaError(f"{self.path}: schema_version {version!r} is not "
                                  f"compatible with {SCHEMA_VERSION}")
            n = int(f.attrs[N_ROWS_ATTR])
            stored = tuple(n for n in get_kind(self.kind).variables if n in f)
            lengths = {name: f[name].shape[0] for name in f if isinstance(f[name], h5py.Dataset)}
        k = get_kind(self.kind)
        missing = [v.name for v in k.variables.values() if v.required and v.name not in stored]
        if missing:
            raise SchemaError(f"{self.path}: required variables missing: {', '.join(missing)}")
        have = tuple(name for name in stored if not k.variables[name].required)
        if diagnostics is not None and self._check_diagnostics(diagnostics) != have:
            raise ValueError(f"{self.path}: stores diagnostics {have}, writer asked for "
                             f"{self._check_diagnostics(diagnostics)}")
        self.diagnostics = have
        self._n_committed = n
        if any(length != n for length in lengths.values()) or self._pending_attrs:
            with self._session() as f:  # drop rows of an unfinished write, set attrs
                for name, length in lengths.items():
                    if length > n:
                        f[name].resize(n, axis=0)
                _set_user_attrs(f, self._pending_attrs)
            self._pending_attrs = {}

    @contextlib.contextmanager
    def _session(self):
        with writing(self.path):
            jf = _journal.JournaledFile(self.path, durable=self.durable)
            ok = False
            try:
                with h5py.File(jf, "r+") as f:
                    yield f
                    f.flush()
                ok = True
            finally:
                jf.close(commit=ok)

    # -- public
    @property
    def n_rows_committed(self) -> int:
        """Rows in the file (committed)."""
        return self._n_committed

    @property
    def n_rows_pending(self) -> int:
        """Rows buffered since the last commit."""
        return sum(len(b[self.names[0]]) for b in self._buffer)

    def append(self, records) -> int:
        """Buffer rows: a dict of arrays with a leading row dimension, or a list of dicts.

        Values are checked now (names, shapes, dtypes, finiteness, tangent symmetry), so a
        file never receives a row the validator would reject. Returns the rows appended.
        """
        self._check_open()
        arrays = normalize_rows(self.kind, self.names, records)
        _check_values(self.kind, arrays, self._n_committed + self.n_rows_pending)
        self._buffer.append(arrays)
        return len(arrays[self.names[0]])

    def pending(self) -> dict[str, np.ndarray]:
        """The buffered rows as one dict of arrays (a copy)."""
        self._consolidate()
        return {k: v.copy() for k, v in self._buffer[0].items()} if self._buffer else {}

    def set_pending(self, name: str, value, where=None) -> int:
        """Overwrite ``name`` in the buffered rows selected by ``where`` (all if None).

        ``where`` as in :func:`read_records`: {name: value | values} or a bool mask over the
        buffered rows. E.g. mark the converged iteration's solves:
        ``w.set_pending("committed", True, where={"iteration": last})``.
        Returns the number of rows changed.
        """
        self._check_open()
        if name not in self.names:
            variable(name, self.kind)
            raise SchemaError(f"{name}: not configured for this file")
        self._consolidate()
        if not self._buffer:
            return 0
        cols = self._buffer[0]
        mask = _where_mask(cols, where, len(cols[name]))
        var = variable(name, self.kind)
        new = cols[name].copy()
        new[mask] = _as_rows(var, value)
        _check_values(self.kind, {name: new[mask]}, self._n_committed)
        cols[name] = new
        return int(mask.sum())

    def set_attrs(self, **attrs) -> None:
        """Root attributes to store at the next commit."""
        for key in attrs:
            if key in RESERVED_ATTRS:
                raise ValueError(f"attribute {key!r} is set by the writer")
        self._pending_attrs.update(attrs)

    def commit(self) -> int:
        """Write the buffered rows (and pending attrs) in one atomic session.

        Returns the number of committed rows in the file. On an error the file is left as
        it was and the rows stay buffered.
        """
        self._check_open()
        self._consolidate()
        if not self._buffer and not self._pending_attrs:
            return self._n_committed
        cols = self._buffer[0] if self._buffer else {}
        k = len(cols[self.names[0]]) if cols else 0
        n0, n1 = self._n_committed, self._n_committed + k
        with self._session() as f:
            for name, values in cols.items():
                ds = f[name]
                ds.resize(n1, axis=0)
                ds[n0:n1] = values
            _set_user_attrs(f, self._pending_attrs)
            f.attrs[N_ROWS_ATTR] = np.int64(n1)
        if self.durable:
            _fsync_path(os.path.dirname(os.path.abspath(self.path)))
        self._buffer = []
        self._pending_attrs = {}
        self._n_committed = n1
        return n1

    def truncate(self, n_rows: int) -> None:
        """Drop the committed rows from ``n_rows`` on (a run resumed from an earlier
        checkpoint forgets what it will compute again); crash-safe like a commit."""
        self._check_open()
        if not 0 <= int(n_rows) <= self._n_committed:
            raise ValueError(f"truncate: n_rows must be in [0, {self._n_committed}], got {n_rows}")
        if self._buffer:
            raise RuntimeError("truncate() with rows buffered; commit or close first")
        n = int(n_rows)
        with self._session() as f:
            for name in self.names:
                f[name].resize(n, axis=0)
            f.attrs[N_ROWS_ATTR] = np.int64(n)
        self._n_committed = n

    def close(self, commit: bool = True) -> None:
        """Commit what is buffered (unless ``commit=False``, which drops it) and close."""
        if self._closed:
            return
        if commit:
            self.commit()
        self._buffer = []
        self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None and self.n_rows_pending:
            warnings.warn(f"{self.path}: exception; {self.n_rows_pending} uncommitted rows "
                          "dropped", stacklevel=2)
        self.close(commit=exc_type is None)

    # -- internals
    def _check_open(self):
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")

    def _consolidate(self):
        if len(self._buffer) > 1:
            self._buffer = [{n: np.concatenate([b[n] for b in self._buffer]) for n in self.names}]


def _set_user_attrs(f: h5py.File, attrs: Mapping):
    for key, value in attrs.items():
        if key in RESERVED_ATTRS:
            raise ValueError(f"attribute {key!r} is set by the writer")
        if value is None:
            raise TypeError(f"attribute {key!r}: None cannot be stored")
        if isinstance(value, (list, tuple)) and value and all(isinstance(v, str) for v in value):
            value = np.array(value, dtype=STRING_DTYPE)
        f.attrs[key] = value


def _fsync_path(path):
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# ------------------------------------------------------------------------- readers
def _where_mask(columns: Mapping, where, n: int) -> np.ndarray:
    """Boolean row mask: ``where`` is None, a bool array, or {name: value | list of values}."""
    if where is None:
        return np.ones(n, bool)
    if not isinstance(where, Mapping):
        mask = np.asarray(where)
        if mask.dtype != bool or mask.shape != (n,):
            raise ValueError(f"where: expected a dict or a bool mask of shape ({n},), "
                             f"found {mask.dtype} {mask.shape}")
        return mask
    mask = np.ones(n, bool)
    for name, cond in where.items():
        col = columns[name]
        if callable(cond):  # would compare unequal to every row and select nothing
            raise TypeError(f"where[{name!r}]: expected a value or a list of values, found a "
                            "callable; pass a bool mask over the rows instead")
        if isinstance(cond, (list, tuple, set, np.ndarray)):
            m = np.isin(col, list(cond))
        else:
            m = col == cond
        if m.shape != (n,):
            raise ValueError(f"where[{name!r}]: expected one bool per row, found shape {m.shape}")
        mask &= m
    return mask


def read_records(path, variables: Sequence[str] | None = None,
                 where: Mapping | np.ndarray | None = None,
                 rows: slice | None = None) -> dict[str, np.ndarray]:
    """Committed rows of a record file as {name: (n, *shape) array}.

    ``variables``: names to read (default every stored schema variable). ``rows``: a slice
    of committed rows. ``where``: {name: value} (equality), {name: [values]} (membership),
    or a bool mask over the selected rows; the where variables need not be among
    ``variables``. Strings come back as object arrays of str.
    """
    with open_for_reading(path) as f:
        kind = decode_attr(f.attrs.get("kind"))
        k = get_kind(kind)
        if k.layout != "records":
            raise ValueError(f"{path} is a {kind} file ({k.layout}); use open_history")
        n = int(f.attrs[N_ROWS_ATTR])
        stored = [name for name in k.variables if name in f]
        for name in stored:
            if f[name].shape[0] > n:
                warnings.warn(f"{path}: {name} holds {f[name].shape[0] - n} row(s) beyond "
                              f"{N_ROWS_ATTR}={n}; ignored", stacklevel=2)
        names = list(stored if variables is None else variables)
        wanted = names + [w for w in (where if isinstance(where, Mapping) else ())
                          if w not in names]
        for name in wanted:
            if name not in f:
                variable(name, kind)  # KeyError naming the allowed ones if unknown
                raise KeyError(f"{name!r} is not stored in {path}; stored: {', '.join(stored)}")
        sel = slice(*(rows or slice(None)).indices(n))
        count = len(range(sel.start, sel.stop, sel.step))
        columns = {name: read_column(f[name], sel) for name in wanted}
    mask = _where_mask(columns, where, count)
    return {name: columns[name][mask] for name in names}


def to_xarray(path, variables: Sequence[str] | None = None, where=None, rows=None):
    """A record file as an xarray.Dataset: dims ``record`` and tensor dims i, j, k, l;
    variable attrs units and description; root attrs as dataset attrs."""
    import xarray as xr

    attrs = read_attrs(path)
    kind = attrs.get("kind")
    data = read_records(path, variables, where, rows)
    row_dim = get_kind(kind).row_dim
    data_vars = {}
    for name, values in data.items():
        var = variable(name, kind)
        data_vars[name] = xr.Variable((row_dim, *var.dims), values,
                                      attrs={"units": var.units,
                                             "description": var.description})
    return xr.Dataset(data_vars, attrs=attrs)
