"""The 20-node serendipity hexahedron: reference data and vectorized geometry kernels.

Reference shape functions and quadrature come from scikit-fem (``ElementHexS2`` on the unit
cube, ``skfem.quadrature``); the kernels below evaluate the isoparametric map for *any* nodal
coordinates (start-of-step, trial or reference geometry) over all elements and Gauss points
at once, which is what the updated-Lagrangian Newton needs every iteration.

Local node order is scikit-fem's: 8 vertices (``RefHex.p``), then the 12 mid-edge nodes in
``RefHex.edges`` order.  Gauss points are element-major: element ``e``, point ``q`` is global
point ``e * n_qp + q``; with the default 2 points per direction ``n_qp = 8`` (the paper's
reduced integration, section 4).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from skfem import ElementHex1, ElementHexS2
from skfem.quadrature import get_quadrature
from skfem.refdom import RefHex

N_NODES = 20  #: nodes per hexahedron
N_FACET_NODES = 8  #: nodes per quadrilateral facet (4 corners, then 4 mid-edges cyclically)


def _gauss_1d(n: int):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w  # on [0, 1]


@dataclass(frozen=True)
class HexS2Rule:
    """Reference shape data of the 20-node hexahedron at its volume and facet Gauss points.

    ``points_per_dir`` = 2 gives the 2x2x2 rule of the paper (8 Gauss points per element);
    3 gives 3x3x3 (27), which integrates the curved-geometry terms exactly (see docs/fem.md).
    """

    points_per_dir: int = 2
    facet_points_per_dir: int = 3

    def __post_init__(self):
        # volume rule: the tensor Gauss rule scikit-fem uses for intorder 2n-1
        X, W = get_quadrature(RefHex, 2 * self.points_per_dir - 1)
        if X.shape[1] != self.points_per_dir ** 3:
            raise ValueError("unexpected quadrature size from scikit-fem")
        elem = ElementHexS2()
        dN = np.stack([elem.lbasis(X, i)[1] for i in range(N_NODES)])  # (20, 3, Q)
        N = np.stack([elem.lbasis(X, i)[0] for i in range(N_NODES)])   # (20, Q)
        q1 = ElementHex1()
        N1 = np.stack([q1.lbasis(X, i)[0] for i in range(8)])          # (8, Q)
        object.__setattr__(self, "X", X)
        object.__setattr__(self, "W", W)
        object.__setattr__(self, "N", np.ascontiguousarray(N.T))                       # (Q, 20)
        object.__setattr__(self, "dN", np.ascontiguousarray(dN.transpose(2, 0, 1)))    # (Q, 20, 3)
        object.__setattr__(self, "N_vertex", np.ascontiguousarray(N1.T))              # (Q, 8)
        # facet rule on the unit square, 8-node serendipity quad (trace of the hexahedron)
        g, w = _gauss_1d(self.facet_points_per_dir)
        s, t = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
        Nf, dNf = quad8_shape(s, t)
        object.__setattr__(self, "Nf", Nf)                                           # (Qf, 8)
        object.__setattr__(self, "dNf", dNf)                                         # (Qf, 8, 2)
        object.__setattr__(self, "Wf", np.outer(w, w).ravel())

    @property
    def n_qp(self) -> int:
        return self.points_per_dir ** 3


def quad8_shape(s: np.ndarray, t: np.ndarray):
    """8-node serendipity quadrilateral on [0,1]^2: values (Q,8) and derivatives (Q,8,2).

    Node order: corners (0,0), (1,0), (1,1), (0,1), then mid-edges of edges 01, 12, 23, 30.
    """
    xi, eta = 2 * np.asarray(s) - 1, 2 * np.asarray(t) - 1
    corners = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], float)
    N = np.empty(xi.shape + (8,))
    d = np.empty(xi.shape + (8, 2))
    for a, (xa, ea) in enumerate(corners):
        N[..., a] = 0.25 * (1 + xi * xa) * (1 + eta * ea) * (xi * xa + eta * ea - 1)
        d[..., a, 0] = 0.25 * xa * (1 + eta * ea) * (2 * xi * xa + eta * ea)
        d[..., a, 1] = 0.25 * ea * (1 + xi * xa) * (xi * xa + 2 * eta * ea)
    mids = [(0, -1), (1, 0), (0, 1), (-1, 0)]
    for k, (xa, ea) in enumerate(mids):
        a = 4 + k
        if xa == 0:
            N[..., a] = 0.5 * (1 - xi ** 2) * (1 + eta * ea)
            d[..., a, 0] = -xi * (1 + eta * ea)
            d[..., a, 1] = 0.5 * ea * (1 - xi ** 2)
        else:
            N[..., a] = 0.5 * (1 + xi * xa) * (1 - eta ** 2)
            d[..., a, 0] = 0.5 * xa * (1 - eta ** 2)
            d[..., a, 1] = -eta * (1 + xi * xa)
    return N, 2.0 * d  # chain rule d/ds = 2 d/dxi


def facet_local_nodes() -> np.ndarray:
    """(6, 8) local hexahedron node indices of each reference facet, serendipity-quad order."""
    edges = [tuple(sorted(e)) for e in RefHex.edges]
    out = []
    for cyc in RefHex.facets:
        mids = [8 + edges.index(tuple(sorted((cyc[i], cyc[(i + 1) % 4])))) for i in range(4)]
        out.append(list(cyc) + mids)
    return np.array(out, dtype=np.int64)


@dataclass
class VolumeGeometry:
    """Isoparametric map evaluated at every Gauss point of every element."""

    detJ: np.ndarray   # (E, Q)
    dNdx: np.ndarray   # (E, Q, 20, 3)   ∂N_a/∂x_k  (the B matrix of eq. 4, unassembled)
    dV: np.ndarray     # (E, Q)   detJ * weight

    @property
    def volume(self) -> float:
        return float(self.dV.sum())


def volume_geometry(xe: np.ndarray, rule: HexS2Rule) -> VolumeGeometry:
    """Jacobian, shape-function gradients and volume weights for element coordinates xe (E,20,3).

    No check is made here; see :func:`jacobian_quality` for inversion detection.
    """
    J = np.einsum("eai,qaj->eqij", xe, rule.dN, optimize=True)  # ∂x_i/∂ξ_j
    detJ = np.linalg.det(J)
    with np.errstate(divide="ignore", invalid="ignore"):
        invJ = np.linalg.inv(np.where(detJ[..., None, None] != 0, J, np.nan))
    dNdx = np.einsum("qaj,eqjk->eqak", rule.dN, invJ, optimize=True)
    return VolumeGeometry(detJ=detJ, dNdx=dNdx, dV=detJ * rule.W[None, :])


def jacobian_quality(xe: np.ndarray, rule: HexS2Rule):
    """det J at the Gauss points (E,Q) and its per-element ratio min/max (E,) (cheap: no inverse)."""
    J = np.einsum("eai,qaj->eqij", xe, rule.dN, optimize=True)
    detJ = np.linalg.det(J)
    mx = detJ.max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(mx > 0, detJ.min(axis=1) / mx, -np.inf)
    return detJ, ratio


def facet_normals(xf: np.ndarray, rule: HexS2Rule) -> np.ndarray:
    """Area-weighted normals n dA at facet Gauss points (F, Qf, 3) for facet coords (F, 8, 3).

    The sign follows the node cycle (right-hand rule); facets of a specimen are stored outward.
    """
    a1 = np.einsum("fai,qa->fqi", xf, rule.dNf[:, :, 0], optimize=True)
    a2 = np.einsum("fai,qa->fqi", xf, rule.dNf[:, :, 1], optimize=True)
    return np.cross(a1, a2) * rule.Wf[None, :, None]


def facet_tangents(xf: np.ndarray, rule: HexS2Rule):
    """Covariant tangents a1, a2 (F, Qf, 3) at facet Gauss points (used by the load stiffness)."""
    a1 = np.einsum("fai,qa->fqi", xf, rule.dNf[:, :, 0], optimize=True)
    a2 = np.einsum("fai,qa->fqi", xf, rule.dNf[:, :, 1], optimize=True)
    return a1, a2
