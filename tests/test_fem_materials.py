"""Analytic materials: exact tangents, objectivity, trial/commit semantics, invariants."""
import numpy as np
import pytest

from coupled.constitutive import Constitutive
from coupled.fem import (LinearElastic, PressureDependentElastic, deviatoric_strain,
                         deviatoric_stress, mean_stress, volumetric_strain)

RNG = np.random.default_rng(0)
S0 = -1e5 * np.eye(3) + 1.5e4 * (lambda a: a + a.T)(RNG.normal(size=(3, 3)))


def materials(n):
    return [LinearElastic(1e8, 0.3, n, S0), PressureDependentElastic(n, initial_stress=S0),
            LinearElastic(1e8, 0.3, n, S0, objective=False),
            PressureDependentElastic(n, initial_stress=S0, objective=False)]


@pytest.mark.parametrize("k", range(4))
def test_tangent_is_derivative_of_trial(k):
    n = 6
    mat = materials(n)[k]
    assert isinstance(mat, Constitutive)
    H = 5e-3 * RNG.normal(size=(n, 3, 3))
    D = mat.trial(H).tangent
    h = 2e-6
    fd = np.empty_like(D)
    for a in range(3):
        for b in range(3):
            dH = np.zeros((n, 3, 3))
            dH[:, a, b] = h
            fd[..., a, b] = (mat.trial(H + dH).stress - mat.trial(H - dH).stress) / (2 * h)
    assert np.abs(fd - D).max() < 1e-7 * np.abs(D).max()


@pytest.mark.parametrize("k", [0, 1])
def test_pure_rotation_rotates_stress(k):
    n = 3
    mat = materials(n)[k]
    th = 0.7
    R = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
    s = mat.trial(np.broadcast_to(R - np.eye(3), (n, 3, 3))).stress
    np.testing.assert_allclose(s, np.broadcast_to(R @ S0 @ R.T, (n, 3, 3)), atol=1e-9 * 1e5)
    # the small-strain variant is not objective (so the test above can fail)
    s_ss = materials(n)[k + 2].trial(np.broadcast_to(R - np.eye(3), (n, 3, 3))).stress
    assert np.abs(s_ss - R @ S0 @ R.T).max() > 1e2


def test_trial_always_from_committed_state():
    mat = PressureDependentElastic(2, initial_stress=-1e5 * np.eye(3))
    H1 = np.broadcast_to(np.diag([0, 0, -1e-3]), (2, 3, 3))
    s1 = mat.trial(H1).stress.copy()
    mat.trial(5 * H1)
    np.testing.assert_array_equal(mat.trial(H1).stress, s1)    # no accumulation
    np.testing.assert_array_equal(mat.stress, -1e5 * np.broadcast_to(np.eye(3), (2, 3, 3)))
    mat.commit()
    np.testing.assert_array_equal(mat.stress, s1)
    s2 = mat.trial(H1).stress
    assert s2[0, 2, 2] < s1[0, 2, 2]   # from the new committed state, more compression
    with pytest.raises(ValueError):
        mat.trial(np.zeros((3, 3, 3)))


def test_pressure_dependence():
    """Stiffness grows with pressure: the same increment gives a larger stress change."""
    H = np.broadcast_to(np.diag([0, 0, -1e-4]), (1, 3, 3))
    d = []
    for p in (5e4, 2e5):
        m = PressureDependentElastic(1, initial_stress=-p * np.eye(3))
        d.append(m.trial(H).stress[0, 2, 2] + p)
    assert d[1] < d[0] < 0 and abs(d[1] / d[0]) > 3


def test_invariants_eq7_eq8():
    eps = np.diag([0.0, 0.0, -0.01])
    assert volumetric_strain(eps) == pytest.approx(0.01)
    assert deviatoric_strain(eps) == pytest.approx(2 / 3 * 0.01)
    sig = np.diag([-1e5, -1e5, -3e5])
    assert mean_stress(sig) == pytest.approx(5e5 / 3)
    assert deviatoric_stress(sig) == pytest.approx(2e5)
