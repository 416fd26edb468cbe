"""coupled/fem/linear.py against SuperLU on an analytic problem: the Newton matrix of a
linear-elastic cube (platens, follower pressure), and the same matrix with every Gauss point's
tangent changed as an RVE's changes between Newton iterations."""
import numpy as np
import pytest

from coupled.fem import LinearElastic, Solver, SolverOptions, cube_mesh, platen_bc
from coupled.fem.element import volume_geometry
from coupled.fem.linear import (KINDS, LinearSolveFailed, Reuse, rigid_body_modes,
                                solve_linear)


@pytest.fixture(scope="module")
def system():
    spec = cube_mesh(size=(0.05, 0.05, 0.1), elements=(2, 2, 4))
    mat = LinearElastic(50e6, 0.3, spec.n_elements * 8, initial_stress=-1e5 * np.eye(3))
    s = Solver(spec, mat, platen_bc(spec), SolverOptions(anderson=0, predictor="tangent"),
               pressure=1e5)
    geom = volume_geometry(s.x[spec.conn], s.rule)
    rng = np.random.default_rng(3)

    def matrix(scatter=0.0):
        """K with every point's tangent scaled by 1 ± scatter (seeded)."""
        f = 1 + scatter * rng.uniform(-1, 1, (spec.n_elements * 8, 1, 1, 1, 1))
        return s.asm.stiffness(geom, mat.tangent * f, s.x, 1e5)[0]

    rhs = rng.standard_normal(s.asm.n_free)
    return s, matrix, rhs


def _rel(x, y):
    return np.linalg.norm(x - y) / np.linalg.norm(y)


@pytest.mark.parametrize("kind", [k for k in KINDS if k != "amg"])
def test_every_kind_solves_as_superlu(system, kind):
    _, matrix, rhs = system
    K = matrix()
    ref = solve_linear(K, rhs, "splu")
    assert np.linalg.norm(K @ ref - rhs) < 1e-12 * np.linalg.norm(rhs)
    assert _rel(solve_linear(K, rhs, kind, rtol=1e-12), ref) < 1e-8


def test_lu_reuse_preconditions_the_next_matrices_and_resets(system):
    _, matrix, rhs = system
    K0, K1, K2 = matrix(), matrix(0.05), matrix(0.05)
    r = Reuse()
    # the first call factors: the exact SuperLU answer
    assert np.array_equal(solve_linear(K0, rhs, "lu-reuse", reuse=r), solve_linear(K0, rhs))
    assert (r.factorizations, r.krylov_calls) == (1, 0)
    # the next matrices of the attempt: GMRES on K0's factors, to rtol, no refactorization
    for K in (K1, K2):
        x = solve_linear(K, rhs, "lu-reuse", rtol=1e-11, reuse=r)
        assert np.linalg.norm(K @ x - rhs) <= 1e-11 * np.linalg.norm(rhs)
        assert _rel(x, solve_linear(K, rhs)) < 1e-9
    assert (r.factorizations, r.krylov_calls) == (1, 2)
    assert 1 <= r.krylov_iterations <= 2 * r.max_krylov
    # reset: the next call factors its own matrix again (what a resumed run does first)
    r.reset()
    assert np.array_equal(solve_linear(K2, rhs, "lu-reuse", reuse=r), solve_linear(K2, rhs))
    assert r.factorizations == 2


def test_lu_reuse_refactors_when_the_old_factors_do_not_converge(system):
    _, matrix, rhs = system
    r = Reuse(max_krylov=2, cycles=1)          # two GMRES iterations allowed: not enough
    solve_linear(matrix(), rhs, "lu-reuse", rtol=1e-12, reuse=r)
    K = matrix(0.5)
    x = solve_linear(K, rhs, "lu-reuse", rtol=1e-12, reuse=r)
    assert np.array_equal(x, solve_linear(K, rhs)) and r.factorizations == 2


def test_amg_with_rigid_body_modes(system):
    pytest.importorskip("pyamg")
    s, matrix, rhs = system
    K = matrix(0.05)
    r = Reuse(coordinates=s.x, free_dofs=s.asm.free_dofs)
    x = solve_linear(K, rhs, "amg", rtol=1e-10, reuse=r)
    assert _rel(x, solve_linear(K, rhs)) < 1e-7
    # the near null space: K annihilates rigid motions of an unconstrained body, so the
    # modes are independent and rotations are displacement fields of the nodes
    B = rigid_body_modes(s.x, np.arange(3 * len(s.x)))
    assert np.linalg.matrix_rank(B) == 6
    w = np.array([0.3, -0.2, 0.5])
    rot = np.cross(w, s.x - s.x.mean(axis=0)).ravel()
    assert np.allclose(B[:, 3:] @ np.array([w[2], w[0], w[1]]), rot)


def test_bad_kind_and_singular_matrix_are_refused(system):
    _, matrix, rhs = system
    with pytest.raises(ValueError, match="kind must be one of"):
        solve_linear(matrix(), rhs, "umfpack")
    K = matrix().tolil()
    K[0, :] = 0.0
    with pytest.raises(LinearSolveFailed):
        solve_linear(K.tocsr(), rhs, "splu")


def test_the_newton_solver_gives_the_same_answers_with_lu_reuse():
    """A nonlinear (pressure-dependent) material to 2 % CTC: the same Newton iterations and
    the same displacements within round-off with reused factors as with fresh SuperLU."""
    kind = "lu-reuse"
    from coupled.fem import Increment, PressureDependentElastic
    spec = cube_mesh(size=(0.05, 0.05, 0.1), elements=(2, 2, 3))
    runs = {}
    for k in ("splu", kind):
        mat = PressureDependentElastic(spec.n_elements * 8, initial_stress=-1e5 * np.eye(3))
        s = Solver(spec, mat, platen_bc(spec),
                   SolverOptions(rtol_force=1e-9, anderson=0, predictor="tangent",
                                 linear_solver=k),
                   pressure=1e5)
        recs = list(s.run_loading([Increment(-0.005 * spec.height, 1e5)] * 4))
        runs[k] = ([r.iterations for r in recs], s.u.copy())
    assert runs[kind][0] == runs["splu"][0]
    np.testing.assert_allclose(runs[kind][1], runs["splu"][1], rtol=0, atol=1e-12)
    assert s._linear.krylov_calls > 0      # later iterations reused the first factors
