"""A rough material map on analytic materials through the constitutive interface, and the
per-point secant the warm start is measured against (coupled.fem.secant).

A DEM RVE answers a rough map ∇Δu → σ (contact events) with an elastic tangent that is far
too stiff along the loading path. ``NoisyStiff`` reproduces both on linear elasticity: a
seeded, repeatable noise of the stress (the same ∇Δu gives the same answer, as a restored
RVE does) and a tangent `stiff` times the true one. (The noise-aware acceptance and the
secant Newton matrix were measured and retired: tests/test_scene.py checks the refusal.)
"""
from __future__ import annotations

import hashlib

import numpy as np
import pytest

from coupled.constitutive import Material, Response
from coupled.fem import (Increment, LinearElastic, NotConverged, Solver, SolverOptions,
                         cube_mesh, platen_bc)
from coupled.fem.secant import soften_along

P0 = 1e5


class NoisyStiff(Material):
    """Linear elastic (E, ν) plus noise of standard deviation ``noise``·p0 per stress
    component, a deterministic function of ∇Δu; the tangent's shear part is ``stiff`` × the
    true one (as eq. 9 against a yielding packing)."""

    def __init__(self, n, noise=3e-3, stiff=4.0, seed=7):
        self.inner = LinearElastic(1e8, 0.25, n, initial_stress=-P0 * np.eye(3))
        self.noise, self.stiff, self.seed = noise, stiff, seed
        eye = np.eye(3)
        sym = 0.5 * (np.einsum("ik,jl->ijkl", eye, eye) + np.einsum("il,jk->ijkl", eye, eye))
        dev = sym - np.einsum("ij,kl->ijkl", eye, eye) / 3.0
        self._extra = (stiff - 1.0) * 2.0 * self.inner.mu * dev
        self._stress, self._tangent = self.inner.stress, self._stiff(self.inner.tangent)

    def _stiff(self, tangent):
        return tangent + self._extra

    def trial(self, grad_du):
        r = self.inner.trial(grad_du)
        h = hashlib.sha256(np.ascontiguousarray(grad_du).tobytes()).digest()
        rng = np.random.default_rng([self.seed, int.from_bytes(h[:8], "little")])
        e = rng.standard_normal(r.stress.shape)
        e = 0.5 * (e + np.swapaxes(e, 1, 2))
        return Response(r.stress + self.noise * P0 * e, self._stiff(r.tangent))

    def commit(self):
        self.inner.commit()
        self._stress, self._tangent = self.inner.stress, self._stiff(self.inner.tangent)


def _solver(**opt):
    spec = cube_mesh(size=(0.05, 0.05, 0.1), elements=(1, 1, 2))
    mat = NoisyStiff(spec.n_elements * 8)
    o = SolverOptions(**{'rtol_force': 2e-3, 'max_iter': 12, 'max_cuts': 1, 'anderson': 0,
                         'predictor': 'tangent', **opt})
    return Solver(spec, mat, platen_bc(spec), o, pressure=P0), spec


def _load(solver, spec, steps=4):
    incs = [Increment(-0.002 * spec.height, P0)] * steps
    return list(solver.run_loading(incs))


def test_plain_newton_stalls_on_the_noise():
    """rtol below the noise floor: plain Newton cannot converge, cutting does not help."""
    s, spec = _solver()
    with pytest.raises(NotConverged):
        _load(s, spec)


def test_secant_softening_is_positive_definite_and_meets_the_secant():
    rng = np.random.default_rng(3)
    n = 5
    A = rng.standard_normal((n, 9, 9))
    D = np.einsum("nij,nkj->nik", A, A) + 9 * np.eye(9)          # SPD on 3x3 tensors
    D = D.reshape(n, 3, 3, 3, 3)
    s = rng.standard_normal((n, 3, 3))
    s = 0.5 * (s + np.swapaxes(s, 1, 2))
    sDs = np.einsum("nij,nijkl,nkl->n", s, D, s)
    y = 0.3 * np.einsum("nijkl,nkl->nij", D, s)                   # 30 % of the tangent's stiffness
    y[0] *= -1.0                                                  # softening after a peak
    Dn = soften_along(D, s, y, floor=0.2)
    got = np.einsum("nij,nijkl,nkl->n", s, Dn, s) / sDs
    np.testing.assert_allclose(got[1:], 0.3, rtol=1e-10)
    assert got[0] == pytest.approx(1.0)                           # softening: D untouched
    assert (np.linalg.eigvalsh(Dn.reshape(n, 9, 9)) > 0).all()
