"""Anderson acceleration of the Newton steps (Walker & Ni 2011), with the noise guard of the
noise-aware convergence (coupled.fem.convergence)."""
from __future__ import annotations

import numpy as np


def anderson(xs: list, fs: list, x: np.ndarray, f: np.ndarray, depth: int,
            noise: float = 0.0) -> np.ndarray:
    """Anderson-accelerated step (type II, mixing 1) from the iterate x and its Newton step f.

    With ΔX, ΔF the differences of the last ``depth`` iterates and steps, γ minimizes
    ||f − ΔF γ|| and the step becomes f − (ΔX + ΔF) γ (Walker & Ni 2011).
    ``noise`` (η = σ̂ / rf, the material's noise relative to the current residual): columns of
    ΔF within η·||f|| are noise and dropped, and γ is Tikhonov-regularized with
    λ = η² · mean ||ΔF_j||², so that secants dominated by noise are not trusted.
    """
    xs.append(x.copy())
    fs.append(f.copy())
    del xs[:-depth - 1], fs[:-depth - 1]
    if len(fs) < 2:
        return f
    dF = np.diff(np.array(fs), axis=0).T
    dX = np.diff(np.array(xs), axis=0).T
    if noise > 0:
        keep = np.linalg.norm(dF, axis=0) > noise * np.linalg.norm(f)
        if not keep.any():
            return f
        dF, dX = dF[:, keep], dX[:, keep]
        lam = noise ** 2 * float(np.mean(np.sum(dF ** 2, axis=0)))
        gamma = np.linalg.solve(dF.T @ dF + lam * np.eye(dF.shape[1]), dF.T @ f)
    else:
        gamma, *_ = np.linalg.lstsq(dF, f, rcond=None)
    return f - (dX + dF) @ gamma

