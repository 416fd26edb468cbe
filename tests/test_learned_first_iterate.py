"""A learned first iterate (issue 23; coupled.fem.predictor): the step solved with a learned
response as the material before any DEM round. On an analytic softening material whose
response the model knows exactly it starts closer than extrapolation (lower first residual,
shorter distance to the committed increment); a wrong model is switched off after
LEARNED_STRIKES steps and the run ends at the same equilibrium."""
from __future__ import annotations

import numpy as np

from coupled.fem.predictor import LEARNED_STRIKES
from test_fem_softening import Softening, _load, _solver


class ExactResponse:
    """The Softening material's own secant from its committed state: Δσ = f(H) C : sym H,
    trusted everywhere (a model that learned the law perfectly)."""

    kind, path = "response", "exact (test)"

    def __init__(self, material: Softening):
        self.m = material

    def matrix(self, stress, tangent, grad_du):
        e = 0.5 * (grad_du + np.swapaxes(grad_du, 1, 2))
        d = e - np.trace(e, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3
        g = self.m.gamma + np.sqrt(2 / 3 * np.einsum("nij,nij->n", d, d))
        f = 1 / (1 + 0.5 * (self.m.gamma + g) / self.m.gamma_r)
        return f[:, None, None, None, None] * tangent, np.ones(len(f), bool)


class TooSoft:
    """A deliberately wrong response: 5 % of eq. 9 everywhere, trusted everywhere."""

    kind, path = "response", "too soft (test)"

    def matrix(self, stress, tangent, grad_du):
        return 0.05 * tangent, np.ones(len(tangent), bool)


def _run(model=None):
    mat = Softening(16)
    s = _solver(mat)
    s.first_iterate_model = ExactResponse(mat) if model == "exact" else model
    return s, _load(s)


def test_an_exact_model_starts_closer_than_extrapolation():
    _, plain = _run()
    s, learned = _run("exact")
    assert len(learned) == len(plain) and all(r.fraction == 1 for r in learned)
    rf_plain = [r.force_residuals[0] for r in plain]
    rf_learned = [r.force_residuals[0] for r in learned]
    # the step's own equilibrium up to the updated geometry the model does not see: every
    # step commits at its first iterate (measured rf 1.4e-4 to 6.4e-4 against rtol 1e-3;
    # extrapolation's 4e-5 to 5.3e-3, 2-3 rounds in 6 of 8 steps)
    assert all(r.iterations == 1 for r in learned)
    assert sum(rf_learned) < 0.3 * sum(rf_plain), (rf_learned, rf_plain)
    assert sum(r.iterations for r in plain) > len(plain) + 4
    assert all(r.first_distance == 0 < r.nonml_distance and r.learned_trusted == 1.0
               for r in learned)
    assert s.learned_on
    # the non-ML distance is the plain run's own first distance (same path, same iterate)
    assert np.isclose(learned[1].nonml_distance, plain[1].first_distance, rtol=0.2)
    a, b = learned[-1].nominal_axial_stress, plain[-1].nominal_axial_stress
    assert abs(a - b) < 5e-3 * abs(b)


def test_a_wrong_model_is_switched_off_and_the_run_ends_at_the_same_equilibrium():
    _, plain = _run()
    s, wrong = _run(TooSoft())
    used = [r for r in wrong if r.nonml_distance is not None]
    assert len(used) == LEARNED_STRIKES and not s.learned_on
    assert all(r.first_distance > r.nonml_distance for r in used)
    assert all(r.force_residuals[-1] <= s.opt.rtol_force for r in wrong)
    a, b = wrong[-1].nominal_axial_stress, plain[-1].nominal_axial_stress
    assert abs(a - b) < 5e-3 * abs(b)
