"""Training data: rve_solve record files -> arrays, with the schema guard and the data hash."""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field

import numpy as np

import data_schema as S

TENSORS = ("stress_before", "tangent_before", "grad_du", "stress", "tangent")
KEYS = ("run_id", "path_id", "gauss_point")


@dataclass
class TrainingData:
    """Rows for training: tensors (n, ...) float64, the group of each row, provenance."""

    stress_before: np.ndarray
    tangent_before: np.ndarray
    grad_du: np.ndarray
    stress: np.ndarray
    tangent: np.ndarray
    groups: np.ndarray            # (n,) int: one id per (file, run_id, path_id, gauss_point)
    schema_version: str           # highest version among the files (all of the same major)
    data_hash: str                # sha256 over the selected rows (see load_training_data)
    files: list[str] = field(default_factory=list)
    dropped: int = 0              # rows left out: p_before <= 0 or zero increment

    def __len__(self) -> int:
        return len(self.groups)


def check_file(path) -> str:
    """The schema_version of a usable file; ValueError naming the problem otherwise.

    Usable: kind ``rve_solve``, the schema major of this code, ``tangent_before`` stored.
    """
    path = os.fspath(path)
    try:
        attrs = S.read_attrs(path)
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise ValueError(f"{path}: not a readable HDF5 record file ({exc})") from None
    kind = attrs.get("kind")
    if kind != "rve_solve":
        raise ValueError(f"{path}: kind is {kind!r}; the surrogate trains on 'rve_solve' "
                         "record files")
    version = attrs.get("schema_version")
    supported = S.SCHEMA_VERSION
    try:
        major = S.parse_version(version)[0]
    except ValueError:
        raise ValueError(f"{path}: schema_version {version!r} is not 'major.minor'; "
                         f"supported: {supported}") from None
    if major != S.parse_version(supported)[0]:
        raise ValueError(f"{path}: schema_version {version} is not supported (this code "
                         f"reads schema {S.parse_version(supported)[0]}.x, current "
                         f"{supported})")
    try:
        S.read_records(path, ["tangent_before"], rows=slice(0, 0))
    except KeyError:
        raise ValueError(f"{path}: no 'tangent_before' variable (schema >= 1.1 optional "
                         "variable: the committed tangent each solve started from); the "
                         "surrogate needs it as its state input. Regenerate or re-log the "
                         "file with tangent_before")
    return str(version)


def load_training_data(paths, *, committed_only: bool = True) -> TrainingData:
    """Rows of one or more rve_solve files (every file checked with :func:`check_file`).

    ``committed_only`` (default): only rows with ``committed == True``; otherwise coupled
    logs' Newton trials are kept too (same start state, other ∇Δu). Rows with
    p_before <= 0 or ∇Δu = 0 are dropped (the features are scaled by p and |∇Δu|). ``data_hash`` is the sha256
    of the selected rows' tensors and group keys, file after file, so it does not depend on
    file names, creation times or compression.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [os.fspath(p) for p in paths]
    if not paths:
        raise ValueError("no training files given")
    versions = [check_file(p) for p in paths]
    h = hashlib.sha256(f"femxdem-surrogate-data v1 committed_only={committed_only}".encode())
    cols = {k: [] for k in TENSORS}
    groups, dropped, offset = [], 0, 0
    for i, path in enumerate(paths):
        where = {"committed": True} if committed_only else None
        r = S.read_records(path, list(TENSORS + KEYS), where=where)
        keep = ((-np.trace(r["stress_before"], axis1=1, axis2=2) > 0)
                & (np.abs(r["grad_du"] + r["grad_du"].transpose(0, 2, 1)).max(axis=(1, 2)) > 0))
        dropped += int((~keep).sum())
        r = {k: v[keep] for k, v in r.items()}
        for k in TENSORS:
            a = np.ascontiguousarray(r[k], dtype=np.float64)
            cols[k].append(a)
            h.update(a.tobytes())
        key = np.array([f"{run}\x00{pid}\x00{gp}" for run, pid, gp in
                        zip(r["run_id"], r["path_id"], r["gauss_point"])], dtype=object)
        h.update("\x01".join(key.tolist()).encode())
        uniq, inv = np.unique(key.astype(str), return_inverse=True) if len(key) else ([], [])
        groups.append(np.asarray(inv, np.int64) + offset)
        offset += len(uniq)
    data = {k: np.concatenate(v) for k, v in cols.items()}
    if not len(data["stress"]):
        raise ValueError(f"no usable rows in {', '.join(paths)} (committed_only="
                         f"{committed_only}, {dropped} rows with p_before <= 0 or zero grad_du)")
    version = max(versions, key=S.parse_version)
    return TrainingData(**data, groups=np.concatenate(groups), schema_version=version,
                        data_hash=h.hexdigest(), files=paths, dropped=dropped)


def split_by_group(groups: np.ndarray, val_fraction: float, seed: int):
    """(train mask, val mask): whole groups (strain paths / Gauss points) go to one side."""
    uniq = np.unique(groups)
    if len(uniq) < 2:
        raise ValueError(f"need at least 2 strain paths / Gauss points to split by path, "
                         f"found {len(uniq)}")
    if not 0 < val_fraction < 1:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")
    perm = np.random.default_rng(seed).permutation(uniq)
    n_val = min(len(uniq) - 1, max(1, int(round(val_fraction * len(uniq)))))
    val = np.isin(groups, perm[:n_val])
    return ~val, val
