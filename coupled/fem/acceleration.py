"""The Newton correction of an iterate (mixed into :class:`~coupled.fem.newton.Solver`):
K δ = R on the free DOFs, Anderson-mixed (Walker & Ni 2011; depth ``solver.anderson``) and
bounded (``solver.iterate_bound``: a trust region on the iterate's size)."""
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


class Corrections:
    """The solver's Newton corrections (whose attributes these methods use)."""

    def _correction(self, K, res, du: np.ndarray, history: tuple, H: np.ndarray, dw: float,
                    bound: float | None):
        """δ (free DOFs) for the iterate ``du`` with residual ``res`` and Newton matrix K,
        and iterate_bound's trust radius for the next round (None: not set yet)."""
        o, free = self.opt, self.asm.free_dofs
        delta = self._solve(K, res.R[free])
        if o.anderson > 0:
            delta = anderson(*history, du[free], delta, o.anderson)
        if o.iterate_bound:
            if bound is None:   # the step's own size: its first iterate, or the platen's
                bound = o.iterate_bound * max(float(np.abs(H).max()), abs(dw) / self.height0)
            delta, bound = self._bounded(H, delta, bound)
        return delta, bound

    def _bounded(self, H: np.ndarray, delta: np.ndarray, bound: float):
        """The correction ``delta`` (free DOFs) scaled so that no component of the next
        iterate's ∇Δu exceeds ``bound`` in magnitude (never below the current iterate's own
        largest: a bound only stops growth), and the bound for the next round: doubled when
        it acted (the trust radius grows, as SNES's newtontr after an accepted step)."""
        full = np.zeros(self.asm.n_dofs)
        full[self.asm.free_dofs] = delta
        dH = self.asm.gradient(self.geom, full.reshape(-1, 3)).ravel()
        h = H.ravel()
        cap = max(bound, float(np.abs(h).max()))
        grow = dH != 0
        if not grow.any() or float(np.abs(h + dH).max()) <= cap:
            return delta, bound
        # the largest α in (0, 1] with |h + α dH| <= cap componentwise
        s = np.sign(dH[grow])
        alpha = float(np.min((cap - s * h[grow]) / np.abs(dH[grow])))
        self.bounded_corrections += 1
        return max(0.0, min(1.0, alpha)) * delta, 2.0 * bound
