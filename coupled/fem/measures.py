"""Derived quantities: stress/strain invariants (eqs. 7–8), axial measures, nodal projection.

Reports use compression positive: p = −tr σ / 3, ε_v = −tr ε (section 2.2).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

# the invariants of eqs. 7-8 have one home, below every package; re-exported from here for
# coupled.fem's public API
from data_schema.invariants import (deviatoric_strain, deviatoric_stress,  # noqa: F401
                                    mean_stress, volumetric_strain)

from .element import HexS2Rule, volume_geometry
from .mesh import Specimen


def axial_strain(top_uz: float, height0: float) -> float:
    """Nominal axial strain ε_a = −Δh / h0 (compression positive)."""
    return -float(top_uz) / float(height0)


def nominal_axial_stress(reaction_z: float, top_area0: float) -> float:
    """σ_a = top reaction / top area (compression positive; reaction in code sign)."""
    return -float(reaction_z) / float(top_area0)


def project_to_nodes(spec: Specimen, values: np.ndarray, x: np.ndarray | None = None,
                     method: str = "l2", rule: HexS2Rule | None = None) -> np.ndarray:
    """Gauss-point field (G, ...) → nodal field (N, ...) on all 20-node mesh nodes.

    The field is represented in the trilinear (vertex) space, which 8 Gauss points per
    element determine: ``method="l2"`` is the global L2 projection onto it (mass matrix
    integrated with the same Gauss points); ``"extrapolate"`` extrapolates each element's 8
    Gauss values to its vertices and averages over the elements sharing a vertex.
    Mid-edge nodes get the mean of their edge's vertices (the trilinear value).  Both
    reproduce fields that are trilinear in the element coordinates exactly.  ``"mean"``
    averages the element means around each vertex: smoother, first order, but never outside
    the range of the Gauss values (contour plots of ε_q ≥ 0 stay ≥ 0).
    """
    rule = rule or HexS2Rule()
    if rule.n_qp != 8:
        raise ValueError("nodal projection assumes 2x2x2 Gauss points")
    x = spec.nodes if x is None else x
    E, nv = spec.n_elements, spec.n_vertices
    vals = np.asarray(values, float)
    shape = vals.shape[1:]
    g = vals.reshape(E, 8, -1)
    vconn = spec.conn[:, :8]
    N1 = rule.N_vertex  # (Q, 8)
    if method == "l2":
        dV = volume_geometry(x[spec.conn], rule).dV                   # (E, Q)
        me = np.einsum("qa,qb,eq->eab", N1, N1, dV)
        rows = np.broadcast_to(vconn[:, :, None], (E, 8, 8)).ravel()
        cols = np.broadcast_to(vconn[:, None, :], (E, 8, 8)).ravel()
        M = sp.csc_matrix((me.ravel(), (rows, cols)), shape=(nv, nv))
        rhs = np.zeros((nv, g.shape[2]))
        np.add.at(rhs, vconn, np.einsum("qa,eq,eqc->eac", N1, dV, g))
        vert = sla.splu(M).solve(rhs)
    elif method in ("extrapolate", "mean"):
        if method == "extrapolate":
            ve = np.einsum("aq,eqc->eac", np.linalg.inv(N1), g)      # vertex ← Gauss
        else:  # each element's Gauss mean at its vertices: bounded by the data, no overshoot
            ve = np.broadcast_to(g.mean(axis=1, keepdims=True), (E, 8, g.shape[2]))
        acc = np.zeros((nv, g.shape[2]))
        np.add.at(acc, vconn, ve)
        cnt = np.bincount(vconn.ravel(), minlength=nv)
        vert = acc / cnt[:, None]
    else:
        raise ValueError("method must be l2|extrapolate|mean")
    out = np.empty((spec.n_nodes, g.shape[2]))
    out[:nv] = vert
    mids, ends = spec.edge_nodes
    out[mids] = 0.5 * (vert[ends[:, 0]] + vert[ends[:, 1]])
    return out.reshape((spec.n_nodes,) + shape)
