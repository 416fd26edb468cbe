"""Patch tests (uniform strain reproduced exactly) and the confined elastic column closed form."""
import numpy as np
import pytest

from coupled.fem import (HexS2Rule, Increment, LinearElastic, Solver, SolverOptions,
                         cube_mesh, cylinder_mesh, perturb_interior, platen_bc, prescribed_bc)

A = np.array([[1.0, 0.4, -0.3], [0.2, -0.7, 0.5], [-0.6, 0.1, 0.9]]) * 1e-3
C0 = np.array([1e-4, -2e-4, 3e-4])


def _patch(spec, rule=None, updated=False, objective=False, grad=A):
    """Prescribe u = grad·x + c on every boundary node, solve, return errors."""
    rule = rule or HexS2Rule()
    b = spec.boundary_nodes
    exact = spec.nodes @ grad.T + C0
    bc = prescribed_bc(spec, b, exact[b])
    mat = LinearElastic(60e6, 0.3, spec.n_elements * rule.n_qp,
                        initial_stress=-1e5 * np.eye(3), objective=objective)
    s = Solver(spec, mat, bc, SolverOptions(updated_geometry=updated, rtol_force=1e-11, anderson=0, predictor="tangent",
                                            max_iter=8), rule=rule)
    rec = s.solve_step(Increment(top_uz=1.0))[-1]
    scale = np.abs(grad).max() * spec.height
    interior = np.setdiff1d(np.arange(spec.n_nodes), b)
    err_u = np.abs(s.u[interior] - exact[interior]).max() / scale
    err_g = np.abs(s.grad_acc - grad).max() / np.abs(grad).max()
    sig = s.stress
    err_s = np.abs(sig - sig.mean(axis=0)).max() / np.abs(sig).max()
    return err_u, err_g, err_s, rec


CASES = {
    "cube distorted, 2x2x2": (lambda: perturb_interior(cube_mesh(elements=(3, 3, 3)), 0.2, 7), 2),
    "cylinder (chords) distorted, 2x2x2": (
        lambda: perturb_interior(cylinder_mesh(n_core=2, n_ring=2, n_z=3, curved=False), 0.2, 8), 2),
    "cylinder curved, 2x2x2": (lambda: cylinder_mesh(n_core=2, n_ring=2, n_z=3), 2),
    "cylinder curved distorted, 3x3x3": (
        lambda: perturb_interior(cylinder_mesh(n_core=2, n_ring=2, n_z=3), 0.12, 9,
                                 straight_edges=False), 3),
}


@pytest.mark.parametrize("name", list(CASES))
def test_patch_small_strain(name):
    make, n = CASES[name]
    eu, eg, es, rec = _patch(make(), HexS2Rule(n))
    print(f"{name}: |u - u_exact| {eu:.1e}, |grad - A| {eg:.1e}, stress spread {es:.1e}, "
          f"iterations {rec.iterations}")
    assert eu < 1e-10 and eg < 1e-10 and es < 1e-10


def test_patch_updated_geometry_with_rotation():
    """Updated Lagrangian + objective material: a finite rotation + stretch is still exact."""
    th = 0.3
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    grad = R @ (np.eye(3) + 20 * A) - np.eye(3)
    spec = perturb_interior(cube_mesh(elements=(2, 2, 3)), 0.2, 11)
    eu, eg, es, rec = _patch(spec, updated=True, objective=True, grad=grad)
    print(f"rotation patch: {eu:.1e} {eg:.1e} {es:.1e}, residuals {rec.force_residuals}")
    assert eu < 1e-10 and eg < 1e-10 and es < 1e-10


def test_curved_distorted_reduced_integration_is_only_approximate():
    """Documented limitation: curved *and* 3-D distorted elements with 2x2x2 points pass the
    patch test only to quadrature accuracy (this is why the exact case above uses 3x3x3)."""
    spec = perturb_interior(cylinder_mesh(n_core=2, n_ring=2, n_z=3), 0.12, 9, straight_edges=False)
    eu, eg, es, _ = _patch(spec, HexS2Rule(2))
    print(f"curved+distorted, 2x2x2: {eu:.1e} {eg:.1e} {es:.1e}")
    assert 1e-9 < eg < 5e-2


@pytest.mark.parametrize("kind", ["cube", "cylinder"])
def test_confined_elastic_column_closed_form(kind):
    """Smooth platens, lateral pressure p0 + Δp, axial shortening: uniaxial-strain-type closed
    form (small strain): σ_rr = −p, σ_zz, ε_rr and the lateral displacement u_r = ε_rr r."""
    if kind == "cube":
        spec = perturb_interior(cube_mesh(elements=(2, 2, 3)), 0.2, 3)
    else:
        spec = cylinder_mesh(n_core=2, n_ring=1, n_z=3)
    E, nu, p0, dp = 50e6, 0.25, 1e5, 2.5e4
    mat = LinearElastic(E, nu, spec.n_elements * 8, initial_stress=-p0 * np.eye(3), objective=False)
    bc = platen_bc(spec, top="smooth", bottom="smooth")
    s = Solver(spec, mat, bc, SolverOptions(updated_geometry=False, rtol_force=1e-12, anderson=0,
                                          predictor="tangent"), pressure=p0)
    h = spec.height
    w = -2e-3 * h
    rec = s.solve_step(Increment(top_uz=w, pressure=p0 + dp))[-1]
    lam, mu = mat.lam, mat.mu
    ezz = w / h
    err = (-dp - lam * ezz) / (2 * (lam + mu))
    szz = -p0 + lam * (2 * err + ezz) + 2 * mu * ezz
    exact = np.diag([-p0 - dp, -p0 - dp, szz])
    rel_s = np.abs(s.stress - exact).max() / abs(szz)
    pin = s.x0[bc.dirichlet_dofs[bc.dirichlet_dofs % 3 == 0][0] // 3]  # the pinned node
    u_exact = np.column_stack([err * (s.x0[:, 0] - pin[0]), err * (s.x0[:, 1] - pin[1]),
                               ezz * s.x0[:, 2]])
    rel_u = np.abs(s.u - u_exact).max() / abs(err * h)
    rel_f = abs(rec.nominal_axial_stress + szz) / abs(szz)
    print(f"{kind}: stress {rel_s:.1e}, displacement {rel_u:.1e}, axial stress {rel_f:.1e}")
    assert rel_s < 1e-8 and rel_u < 1e-8 and rel_f < 1e-8
    # and the reaction is the integral of σ_zz over the top face (homogeneous case)
    assert abs(-rec.axial_force - szz * spec.facet_area("top")) < 1e-10 * abs(szz) * rec.top_area
