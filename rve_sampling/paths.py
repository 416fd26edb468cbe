"""Strain paths for batch dataset generation: sequences of displacement-gradient increments.

Each path is a deterministic function of (dataset seed, path id): a monotonic CTC-, CTE- or
PBC-like path (axial increment a, lateral ones −ν a with a dilatancy-like ν drawn per path),
a random walk in ∇Δu space (symmetric part and rotation), or a CTC-like path with unloading
and reloading. Increment sizes are drawn in [increment_min, increment_max] (max |∇Δu_ij|),
the range a coupled run produces (0.05–0.3 % per step in the paper's 100 steps to 10 %).
"""
from __future__ import annotations

import numpy as np

PATH_KINDS = ("ctc", "cte", "pbc", "random_walk", "cyclic")


def strain_path(kind: str, n_increments: int, *, seed: int, path_id: int,
                increment_min: float, increment_max: float, rotation: float = 0.3) -> np.ndarray:
    """(n_increments, 3, 3) increments ∇Δu of one path (tension positive, z axial)."""
    if kind not in PATH_KINDS:
        raise ValueError(f"dataset path kind must be one of {list(PATH_KINDS)}, got {kind!r}")
    rng = np.random.default_rng([seed, path_id, PATH_KINDS.index(kind)])
    size = rng.uniform(increment_min, increment_max)
    nu = rng.uniform(0.2, 0.8)  # lateral/axial ratio: contractant to dilatant
    out = np.zeros((n_increments, 3, 3))
    if kind in ("ctc", "cte", "pbc", "cyclic"):
        a = -size if kind != "cte" else size
        base = np.diag([-nu * a, -nu * a if kind != "pbc" else 0.0, a])
        sign = np.ones(n_increments)
        if kind == "cyclic":  # load, unload a third of the way back, reload
            k1, k2 = n_increments // 2, n_increments // 2 + max(1, n_increments // 6)
            sign[k1:k2] = -1.0
            base = np.diag([0.0, 0.0, a]) + np.diag([-nu * a, -nu * a, 0.0]) * 0.5
        out[:] = base * sign[:, None, None]
    else:
        for k in range(n_increments):
            sym = rng.normal(size=(3, 3))
            sym = 0.5 * (sym + sym.T)
            skew = rng.normal(size=(3, 3))
            skew = 0.5 * (skew - skew.T) * rotation
            g = sym + skew
            out[k] = g / np.abs(g).max() * rng.uniform(increment_min, increment_max)
    return out
