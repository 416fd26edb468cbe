"""Newton options added for DEM materials: Anderson acceleration, the extrapolated predictor,
and the exact re-solve hook (``verify``) through which only exact responses commit."""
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


class Approximate(LinearElastic):
    """Trials 10 % too soft (a predictor) until verify() answers with the exact material;
    from then on, until the commit, trials are exact (the protocol of a warm start)."""

    def __init__(self, n, **kw):
        super().__init__(60e6, 0.3, n, **kw)
        self.verified, self.exact_mode = 0, False

    def trial(self, grad_du):
        r = super().trial(grad_du)
        if self.exact_mode:
            return r
        return Response(self.stress + 0.9 * (r.stress - self.stress), 0.9 * r.tangent)

    def verify(self, grad_du):
        if self.exact_mode:
            return None
        self.verified += 1
        self.exact_mode = True
        return self.trial(grad_du)

    def commit(self):
        assert self.exact_mode, "an unverified (approximate) state must never commit"
        super().commit()
        self.exact_mode = False


def test_only_verified_responses_commit():
    spec = cube_mesh(elements=(2, 2, 2))
    n = spec.n_elements * 8
    ref = Solver(spec, LinearElastic(60e6, 0.3, n, initial_stress=-P0 * np.eye(3)),
                 platen_bc(spec), SolverOptions(rtol_force=1e-8, anderson=0, predictor="tangent"), pressure=P0)
    rec_ref = ref.solve_step(Increment(-2e-4 * ref.height0, P0))[-1]
    m = Approximate(n, initial_stress=-P0 * np.eye(3))
    s = Solver(spec, m, platen_bc(spec), SolverOptions(rtol_force=1e-8, max_iter=80, anderson=0, predictor="tangent"),
               pressure=P0)
    rec = s.solve_step(Increment(-2e-4 * s.height0, P0))[-1]
    assert m.verified >= 1
    assert abs(rec.nominal_axial_stress - rec_ref.nominal_axial_stress) < 1e-6 * rec_ref.nominal_axial_stress
    np.testing.assert_allclose(m.stress, ref.model.stress, rtol=1e-6, atol=1e-3)
