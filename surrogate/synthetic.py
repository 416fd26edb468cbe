"""A synthetic rve_solve dataset from an analytic granular-like law (tests, demos; not DEM):
committed paths and, optionally, a fan of trials around each increment (secant pairs).

Law, per increment ε = sym ∇Δu, W = skew ∇Δu, from the state σ (p = −tr σ/3, s = dev σ)::

    σ_after = σ + L(σ) : ε + N(σ) |ε| + W σ − σ W
    L(σ)    = (K − 2G/3) δ⊗δ + 2G I_sym − a G s⊗s / p²   K, G = K0, G0 (p/p0)^0.5
    N(σ)    = −β G s / p + γ K η² δ                       η = q/p

a hypoplastic-like, pressure-dependent, direction-dependent (|ε|: loading differs from
unloading) response whose "tangent" L is, like the eq. 9 DEM tangent, the stiffer
contact-like part: D_after = L(σ_after), major and minor symmetric.
"""
from __future__ import annotations

import numpy as np

from data_schema import RecordWriter

P0, K0, G0 = 1e5, 60e6, 40e6
A_ANISO, BETA, GAMMA = 0.5, 3.0, 0.3
_I = np.eye(3)
_II = np.einsum("ij,kl->ijkl", _I, _I)
_ISYM = 0.5 * (np.einsum("ik,jl->ijkl", _I, _I) + np.einsum("il,jk->ijkl", _I, _I))


def _moduli(stress):
    s = 0.5 * (stress + np.swapaxes(stress, -1, -2))
    p = -np.trace(s, axis1=-2, axis2=-1) / 3.0
    dev = s + p[..., None, None] * _I
    f = np.sqrt(np.maximum(p, 1.0) / P0)
    return s, p, dev, K0 * f, G0 * f


def tangent(stress: np.ndarray) -> np.ndarray:
    """L(σ) (n, 3, 3, 3, 3), exactly major and minor symmetric."""
    _, p, dev, k, g = _moduli(stress)
    ss = np.einsum("nij,nkl->nijkl", dev, dev) / (p ** 2)[:, None, None, None, None]
    return ((k - 2 * g / 3)[:, None, None, None, None] * _II
            + (2 * g)[:, None, None, None, None] * _ISYM
            - (A_ANISO * g)[:, None, None, None, None] * ss)


def response(stress: np.ndarray, grad_du: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(σ_after, D_after) of the law for states (n,3,3) and increments (n,3,3)."""
    s, p, dev, k, g = _moduli(stress)
    eps = 0.5 * (grad_du + np.swapaxes(grad_du, -1, -2))
    w = grad_du - eps
    norm = np.sqrt(np.einsum("nij,nij->n", eps, eps))
    eta2 = 1.5 * np.einsum("nij,nij->n", dev, dev) / p ** 2
    n_dir = -BETA * (g / p)[:, None, None] * dev + (GAMMA * k * eta2)[:, None, None] * _I
    after = (s + np.einsum("nijkl,nkl->nij", tangent(s), eps) + norm[:, None, None] * n_dir
             + w @ s - s @ w)
    after = 0.5 * (after + np.swapaxes(after, -1, -2))
    return after, tangent(after)


def strain_paths(n_paths: int, steps: int, *, strain: float = 5e-4, seed: int = 0):
    """Random, slowly turning strain paths: (n_paths, steps, 3, 3) ∇Δu, compression-biased
    (volumetric part in [-0.5, 0] of each unit direction), with spin up to ``strain``
    and a 10 % chance per step of reversing the direction (unloading)."""
    rng = np.random.default_rng(seed)
    out = np.empty((n_paths, steps, 3, 3))
    for i in range(n_paths):
        dev = rng.normal(size=(3, 3))
        for k in range(steps):
            dev = dev + 0.3 * rng.normal(size=(3, 3))
            dev_s = 0.5 * (dev + dev.T)
            dev_s -= np.trace(dev_s) / 3 * _I
            if k % 5 == 0:
                vol = rng.uniform(0.0, 0.5)
            d_new = dev_s / np.linalg.norm(dev_s) * np.sqrt(1 - vol ** 2) - vol * _I / np.sqrt(3)
            d = d_new if rng.random() > 0.1 else -d_new
            spin = rng.normal(size=(3, 3))
            spin = 0.5 * (spin - spin.T)
            spin *= rng.uniform(0, 1) * strain / np.linalg.norm(spin)
            out[i, k] = rng.uniform(0.5, 1.5) * strain * d + spin
    return out


def write_dataset(path, *, n_paths: int = 40, steps: int = 20, strain: float = 5e-4,
                  seed: int = 0, p_start: float = 1e5, fan: int = 0, fan_rel: float = 0.05,
                  linear: bool = False, run_id: str = "synthetic") -> str:
    """Write an rve_solve file: every path starts from the isotropic state −p_start and
    follows :func:`strain_paths`; one committed row per increment (path_id = path,
    gauss_point = -1). ``fan`` > 0: before each commit, ``fan`` trial rows (committed False,
    iteration 0..fan-1) from the same start state at the increment perturbed by
    ``fan_rel``·|∇Δu| in seeded random directions (a restore sampler's trial fan: the
    secant pairs surrogate.data reads). ``linear``: the law without its N term and spin,
    with the tangent of the start state in every row (eq. 9 is then the exact secant)."""
    g = strain_paths(n_paths, steps, strain=strain, seed=seed)
    if linear:
        g = 0.5 * (g + np.swapaxes(g, 2, 3))
    rng = np.random.default_rng([seed, 99])
    stress = np.repeat(-p_start * _I[None], n_paths, axis=0)
    tang = tangent(stress)

    def answer(start, d_start, grad):
        if linear:
            eps = 0.5 * (grad + np.swapaxes(grad, 1, 2))
            return start + np.einsum("nijkl,nkl->nij", d_start, eps), d_start
        return response(start, grad)

    with RecordWriter(path, "rve_solve", mode="w", diagnostics=("tangent_before",),
                      attrs={"run_id": run_id, "source": "surrogate.synthetic",
                             "seed": seed}) as w:
        def rows(grad, after, d_after, iteration, committed):
            return dict(run_id=run_id, path_id=np.arange(n_paths), step=k,
                        iteration=iteration, gauss_point=-1, gauss_xyz=np.full(3, np.nan),
                        rve_id="analytic", grad_du=grad, stress_before=stress, stress=after,
                        tangent=d_after, tangent_before=tang, dem_steps=0, seconds=0.0,
                        worker=0, committed=committed, used_predictor=False)

        for k in range(steps):
            for i in range(fan):
                z = rng.normal(size=(n_paths, 3, 3))
                z *= (fan_rel * np.linalg.norm(g[:, k], axis=(1, 2))
                      / np.linalg.norm(z, axis=(1, 2)))[:, None, None]
                if linear:
                    z = 0.5 * (z + np.swapaxes(z, 1, 2))
                trial = g[:, k] + z
                w.append(rows(trial, *answer(stress, tang, trial), i, False))
            after, tang_after = answer(stress, tang, g[:, k])
            w.append(rows(g[:, k], after, tang_after, fan, True))
            stress, tang = after, tang_after
    return str(path)
