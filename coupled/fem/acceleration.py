"""Anderson acceleration of the Newton steps (Walker & Ni 2011)."""
from __future__ import annotations

import numpy as np


def anderson(xs: list, fs: list, x: np.ndarray, f: np.ndarray, depth: int) -> np.ndarray:
    """Anderson-accelerated step (type II, mixing 1) from the iterate x and its Newton step f.

    With ΔX, ΔF the differences of the last ``depth`` iterates and steps, γ minimizes
    ||f − ΔF γ|| and the step becomes f − (ΔX + ΔF) γ (Walker & Ni 2011). ``xs``, ``fs``:
    the attempt's history, appended to here.
    """
    xs.append(x.copy())
    fs.append(f.copy())
    del xs[:-depth - 1], fs[:-depth - 1]
    if len(fs) < 2:
        return f
    dF = np.diff(np.array(fs), axis=0).T
    dX = np.diff(np.array(xs), axis=0).T
    gamma, *_ = np.linalg.lstsq(dF, f, rcond=None)
    return f - (dX + dF) @ gamma
