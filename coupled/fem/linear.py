"""Linear solves of the Newton matrix K δ = R (free DOFs), and a cheaper one for large meshes.

``solve_linear(K, rhs, kind, rtol, reuse=None)`` with ``kind``:

* ``"splu"``: SuperLU, a fresh factorization per call (what ``Solver._solve`` does today
  up to ``direct_max_dofs``);
* ``"bicgstab"`` / ``"cg"``: Jacobi-preconditioned Krylov (today's choice above it);
* ``"lu-reuse"``: the factorization of an earlier matrix of the same Newton attempt as the
  preconditioner of GMRES on the current K, to ``rtol``. The matrix changes between Newton
  iterations only as the RVE tangents do, so the old factors are a near-exact inverse and
  GMRES needs a few iterations, each one triangular solve and one product with K. A call
  that does not converge within ``reuse.cycles`` restart cycles of ``reuse.max_krylov``
  iterations factors the current K and solves with it (exactly what ``"splu"`` returns).
  Measured at the paper's 1024 elements with RVE tangents (studies/projection.py,
  docs/results_projection.md): a factorization ~2 s, a later solve ~0.7 s (6 iterations);
* ``"amg"``: pyamg's smoothed aggregation (elasticity's six rigid-body modes as the near
  null space, from ``reuse.coordinates``) as the preconditioner of GMRES; the hierarchy is
  kept like the factors of ``"lu-reuse"`` and rebuilt when GMRES does not converge on it.
  Needs ``pip install pyamg`` (the ``amg`` extra); slower than SuperLU at 1024 elements.

``reuse`` (a :class:`Reuse`) holds what a later call may reuse; ``reuse.reset()`` drops it.
What it holds decides the round-off of the answers, so a caller that needs the same numbers
after a restart (kill/resume) resets it where a restart can begin: at every Newton attempt
(``Solver._attempt``), so that the first solve of every attempt factors afresh. Without
``reuse`` the reusing kinds factor (or build the hierarchy) on every call.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse.linalg as sla

KINDS = ("splu", "bicgstab", "cg", "lu-reuse", "amg")


class LinearSolveFailed(RuntimeError):
    """A Krylov solve that did not reach its tolerance, or a singular factorization."""


@dataclass
class Reuse:
    """What ``solve_linear`` may reuse between calls, and what it did (counters).

    ``coordinates``: (n_nodes, 3) node coordinates and ``free_dofs`` the free DOF numbers
    (3·node + i) for the ``"amg"`` near null space; ``max_krylov``: GMRES iterations of
    one restart cycle, ``cycles``: restart cycles before the preconditioner is rebuilt from
    the current K (a cycle can end on the preconditioned residual with the true one still
    above ``rtol``: the next cycle finishes it).
    """

    max_krylov: int = 30
    cycles: int = 3              # GMRES restart cycles of max_krylov iterations at most
    coordinates: np.ndarray | None = None
    free_dofs: np.ndarray | None = None
    factorizations: int = 0      # LU factorizations or AMG hierarchies built
    krylov_calls: int = 0        # calls answered by GMRES on a reused preconditioner
    krylov_iterations: int = 0   # their GMRES iterations, in all
    _pre: object = field(default=None, repr=False)     # (kind, preconditioner)

    def reset(self) -> None:
        """Forget the preconditioner: the next call builds one from its own K."""
        self._pre = None


def solve_linear(K, rhs, kind: str = "splu", rtol: float = 1e-10,
                 reuse: Reuse | None = None) -> np.ndarray:
    """The solution of K x = rhs (K: scipy sparse, square) by ``kind`` (module docstring);
    LinearSolveFailed when it cannot be had."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    if kind == "splu":
        return _factor(K).solve(rhs)
    if kind in ("bicgstab", "cg"):
        d = K.diagonal()
        M = sla.LinearOperator(K.shape, matvec=lambda v: v / d)
        x, info = getattr(sla, kind)(K, rhs, rtol=rtol, atol=0.0, M=M, maxiter=20 * K.shape[0])
        if info != 0:
            raise LinearSolveFailed(f"{kind} did not converge (info={info})")
        return x
    reuse = reuse if reuse is not None else Reuse()
    held = reuse._pre if reuse._pre is not None and reuse._pre[0] == kind else None
    if held is not None:
        x, its = _gmres(K, rhs, held[1], rtol, reuse.max_krylov, reuse.cycles)
        if x is not None:
            reuse.krylov_calls += 1
            reuse.krylov_iterations += its
            return x
    reuse.factorizations += 1
    if kind == "lu-reuse":
        lu = _factor(K)
        reuse._pre = (kind, lu)
        return lu.solve(rhs)
    pre = _amg_preconditioner(K, reuse)
    reuse._pre = (kind, pre)
    x, _ = _gmres(K, rhs, pre, rtol, reuse.max_krylov, 20 * reuse.cycles)
    if x is None:
        raise LinearSolveFailed("AMG-preconditioned GMRES did not converge on a fresh hierarchy")
    return x


def _factor(K):
    try:
        return sla.splu(K.tocsc(), permc_spec="COLAMD")
    except RuntimeError as err:   # "Factor is exactly singular"
        raise LinearSolveFailed(f"the tangent system could not be factored: {err}") from err


def _gmres(K, rhs, pre, rtol, restart, cycles):
    """GMRES preconditioned by ``pre`` (a factorization or an AMG operator), at most
    ``cycles`` restart cycles of ``restart`` iterations: (x, iterations), or (None,
    iterations) when the true residual did not reach ``rtol`` · |rhs|."""
    M = pre if isinstance(pre, sla.LinearOperator) else \
        sla.LinearOperator(K.shape, matvec=pre.solve, dtype=float)
    count = [0]

    def tick(_):
        count[0] += 1

    x, info = sla.gmres(K, rhs, rtol=rtol, atol=0.0, M=M, restart=restart, maxiter=cycles,
                        callback=tick, callback_type="pr_norm")
    return (x if info == 0 else None), count[0]


def rigid_body_modes(coordinates: np.ndarray, free_dofs: np.ndarray) -> np.ndarray:
    """The six rigid-body displacement fields of the nodes (3 translations, 3 rotations
    about the centroid), restricted to the free DOFs: (n_free, 6)."""
    X = np.asarray(coordinates, float)
    X = X - X.mean(axis=0)
    B = np.zeros((3 * len(X), 6))
    for i in range(3):
        B[i::3, i] = 1.0
    for col, (a, b) in enumerate(((0, 1), (1, 2), (2, 0)), start=3):
        B[a::3, col] = -X[:, b]     # rotation in the (a, b) plane: u_a = -x_b, u_b = x_a
        B[b::3, col] = X[:, a]
    return B[np.asarray(free_dofs)]


def _amg_preconditioner(K, reuse: Reuse):
    try:
        import pyamg
    except ImportError as err:   # pragma: no cover - depends on the environment
        raise LinearSolveFailed("kind 'amg' needs pyamg (pip install pyamg, or the 'amg' "
                                "extra of this package)") from err
    if reuse.coordinates is None or reuse.free_dofs is None:
        B = None
    else:
        B = rigid_body_modes(reuse.coordinates, reuse.free_dofs)
    ml = pyamg.smoothed_aggregation_solver(K.tocsr(), B=B, symmetry="hermitian",
                                           strength=("symmetric", {"theta": 0.0}),
                                           max_coarse=1000)
    return ml.aspreconditioner(cycle="V")
