"""A refinement sequence's observed order and its extrapolated limit (Richardson), with the
uncertainty the members' scatter gives it.

A quantity q measured at discretization sizes h₁ > h₂ > … (a tolerance, a load step, 1 / a
DEM rate), each level the mean of a few perturbed members with standard error s_i, is taken
to follow q(h) = q* + C·h^p. Where the sequence is **monotone** beyond its noise (every
level-to-level change of one sign, and the finest changes larger than their own noise)
p and q* are fitted (weighted least squares, p on a grid in [P_MIN, P_MAX]; q* and C are
linear given p), and the limit's uncertainty is the spread of q* over member resamplings of
the levels (a parametric bootstrap with the levels' standard errors). Where the finest
levels agree within their noise the sequence has **settled**: the limit is their weighted
mean. A monotone sequence whose finest two levels agree within their noise while the fit
goes on is **flattening**: a floor or a slower approach, which the data cannot tell apart,
so the limit's uncertainty reaches the finest level. Otherwise it is **not monotone**: no order is claimed, the limit is the finest level
with an uncertainty that covers its distance to the next one (said so in ``note``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

P_MIN, P_MAX = 0.25, 4.0
"""The orders a fit may find (a tolerance's error is first order; a rate's maybe less)."""
NOISE_Z = 2.0
"""A level-to-level change below NOISE_Z combined standard errors is noise."""
RESAMPLES = 400


@dataclass(frozen=True)
class Limit:
    """The extrapolated limit of one quantity's refinement sequence."""

    value: float            # q*
    uncertainty: float      # one standard deviation of q*
    order: float | None     # p (None: not fitted)
    kind: str               # "monotone" | "settled" | "not monotone" | "one level"
    note: str = ""

    def distance(self, q: float, se: float = 0.0) -> tuple[float, float]:
        """|q − q*| and its standard deviation (a level's mean with standard error se)."""
        return abs(q - self.value), float(np.hypot(se, self.uncertainty))


_GRID = np.linspace(P_MIN, P_MAX, 376)


def fit_order(h, q, w=None) -> tuple[float, float, float, float]:
    """(q*, C, p, weighted residual) of q = q* + C h^p, p on a grid (weights w = 1/s²); q
    may be (..., n) samples, fitted each on its own (arrays out)."""
    h, q = np.asarray(h, float), np.asarray(q, float)
    w = np.ones(q.shape[-1]) if w is None else np.asarray(w, float)
    x = h[None, :] ** _GRID[:, None]                       # (P, n)
    Sw, Sx, Sxx = w.sum(), x @ w, (x * x) @ w              # per p
    Sy = q @ w                                             # (...,)
    Sxy = (q * w) @ x.T                                    # (..., P)
    det = Sw * Sxx - Sx ** 2
    C = (Sw * Sxy - Sx * Sy[..., None]) / np.where(det > 0, det, np.inf)
    a = (Sy[..., None] - C * Sx) / Sw
    r = np.einsum("...pn,n->...p", (a[..., None] + C[..., None] * x - q[..., None, :]) ** 2, w)
    k = np.argmin(r, axis=-1)
    take = lambda m: np.take_along_axis(m, k[..., None], -1)[..., 0]   # noqa: E731
    if q.ndim == 1:
        return float(a[k]), float(C[k]), float(_GRID[k]), float(r[k])
    return take(a), take(C), _GRID[k], take(r)


def _weights(se, q) -> np.ndarray:
    se = np.asarray(se, float)
    floor = 1e-9 * max(1.0, float(np.max(np.abs(q))))
    return 1.0 / np.maximum(se, floor) ** 2


def limit(h, q, se=None, seed: int = 0) -> Limit:
    """The limit of the sequence q(h) (any order of levels; se: the levels' standard errors,
    0 when unknown)."""
    h, q = np.asarray(h, float), np.asarray(q, float)
    se = np.zeros_like(q) if se is None else np.asarray(se, float)
    order = np.argsort(-h)               # coarse to fine
    h, q, se = h[order], q[order], se[order]
    if len(q) == 1:
        return Limit(float(q[0]), float(se[0]), None, "one level", "a single level: no limit")
    dq = np.diff(q)
    beyond = np.abs(dq) > NOISE_Z * np.hypot(se[1:], se[:-1])
    signs = np.sign(dq[beyond])
    if not beyond.any():
        # no change beyond the noise anywhere: settled; the levels' weighted mean
        w = _weights(se, q)
        v = float(np.sum(w * q) / np.sum(w))
        u = float(max(1.0 / np.sqrt(np.sum(w)) if se.any() else 0.0,
                      np.std(q, ddof=1) / np.sqrt(len(q))))
        return Limit(v, u, None, "settled",
                     f"no level-to-level change beyond {NOISE_Z:g} standard errors")
    if len(q) < 3 or not np.all(signs == signs[0]):
        # two levels, or changes of both signs: no order; the finest level, its distance to
        # the next one as the uncertainty
        return Limit(float(q[-1]), float(max(abs(dq[-1]), se[-1])), None, "not monotone",
                     "the level-to-level changes are of both signs beyond their noise"
                     if len(q) >= 3 else "two levels: no order")
    w = _weights(se, q)
    v, C, p, _ = fit_order(h, q, w)
    u = 0.0
    if se.any():
        # the levels redrawn within their standard errors and refitted (order included): a
        # noisy sequence's order, and so its limit, is only loosely known
        rng = np.random.default_rng(seed)
        boot = fit_order(h, q + rng.standard_normal((RESAMPLES, len(q))) * se, w)[0]
        lo, hi = np.percentile(boot, [15.87, 84.13])
        u = float(0.5 * (hi - lo))
    edge = p <= P_MIN + 1e-9 or p >= P_MAX - 1e-9
    if len(q) == 3 or edge:   # three points fix p exactly: nothing checks the model
        u = float(max(u, abs(v - q[-1]) * (0.5 if edge else 0.25)))
    settled = abs(q[-1] - v) <= NOISE_Z * max(se[-1], u)
    note = ("order at the edge of [{:g}, {:g}]".format(P_MIN, P_MAX) if edge else "")
    if not settled and not beyond[-1]:
        # the finest two agree within their noise while the fit through the coarser levels
        # goes on: a floor (the DEM's own noise) or a slower approach than the fit's; the
        # data cannot tell, so the uncertainty reaches the finest level
        return Limit(v, float(max(u, abs(q[-1] - v))), p, "flattening",
                     "the finest two levels agree within their noise, the fit through the "
                     "coarser ones goes on: the uncertainty reaches the finest level")
    return Limit(v, u, p, "settled" if settled else "monotone",
                 note or ("the finest level is within its noise of the limit" if settled else ""))
