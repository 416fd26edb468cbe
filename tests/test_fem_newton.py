"""Newton–Raphson, boundary conditions and failure handling."""
import numpy as np
import pytest

from coupled.fem import (ElementInversion, FEMError, Increment, LinearElastic, NonFiniteResponse,
                         NotConverged, PressureDependentElastic, Solver, SolverOptions,
                         axial_loading, cube_mesh, cylinder_mesh, perturb_interior, platen_bc,
                         project_to_nodes)

P0 = 1e5
# plain Newton with the exact tangent to a tight tolerance: what analytic verification wants
# (SolverOptions' defaults are the scene's, for a noisy DEM material)
ANALYTIC = dict(rtol_force=1e-3, max_iter=15, max_cuts=5, anderson=0, predictor="tangent")


def _solver(spec, mat=None, bc=None, **opt):
    mat = mat or PressureDependentElastic(spec.n_elements * 8, initial_stress=-P0 * np.eye(3))
    return Solver(spec, mat, bc or platen_bc(spec), SolverOptions(**{**ANALYTIC, **opt}),
                  pressure=P0)


def test_newton_quadratic_convergence():
    """Small-strain Newton with the exact tangent: r_{k+1} ≈ C r_k² (rough top, CTC-like)."""
    s = _solver(cube_mesh(elements=(2, 2, 3)), updated_geometry=False, rtol_force=1e-12,
                max_iter=20)
    rec = s.solve_step(Increment(-0.01 * s.height0, 1.3e5))[0]
    r = np.array(rec.force_residuals)
    C = r[1:] / r[:-1] ** 2
    print("relative force residuals", r)
    print("r_{k+1}/r_k^2", C)
    assert rec.cuts == 0 and r[-1] < 1e-12
    big = r[:-1] > 1e-9            # before round-off takes over
    assert big.sum() >= 4
    c = C[big]
    assert c.max() < 1.0 and c.max() / c.min() < 5     # bounded C: quadratic
    assert r[-2] < 1e-9 and r[-3] > 1e-7                # one step from 1e-6-ish to ~1e-11


def test_updated_geometry_converges_and_tracks_small_strain():
    spec = cube_mesh(elements=(2, 2, 3))
    res = {}
    for upd in (False, True):
        s = _solver(spec, updated_geometry=upd, rtol_force=1e-10, max_iter=40)
        for _ in s.run_loading(axial_loading(s.height0, 0.002, 2, pressure=P0)):
            pass
        res[upd] = s.records[-1]
        print(upd, [len(r.force_residuals) for r in s.records], s.records[-1].force_residuals)
    a, b = res[False].nominal_axial_stress, res[True].nominal_axial_stress
    assert abs(a - b) / abs(a) < 2e-2     # geometric effects at 0.2 % strain are small
    assert abs(res[True].axial_strain - 0.002) < 1e-15


def test_step_cutting_rescues_large_increment():
    spec = cube_mesh(elements=(2, 2, 3))
    big = Increment(-0.04 * spec.height, 1e5)
    strict = dict(updated_geometry=False, rtol_force=1e-9, max_iter=6)
    s0 = _solver(spec, max_cuts=0, **strict)
    with pytest.raises(NotConverged):
        s0.solve_step(big)
    assert s0.records == [] and np.all(s0.u == 0)
    s = _solver(spec, max_cuts=6, **strict)
    recs = s.solve_step(big)
    print("sub-step fractions", [r.fraction for r in recs], "cuts", recs[-1].cuts)
    assert recs[-1].cuts >= 1 and len(recs) >= 2
    assert sum(r.fraction for r in recs) == pytest.approx(1.0)
    assert s.top_uz == pytest.approx(big.top_uz)
    # each converged sub-step was committed: replaying the same sub-steps gives the same state
    ref = _solver(spec, **strict)
    for r in recs:
        ref.solve_step(Increment(r.fraction * big.top_uz, r.pressure))
    np.testing.assert_allclose(ref.u, s.u, rtol=0, atol=1e-12 * spec.height)
    np.testing.assert_allclose(ref.stress, s.stress, rtol=1e-10)
    assert [r.cuts for r in recs] == sorted(r.cuts for r in recs)


def test_keep_cut_starts_later_steps_at_the_cut_size_and_survives_a_checkpoint():
    """solver.keep_cut: the load step after a cut starts at the sub-step size the cut reached
    (no failed attempt at the whole step); without it the whole step is tried first (here
    it converges whole, from the extrapolated first iterate). The kept size is part of the
    committed state: a solver continued from a checkpoint of it goes on exactly as the
    uninterrupted one."""
    spec = cube_mesh(elements=(2, 2, 3))
    big = Increment(-0.04 * spec.height, 1e5)
    strict = dict(updated_geometry=False, rtol_force=1e-9, max_iter=6, max_cuts=6)
    runs = {}
    for keep in (False, True):
        s = _solver(spec, keep_cut=keep, **strict)
        first = s.solve_step(big)
        second = s.solve_step(big)
        runs[keep] = (s, first, second)
        print("keep_cut", keep, [r.fraction for r in first], [r.fraction for r in second],
              "cuts", [r.cuts for r in second], "failed rounds", [r.failed_rounds for r in second])
    s, first, second = runs[True]
    assert first[-1].cuts >= 1 and s.kept_fraction == pytest.approx(min(r.fraction for r in first))
    assert [r.cuts for r in second] == [0] * len(second)
    assert second[0].fraction == pytest.approx(s.kept_fraction)
    assert sum(r.failed_rounds for r in second) == 0
    _, _, plain = runs[False]
    assert plain[0].fraction == 1.0 or plain[0].cuts >= 1
    assert runs[False][0].kept_fraction == 1.0
    # the kept size goes through the checkpoint: a resumed solver's next step is the same
    mat = PressureDependentElastic(spec.n_elements * 8, initial_stress=-P0 * np.eye(3))
    mat._stress, mat._tangent = s.model._stress.copy(), s.model._tangent.copy()
    resumed = _solver(spec, mat, keep_cut=True, **strict)
    resumed.load_state({k: np.asarray(v) for k, v in s.state().items()})
    assert resumed.kept_fraction == s.kept_fraction < 1
    a, b = s.solve_step(big), resumed.solve_step(big)
    assert [r.fraction for r in a] == [r.fraction for r in b]
    np.testing.assert_array_equal(resumed.u, s.u)


def test_substeps_commit_equal_parts_and_end_where_the_step_ends():
    """solver.substeps = 3: each load step in three committed thirds, the last one completes
    it; the state equals three steps of a third each (the same commits), and on a pressure
    step the confining pressure is ramped linearly over them."""
    spec = cube_mesh(elements=(2, 2, 3))
    strict = dict(updated_geometry=True, rtol_force=1e-10, max_iter=30)
    inc = Increment(-0.004 * spec.height, 1.2e5)
    s = _solver(spec, substeps=3, **strict)
    recs = s.solve_step(inc)
    assert [r.fraction for r in recs] == pytest.approx([1 / 3] * 3)
    assert [r.substep for r in recs] == [0, 1, 2] and [r.cuts for r in recs] == [0, 0, 0]
    assert [r.completes_step for r in recs] == [False, False, True] and s.step_count == 1
    assert [r.pressure for r in recs] == pytest.approx([1e5 + 2e4 * k / 3 for k in (1, 2, 3)])
    assert s.top_uz == pytest.approx(inc.top_uz)
    ref = _solver(spec, **strict)
    for r in recs:
        ref.solve_step(Increment(inc.top_uz / 3, r.pressure))
    np.testing.assert_allclose(ref.u, s.u, rtol=0, atol=1e-12 * spec.height)
    np.testing.assert_allclose(ref.stress, s.stress, rtol=1e-10)


def test_inverted_element_is_reported_state_kept():
    spec = cube_mesh(elements=(2, 2, 2))
    mat = LinearElastic(50e6, 0.3, spec.n_elements * 8)
    s = Solver(spec, mat, platen_bc(spec), SolverOptions(**{**ANALYTIC, 'max_cuts': 0}))
    stress0 = mat.stress.copy()
    with pytest.raises(ElementInversion) as info:
        s.solve_step(Increment(-1.3 * spec.height))
    msg = str(info.value)
    print(msg)
    assert "inverted" in msg and "elements [" in msg and "last committed state kept" in msg
    assert info.value.inverted and info.value.value <= 0
    assert info.value.elements.size >= 1
    assert np.all(s.u == 0) and np.array_equal(mat.stress, stress0) and s.records == []
    # with cutting allowed the run goes as far as it can, then stops cleanly
    s = Solver(spec, LinearElastic(50e6, 0.3, spec.n_elements * 8), platen_bc(spec),
               SolverOptions(**{**ANALYTIC, 'max_cuts': 12}, min_step_fraction=1e-4))
    recs = list(s.run_loading([Increment(-1.3 * spec.height)], on_failure="stop"))
    print(s.failure)
    assert isinstance(s.failure, ElementInversion) and recs and s.records == recs
    assert np.all(np.isfinite(s.u)) and np.all(np.isfinite(s.stress))
    assert 0.3 < recs[-1].axial_strain < 1.3
    print("stopped at axial strain", recs[-1].axial_strain, "after", len(recs), "sub-steps")


class _NaNAt(LinearElastic):
    """Linear elastic, but Gauss point 13 returns NaN when strained."""

    def trial(self, grad_du):
        r = super().trial(grad_du)
        r.stress[13] = np.nan
        return r


def test_non_finite_response_names_gauss_point():
    spec = cube_mesh(elements=(2, 2, 2))
    s = Solver(spec, _NaNAt(50e6, 0.3, spec.n_elements * 8), platen_bc(spec),
               SolverOptions(**{**ANALYTIC, 'max_cuts': 1}))
    with pytest.raises(NonFiniteResponse) as info:
        s.solve_step(Increment(-1e-4))
    assert list(info.value.gauss_points) == [13] and "element 1, point 5" in str(info.value)
    assert np.all(s.u == 0)


def test_pbc_keeps_eps_yy_zero():
    spec = cube_mesh(elements=(2, 3, 3))
    s = _solver(spec, bc=platen_bc(spec, plane_strain=True), rtol_force=1e-10, max_iter=40)
    for _ in s.run_loading(axial_loading(s.height0, 0.01, 2, pressure=P0)):
        pass
    eps = s.strain
    print("max |eps_yy|", np.abs(eps[:, 1, 1]).max(), "max |eps_zz|", np.abs(eps[:, 2, 2]).max())
    assert np.abs(eps[:, 1, 1]).max() < 1e-12 * np.abs(eps[:, 2, 2]).max()
    # the same loading without the y constraint does strain in y (the test can fail)
    c = _solver(spec, rtol_force=1e-10, max_iter=40)
    for _ in c.run_loading(axial_loading(c.height0, 0.01, 2, pressure=P0)):
        pass
    assert np.abs(c.strain[:, 1, 1]).max() > 1e-3 * np.abs(c.strain[:, 2, 2]).max()


@pytest.mark.parametrize("kind", ["cube", "cylinder"])
def test_reaction_equals_integral_of_szz_on_top(kind):
    """Rough top, lateral pressure (non-uniform stress): the platen reaction equals ∫σ_zz dA over
    the top face (σ projected to the nodes), to discretization accuracy, improving with h."""
    diffs = []
    for n in (1, 2):
        spec = (cube_mesh(elements=(2 * n, 2 * n, 3 * n)) if kind == "cube"
                else cylinder_mesh(n_core=2 * n, n_ring=n, n_z=3 * n))
        s = _solver(spec, rtol_force=1e-10, max_iter=40)
        rec = s.solve_step(Increment(-0.005 * s.height0, P0))[-1]
        szz = project_to_nodes(spec, s.stress[:, 2, 2], x=s.x)
        f = spec.facets["top"]
        from coupled.fem.element import facet_normals
        nda = facet_normals(s.x[f], s.rule)
        integral = np.einsum("qa,fa,fq->", s.rule.Nf, szz[f], nda[..., 2])
        diffs.append(abs(integral + rec.axial_force) / rec.axial_force)
        # exact global balance: top + bottom reactions + lateral pressure z-forces = 0
        fz = s.asm.pressure_force(s.x, s.pressure).reshape(-1, 3)[:, 2].sum()
        bot = np.unique(spec.facets["bottom"])
        rb = (s.asm.internal_force(s.geom, s.stress) - s.asm.pressure_force(s.x, s.pressure)
              ).reshape(-1, 3)[bot, 2].sum()
        assert abs(rec.reaction_top[2] + rb - fz) < 1e-9 * rec.axial_force
    print(kind, "relative |reaction - ∫σzz dA|", diffs)
    assert diffs[1] < diffs[0] and diffs[1] < 0.02


def test_follower_pressure_acts_on_current_faces():
    """Large homogeneous compression (smooth platens, updated geometry): σ_xx = −p exactly on
    the *current* faces; a load on the reference faces would miss by the area change."""
    spec = perturb_interior(cube_mesh(elements=(2, 2, 2)), 0.15, 2)
    s = _solver(spec, bc=platen_bc(spec, top="smooth", bottom="smooth"), rtol_force=1e-12,
                max_iter=30)
    for _ in s.run_loading(axial_loading(s.height0, 0.08, 4, pressure=1.5e5)):
        pass
    sig = s.stress
    lat = s.x[:, 0].max() - s.x[:, 0].min()
    print("lateral stretch", lat / 0.05, "sigma_xx", sig[:, 0, 0].min(), sig[:, 0, 0].max())
    assert lat / 0.05 - 1 > 0.005
    np.testing.assert_allclose(sig[:, 0, 0], -1.5e5, rtol=1e-9)
    np.testing.assert_allclose(sig[:, 1, 1], -1.5e5, rtol=1e-9)
    assert np.abs(sig[:, 0, 1]).max() < 1e-6 * 1.5e5


def test_gravity_body_force_balance():
    spec = cube_mesh(elements=(2, 2, 3))
    rho = 2000.0
    mat = LinearElastic(50e6, 0.3, spec.n_elements * 8)
    # 1e-9: a linear solve's round-off floor here is ~1e-10 (seen 1.3e-10 on one CPU)
    s = Solver(spec, mat, platen_bc(spec, density=rho), SolverOptions(**{**ANALYTIC, 'rtol_force': 1e-9}))
    rec = s.solve_step(Increment(0.0))[-1]
    bot = np.unique(spec.facets["bottom"])
    r = (s.asm.internal_force(s.geom, s.stress) - s.f_body).reshape(-1, 3)
    weight = rho * 9.81 * spec.volume()
    assert abs(r[bot, 2].sum() + rec.reaction_top[2] - weight) < 1e-9 * weight
    assert r[bot, 2].sum() > 0.4 * weight      # the bottom carries its share
    # no gravity unless asked
    assert platen_bc(spec).body_force is None


def test_progress_callback_and_records():
    spec = cube_mesh(elements=(2, 2, 2))
    seen = []
    s = Solver(spec, PressureDependentElastic(64, initial_stress=-P0 * np.eye(3)),
               platen_bc(spec), SolverOptions(**{**ANALYTIC, 'rtol_force': 1e-8}), pressure=P0,
               progress=seen.append)
    recs = list(s.run_loading(axial_loading(s.height0, 0.002, 2, pressure=P0)))
    assert len(recs) == 2 and [r.step for r in recs] == [1, 2]
    assert len(seen) == sum(r.iterations for r in recs)
    assert seen[-1].step == 2 and seen[-1].force_residual == recs[-1].force_residuals[-1]
    r = recs[-1]
    assert r.axial_strain == pytest.approx(0.002)
    assert r.nominal_axial_stress > P0 and r.top_area == pytest.approx(0.05 * 0.05)
    gp = s.gauss_points(s.x0)
    assert gp.shape == (64, 3)
    assert np.all(gp[:8, 0] < 0.025) and np.all(gp[:8, 2] < 0.05)   # element 0's points first
    with pytest.raises(ValueError):
        Solver(spec, LinearElastic(1e7, 0.3, 10), platen_bc(spec))


def test_fem_errors_share_base():
    for cls in (ElementInversion, NonFiniteResponse, NotConverged):
        assert issubclass(cls, FEMError)


def test_isotropic_part_of_an_isotropic_tangent_is_itself():
    from coupled.fem.materials import isotropic_tensor
    from coupled.fem.newton import isotropic_part
    C = isotropic_tensor(3.0e7, 2.0e7)
    np.testing.assert_allclose(isotropic_part(C), C, rtol=1e-12)
    # of a transversely isotropic one: the same bulk modulus
    C2 = C.copy()
    C2[2, 2, 2, 2] *= 2.0
    eye = np.eye(3)
    assert np.isclose(np.einsum("iijj->", isotropic_part(C2)), np.einsum("iijj->", C2))


def test_bounded_correction_stops_at_the_bound_and_the_bound_grows():
    """iterate_bound's scaling: the next iterate's largest |∇Δu| component lands on the
    bound (never beyond), a correction within it is untouched, and the bound doubles when
    it acts (the trust radius grows)."""
    spec = cube_mesh(elements=(1, 1, 2))
    s = _solver(spec, iterate_bound=2.0)
    rng = np.random.default_rng(0)
    du = rng.normal(size=s.asm.n_dofs) * 1e-4
    H = s.asm.gradient(s.geom, du.reshape(-1, 3))
    delta = rng.normal(size=len(s.asm.free_dofs)) * 1e-2     # a wild correction
    cap = 1.5 * float(np.abs(H).max())
    scaled, grown = s._bounded(H, delta.copy(), cap)
    nxt = du.copy()
    nxt[s.asm.free_dofs] += scaled
    h = np.abs(s.asm.gradient(s.geom, nxt.reshape(-1, 3))).max()
    assert h == pytest.approx(cap, rel=1e-9) and grown == 2 * cap
    assert np.allclose(scaled / delta, scaled[0] / delta[0])   # scaled, not turned
    small = delta * 1e-6
    same, kept = s._bounded(H, small.copy(), cap)
    assert np.array_equal(same, small) and kept == cap and s.bounded_corrections == 1


def test_bounded_iterates_reach_the_same_converged_state():
    """A step whose Newton corrections overshoot (a shear-softening law, a large increment):
    bounded at the step's own size, every iterate stays within the (doubling) bound and the
    step converges to the same state within the tolerance as the unbounded one."""
    spec = cube_mesh(elements=(2, 1, 2))
    out = {}
    for bound in (0.0, 1.0):
        sizes = []
        s = _solver(spec, iterate_bound=bound, rtol_force=1e-8, max_iter=40)
        trial = s.model.trial
        s.model.trial = lambda H, f=trial: (sizes.append(float(np.abs(H).max())), f(H))[1]
        s.solve_step(Increment(-0.004 * s.height0, P0))
        out[bound] = (s.model.stress.copy(), sizes, s.bounded_corrections, s.records[-1])
    (a, sa, na, ra), (b, sb, nb, rb) = out[0.0], out[1.0]
    print("unbounded max|H| per round", np.round(sa, 5), "bounded", np.round(sb, 5), nb)
    assert na == 0 and nb >= 1 and rb.cuts == 0
    assert max(sb) <= max(sa)
    for k in range(1, len(sb)):   # each round within the bound of its round (doubling)
        assert sb[k] <= sb[0] * 2 ** k * (1 + 1e-9)
    assert np.abs(a - b).max() <= 1e-6 * np.abs(a).max()
