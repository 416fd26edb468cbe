"""The RVE's boundary condition (Fig. 1): a displacement-gradient increment ∇Δu as ns DEM
steps of one constant cell velocity gradient L. Plain numpy; nothing here knows YADE."""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg


def check_increment(grad_du) -> np.ndarray:
    """∇Δu as a 3×3 float array; refused (naming why) unless finite and det(I + ∇Δu) > 0."""
    g = np.asarray(grad_du, dtype=float)
    if g.shape != (3, 3):
        raise ValueError(f"grad_du must be a 3×3 displacement-gradient increment, got shape {g.shape}")
    if not np.all(np.isfinite(g)):
        raise ValueError(f"grad_du must be finite, got {g.tolist()}")
    if np.linalg.det(np.eye(3) + g) <= 0:
        raise ValueError("grad_du inverts the cell: det(I + grad_du) <= 0")
    return g


def steps_for_increment(grad_du: np.ndarray, steps_per_strain: float, min_steps: int) -> int:
    """ns = max(n_min, ⌈steps_per_strain · max|∇Δu|⌉), the authors' rule (simDEM.shear3D)."""
    return max(int(min_steps), int(math.ceil(steps_per_strain * float(np.max(np.abs(grad_du))))))


def solve_steps(grad_du: np.ndarray, steps_per_strain: float, min_steps: int) -> int:
    """The DEM steps one straight solve of ∇Δu costs (:meth:`coupled.dem.rve.RVE.
    apply_increment`): ns, and the one step that completes the cell."""
    return steps_for_increment(grad_du, steps_per_strain, min_steps) + 1


def matrix_root_increment(g: np.ndarray, n: int) -> np.ndarray:
    """A with (I + A)^n = I + g: exp(log(I + g)/n) − I by series for the small increments of a
    load step (scipy's fractional_matrix_power costs ~2 ms; this ~20 µs), scipy otherwise."""
    norm = np.abs(g).sum(axis=1).max()
    if norm >= 0.3:
        return scipy.linalg.fractional_matrix_power(np.eye(3) + g, 1.0 / n).real - np.eye(3)
    log, term, k = np.zeros((3, 3)), np.eye(3), 1
    while True:  # log(I + g) = Σ (−1)^{k+1} g^k / k
        term = term @ g
        add = term / k if k % 2 else -term / k
        log += add
        if np.abs(add).max() < 1e-19 or k > 60:
            break
        k += 1
    a = log / n
    out, term, k = np.zeros((3, 3)), np.eye(3), 1
    while True:  # exp(a) − I = Σ a^k / k!
        term = term @ a / k
        out += term
        if np.abs(term).max() < 1e-19 or k > 30:
            break
        k += 1
    return out
