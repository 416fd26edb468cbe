"""Newton options added for DEM materials: Anderson acceleration, the extrapolated predictor,
and an outside Newton matrix (the learned warm start's hook): it shapes the iterates, the
material answers every one."""
import numpy as np

from coupled.constitutive import Response
from coupled.fem import (Increment, LinearElastic, PressureDependentElastic, Solver, SolverOptions,
                         axial_loading, cube_mesh, platen_bc)

P0 = 1e5


class StiffTangent(PressureDependentElastic):
    """The exact stress with a tangent 5x too stiff, like eq. 9 for a yielding packing."""

    def trial(self, grad_du):
        r = super().trial(grad_du)
        return Response(r.stress, 5.0 * r.tangent)


def _run(model_cls, steps=3, **opt):
    spec = cube_mesh(elements=(2, 2, 3))
    m = model_cls(spec.n_elements * 8, initial_stress=-P0 * np.eye(3))
    s = Solver(spec, m, platen_bc(spec), SolverOptions(**{'rtol_force': 1e-6, 'max_iter': 60, 'anderson': 0,
                                                        'predictor': 'tangent', **opt}),
               pressure=P0)
    for _ in s.run_loading(axial_loading(s.height0, 0.006, steps, pressure=P0)):
        pass
    return s


def test_anderson_cuts_iterations_of_a_too_stiff_tangent_same_answer():
    plain = _run(StiffTangent)
    fast = _run(StiffTangent, anderson=4)
    n_plain = [r.iterations for r in plain.records]
    n_fast = [r.iterations for r in fast.records]
    print("iterations plain", n_plain, "anderson", n_fast)
    assert sum(n_fast) < 0.5 * sum(n_plain)
    a, b = plain.records[-1].nominal_axial_stress, fast.records[-1].nominal_axial_stress
    assert abs(a - b) < 1e-5 * abs(a)


def test_extrapolated_predictor_starts_closer():
    tan = _run(StiffTangent, anderson=4, steps=4)
    ext = _run(StiffTangent, anderson=4, steps=4, predictor="extrapolate")
    first_tan = [r.force_residuals[0] for r in tan.records[1:]]
    first_ext = [r.force_residuals[0] for r in ext.records[1:]]
    print("first residuals tangent", first_tan, "extrapolate", first_ext)
    assert max(first_ext) < min(first_tan)
    assert abs(tan.records[-1].nominal_axial_stress - ext.records[-1].nominal_axial_stress) < \
        1e-5 * abs(tan.records[-1].nominal_axial_stress)


class TrueMatrix:
    """A "learned" Newton matrix (coupled.fem.secant.NewtonMatrix) that knows the material:
    the tangent 5x too stiff divided by 5 -- a perfect model."""

    def __init__(self):
        self.calls = 0

    def matrix(self, stress, tangent, grad_du):
        self.calls += 1
        return tangent / 5.0, np.ones(len(tangent), bool)


class WrongMatrix:
    """A wrong model: 50x too soft wherever it is trusted (every other point)."""

    def matrix(self, stress, tangent, grad_du):
        trusted = np.arange(len(tangent)) % 2 == 0
        return tangent / 50.0, trusted


def _run_with(newton_matrix, steps=3, **opt):
    spec = cube_mesh(elements=(2, 2, 3))
    m = StiffTangent(spec.n_elements * 8, initial_stress=-P0 * np.eye(3))
    s = Solver(spec, m, platen_bc(spec), SolverOptions(**{"rtol_force": 1e-6, "max_iter": 80,
                                                          "anderson": 4, **opt}),
               pressure=P0, newton_matrix=newton_matrix)
    for _ in s.run_loading(axial_loading(s.height0, 0.006, steps, pressure=P0)):
        pass
    return s


def test_a_good_newton_matrix_cuts_iterations_same_answer():
    eq9 = _run_with(None)
    good = TrueMatrix()
    learned = _run_with(good)
    n_eq9 = sum(r.iterations for r in eq9.records)
    n_learned = sum(r.iterations for r in learned.records)
    print("iterations eq. 9", n_eq9, "learned", n_learned)
    assert good.calls > 0 and n_learned < n_eq9
    a, b = eq9.records[-1].nominal_axial_stress, learned.records[-1].nominal_axial_stress
    assert abs(a - b) < 1e-5 * abs(a)
    assert sum(n for _, n, _ in learned.matrix_history) > 0


def test_a_wrong_newton_matrix_costs_iterations_never_the_answer():
    """A matrix that made the residual rise is dropped for the attempt; the run converges to
    the same state as with eq. 9 (every iterate is the material's own answer)."""
    eq9 = _run_with(None)
    wrong = _run_with(WrongMatrix())
    a, b = eq9.records[-1].nominal_axial_stress, wrong.records[-1].nominal_axial_stress
    assert abs(a - b) < 1e-5 * abs(a)
    # the same equilibrium state at every Gauss point, within the tolerance
    np.testing.assert_allclose(wrong.model.stress, eq9.model.stress, rtol=0, atol=1e-4 * P0)
    assert wrong.softened_dropped > 0
    hist = wrong.matrix_history
    assert sum(b for _, _, b in hist) > 0 and sum(a for _, a, _ in hist) > 0
