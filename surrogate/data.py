"""Training data of the learned Newton matrix: secant pairs from rve_solve record files.

Under restore updates every Newton trial of a Gauss point in a step starts from the same
committed state, so two trials i < j of that point and step give a secant of the map
∇Δu → σ near iterate i:

    s = sym(H_j − H_i),   y = σ_j − σ_i,   state: (σ_i, D_i, H_i)

— what a Newton matrix at iterate i should reproduce (D_N : s ≈ y). Trials are grouped by
(file, run_id, path_id, gauss_point, step, stress_before): the same point, step and start
state. Pairs are kept when j − i ≤ ``ahead`` and ``min_rel``·|h| ≤ |s| ≤ ``max_rel``·|h|,
h = sym H_i (smaller secants are the DEM's noise, not its response: measured σ̂ 0.005–0.04
at 1–10 % of |H|; larger ones are not Newton corrections: a divergent trial, another
attempt), and the state at i kept at least ``min_pressure`` of the start state's mean
pressure (measured: trials at p = 3 Pa, an RVE that lost its contacts, gave secants 10⁶×
the typical and dominated the loss).
Every row is a solve from its start state, the committed ones included (a coupled log marks
the trial that committed; a dataset's committed row is the path's increment). A committed
row also gives the pair (committed increment, stress change) of the step it ends — the
per-point secant baseline (coupled.fem.secant) of the next step's trials, stored with them
as ``prev_s``, ``prev_y`` (NaN where there is none).

``kind = "response"`` (the learned first iterate, issue 23) pairs every solve with the state
it started from instead: state (σ_n, D_n) = the committed ``stress_before`` and
``tangent_before``, the increment H = its ∇Δu (so h is the direction it loads the point in),
s = sym H, y = σ − σ_n — the secant from the committed state that a first iterate needs.
Every row of a restore log is one (each trial is a straight solve from the committed state),
as is every row of a dataset; rows whose stress fell below ``min_pressure`` of the start's are
dropped as above. It needs the ``tangent_before`` column (schema ≥ 1.1).

Sources: coupled logs (``rve_log.h5`` of restore runs: every Newton trial is a row) and
datasets whose sampler solved a fan of trial increments around each committed state
(``surrogate.synthetic.write_dataset(fan=...)``); datasets of committed paths alone hold
no pairs and are refused.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field

import numpy as np

import data_schema as S

from .features import sym, to_mandel

VARIABLES = ("run_id", "path_id", "gauss_point", "step", "committed", "grad_du",
             "stress_before", "stress", "tangent")
KINDS = ("secant", "response")
"""What a model learns: the secant between Newton trials (its Newton matrix), or the response
from the committed state (its first iterate)."""


@dataclass
class SecantPairs:
    """Pairs (n rows): the state at iterate i and the secant (s, y) to a later trial."""

    stress: np.ndarray            # (n,3,3) σ_i
    tangent: np.ndarray           # (n,3,3,3,3) eq. 9 tangent of trial i
    grad_du: np.ndarray           # (n,3,3) H_i, from the start-of-step state
    s: np.ndarray                 # (n,3,3) sym(H_j − H_i)
    y: np.ndarray                 # (n,3,3) σ_j − σ_i
    prev_s: np.ndarray            # (n,3,3) the point's previous committed increment (or NaN)
    prev_y: np.ndarray            # (n,3,3) the stress change it caused (or NaN)
    groups: np.ndarray            # (n,) int: one id per (file, run_id, path_id, gauss_point)
    schema_version: str
    data_hash: str
    files: list[str] = field(default_factory=list)
    counts: dict = field(default_factory=dict)   # trials, pairs kept, dropped (small / p<=0)

    def __len__(self) -> int:
        return len(self.groups)

    def select(self, mask: np.ndarray) -> "SecantPairs":
        arrays = {k: getattr(self, k)[mask] for k in
                  ("stress", "tangent", "grad_du", "s", "y", "prev_s", "prev_y", "groups")}
        return SecantPairs(**arrays, schema_version=self.schema_version,
                           data_hash=self.data_hash, files=self.files, counts=self.counts)


def check_file(path) -> str:
    """The schema_version of a usable rve_solve file; ValueError naming the problem."""
    path = os.fspath(path)
    try:
        attrs = S.read_attrs(path)
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise ValueError(f"{path}: not a readable HDF5 record file ({exc})") from None
    kind = attrs.get("kind")
    if kind != "rve_solve":
        raise ValueError(f"{path}: kind is {kind!r}; the learned Newton matrix trains on "
                         "'rve_solve' record files (coupled logs, datasets with trial fans)")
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
    return str(version)


def _norm(x: np.ndarray) -> np.ndarray:
    return np.linalg.norm(to_mandel(x), axis=-1)


def load_pairs(paths, *, min_rel: float = 1e-2, max_rel: float = 1.0, ahead: int = 3,
               min_pressure: float = 0.1, kind: str = "secant") -> SecantPairs:
    """The secant pairs of one or more rve_solve files (see the module docstring); ``kind``
    "response": the pairs of each solve with its committed start state.

    ``data_hash`` is the sha256 of the selected pairs, file after file (not of file names
    or creation times). ValueError when no file holds a pair.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [os.fspath(p) for p in paths]
    if not paths:
        raise ValueError("no training files given")
    if not 0 <= min_rel < 1:
        raise ValueError(f"min_rel must be in [0, 1), got {min_rel}")
    if ahead < 1:
        raise ValueError(f"ahead must be >= 1, got {ahead}")
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    versions = [check_file(p) for p in paths]
    if kind == "response":
        return _response_pairs(paths, versions, min_pressure)
    h = hashlib.sha256(f"femxdem secant pairs v2 min_rel={min_rel} max_rel={max_rel} "
                       f"ahead={ahead} min_pressure={min_pressure}".encode())
    blocks = _Blocks(h)
    counts = dict(trials=0, pairs=0, dropped_small=0, dropped_large=0, dropped_pressure=0)
    for path in paths:
        r = S.read_records(path, list(VARIABLES))
        point = _points(r)
        start = [row.tobytes() for row in np.ascontiguousarray(r["stress_before"])]
        ended = _ended(r, point)
        trials: dict[tuple, list[int]] = {}
        for k in range(len(point)):
            trials.setdefault((point[k], int(r["step"][k]), start[k]), []).append(k)
        counts["trials"] += len(point)
        ii, jj, pp = [], [], []
        p = -np.trace(r["stress"], axis1=1, axis2=2) / 3.0
        p0 = -np.trace(r["stress_before"], axis1=1, axis2=2) / 3.0
        size = _norm(r["grad_du"])
        for (pt, _, st), rows in trials.items():
            prev = ended.get((pt, st), -1)
            for a, i in enumerate(rows):
                for j in rows[a + 1:a + 1 + ahead]:
                    if p[i] <= max(0.0, min_pressure * p0[i]) or size[i] <= 0:
                        counts["dropped_pressure"] += 1
                        continue
                    ds = _norm(r["grad_du"][j] - r["grad_du"][i])
                    if ds < min_rel * size[i]:
                        counts["dropped_small"] += 1
                        continue
                    if ds > max_rel * size[i]:
                        counts["dropped_large"] += 1
                        continue
                    ii.append(i), jj.append(j), pp.append(prev)
        ii, jj, pp = (np.asarray(a, np.int64) for a in (ii, jj, pp))
        prev_s, prev_y = _previous(r, pp)
        blocks.add(point[ii], stress=r["stress"][ii], tangent=r["tangent"][ii],
                   grad_du=r["grad_du"][ii], s=sym(r["grad_du"][jj] - r["grad_du"][ii]),
                   y=r["stress"][jj] - r["stress"][ii], prev_s=prev_s, prev_y=prev_y)
        counts["pairs"] += len(ii)
    return blocks.pairs(paths, versions, counts, empty=(
        f"no secant pairs in {', '.join(paths)}: they come from Newton trials of restore "
        f"runs (a coupled rve_log.h5) or datasets sampled with trial fans ({counts})"))


def _points(r: dict) -> np.ndarray:
    """One id per row's Gauss point / strain path: (run_id, path_id, gauss_point)."""
    return np.array([f"{a}\x00{b}\x00{c}" for a, b, c in
                     zip(r["run_id"], r["path_id"], r["gauss_point"])], dtype=object)


def _ended(r: dict, point: np.ndarray) -> dict:
    """The committed row that ended in each state: (point, stress after as bytes) -> row."""
    stress = np.ascontiguousarray(r["stress"])
    return {(point[k], stress[k].tobytes()): k
            for k in np.flatnonzero(np.asarray(r["committed"], bool))}


def _previous(r: dict, prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(prev_s, prev_y) of the committed rows ``prev`` (NaN where -1: no such row)."""
    has = prev >= 0
    prev_s, prev_y = np.full((len(prev), 3, 3), np.nan), np.full((len(prev), 3, 3), np.nan)
    prev_s[has] = sym(r["grad_du"][prev[has]])
    prev_y[has] = r["stress"][prev[has]] - r["stress_before"][prev[has]]
    return prev_s, prev_y


class _Blocks:
    """The pairs of file after file: hashed into ``h``, grouped by Gauss point / path."""

    def __init__(self, h):
        self.h, self.cols, self.groups, self.offset = h, [], [], 0

    def add(self, points: np.ndarray, **arrays) -> None:
        block = {n: np.ascontiguousarray(v, np.float64) for n, v in arrays.items()}
        for v in block.values():
            self.h.update(v.tobytes())
        uniq, inv = np.unique(points.astype(str), return_inverse=True) if len(points) \
            else (np.array([]), np.zeros(0, np.int64))
        self.h.update("\x01".join(uniq.tolist()).encode())
        self.cols.append(block)
        self.groups.append(np.asarray(inv, np.int64) + self.offset)
        self.offset += len(uniq)

    def pairs(self, paths, versions, counts, empty: str) -> SecantPairs:
        data = {n: np.concatenate([c[n] for c in self.cols]) for n in self.cols[0]}
        if not len(data["s"]):
            raise ValueError(empty)
        return SecantPairs(**data, groups=np.concatenate(self.groups),
                           schema_version=max(versions, key=S.parse_version),
                           data_hash=self.h.hexdigest(), files=list(paths), counts=counts)


def _response_pairs(paths, versions, min_pressure: float) -> SecantPairs:
    """kind "response" (the module docstring): one pair per solve, from its start state."""
    blocks = _Blocks(hashlib.sha256(f"femxdem response pairs v1 min_pressure={min_pressure}"
                                    .encode()))
    counts = dict(trials=0, pairs=0, dropped_small=0, dropped_large=0, dropped_pressure=0)
    for path in paths:
        try:
            r = S.read_records(path, [*VARIABLES, "tangent_before"])
        except KeyError:
            raise ValueError(f"{path}: response pairs need the tangent_before column "
                             "(schema >= 1.1)") from None
        point = _points(r)
        ended = _ended(r, point)
        p0 = -np.trace(r["stress_before"], axis1=1, axis2=2) / 3.0
        p = -np.trace(r["stress"], axis1=1, axis2=2) / 3.0
        size = _norm(r["grad_du"])
        ok = (p0 > 0) & (size > 0) & np.isfinite(r["tangent_before"]).reshape(len(p), -1).all(1)
        keep = ok & (p > min_pressure * p0)
        counts["trials"] += len(point)
        counts["dropped_pressure"] += int((~keep).sum())
        k = np.flatnonzero(keep)
        prev = np.array([ended.get((point[i], r["stress_before"][i].tobytes()), -1) for i in k],
                        np.int64)
        prev_s, prev_y = _previous(r, prev)
        blocks.add(point[k], stress=r["stress_before"][k], tangent=r["tangent_before"][k],
                   grad_du=r["grad_du"][k], s=sym(r["grad_du"][k]),
                   y=r["stress"][k] - r["stress_before"][k], prev_s=prev_s, prev_y=prev_y)
        counts["pairs"] += len(k)
    return blocks.pairs(paths, versions, counts,
                        empty=f"no response pairs in {', '.join(paths)} ({counts})")


def split_by_group(groups: np.ndarray, val_fraction: float, seed: int):
    """(train mask, val mask): whole groups (Gauss points / strain paths) go to one side."""
    uniq = np.unique(groups)
    if len(uniq) < 2:
        raise ValueError(f"need at least 2 Gauss points / strain paths to split by point, "
                         f"found {len(uniq)}")
    if not 0 < val_fraction < 1:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")
    perm = np.random.default_rng(seed).permutation(uniq)
    n_val = min(len(uniq) - 1, max(1, int(round(val_fraction * len(uniq)))))
    val = np.isin(groups, perm[:n_val])
    return ~val, val
