"""Vectorized assembly of eqs. (2)–(5): gradients, internal force, tangent stiffness, loads.

Everything is evaluated over all (element, Gauss point) pairs at once with ``numpy.einsum``;
the global stiffness is scattered into a precomputed CSR pattern restricted to the free
DOFs (``numpy.bincount`` over a fixed entry → slot map), so no Python loop touches
elements.  Only element *chunks* are looped over, to bound memory.

DOF ``3 * node + i``; element DOF rows are node-major ``(a, i)``.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .element import HexS2Rule, VolumeGeometry, facet_normals, facet_tangents

_SKEW = -np.array([[[0, 0, 0], [0, 0, 1], [0, -1, 0]], [[0, 0, -1], [0, 0, 0], [1, 0, 0]],
                   [[0, 1, 0], [-1, 0, 0], [0, 0, 0]]], float)  # [v]×_ij = _SKEW_ijk v_k


class Assembler:
    """Operators of one specimen with a fixed set of prescribed DOFs and pressure facets.

    conn: (E, 20) node ids; n_nodes; rule: quadrature; dirichlet_dofs: prescribed DOFs;
    pressure_facets: (F, 8) facets carrying the follower pressure.
    """

    def __init__(self, conn: np.ndarray, n_nodes: int, rule: HexS2Rule,
                 dirichlet_dofs: np.ndarray, pressure_facets: np.ndarray, chunk: int = 512):
        self.conn = np.asarray(conn)
        self.rule = rule
        self.n_nodes = int(n_nodes)
        self.n_dofs = 3 * self.n_nodes
        self.chunk = int(chunk)
        E = self.conn.shape[0]
        self.edofs = (3 * self.conn[:, :, None] + np.arange(3)).reshape(E, 60)
        free = np.ones(self.n_dofs, bool)
        free[np.asarray(dirichlet_dofs)] = False
        self.free = free
        self.free_dofs = np.flatnonzero(free)
        self.n_free = self.free_dofs.size
        fidx = np.full(self.n_dofs, -1, np.int64)
        fidx[self.free_dofs] = np.arange(self.n_free)
        self._fidx = fidx
        # CSR pattern of K_ff from element entries (E, 60, 60)
        fe = fidx[self.edofs]
        rows = np.broadcast_to(fe[:, :, None], (E, 60, 60)).ravel()
        cols = np.broadcast_to(fe[:, None, :], (E, 60, 60)).ravel()
        valid = (rows >= 0) & (cols >= 0)
        self._valid = np.flatnonzero(valid)
        r, c = rows[self._valid], cols[self._valid]
        # pattern by a counting-sort CSR build, then each entry's slot by binary search
        pat = sp.csr_matrix((np.ones(r.size, np.int8), (r, c)), shape=(self.n_free, self.n_free))
        pat.sum_duplicates()
        self._indptr, self._indices = pat.indptr.astype(np.int32), pat.indices.astype(np.int32)
        self.nnz = pat.nnz
        ukeys = np.repeat(np.arange(self.n_free, dtype=np.int64), np.diff(pat.indptr)) * self.n_free
        ukeys += pat.indices
        self._slot = np.searchsorted(ukeys, r * self.n_free + c).astype(np.int32)
        # pressure facets: DOFs and CSR slots of their (24 x 24) load-stiffness entries
        self.pfacets = np.asarray(pressure_facets, np.int64).reshape(-1, 8)
        F = self.pfacets.shape[0]
        self.fdofs = (3 * self.pfacets[:, :, None] + np.arange(3)).reshape(F, 24)
        ff = fidx[self.fdofs]
        fr = np.broadcast_to(ff[:, :, None], (F, 24, 24)).ravel()
        fc = np.broadcast_to(ff[:, None, :], (F, 24, 24)).ravel()
        fvalid = np.flatnonzero((fr >= 0) & (fc >= 0))
        self._fvalid = fvalid
        self._fslot = np.searchsorted(ukeys, fr[fvalid] * self.n_free + fc[fvalid]).astype(np.int32)

    # ---- Gauss-point fields --------------------------------------------------------------
    def gradient(self, geom: VolumeGeometry, du: np.ndarray) -> np.ndarray:
        """∇Δu = ∂Δu_i/∂x_k at every Gauss point (G, 3, 3) on the geometry of ``geom``."""
        H = np.einsum("eai,eqak->eqik", du[self.conn], geom.dNdx, optimize=True)
        return H.reshape(-1, 3, 3)

    # ---- vectors -------------------------------------------------------------------------
    def _scatter(self, fe: np.ndarray, dofs: np.ndarray) -> np.ndarray:
        return np.bincount(dofs.ravel(), weights=fe.ravel(), minlength=self.n_dofs)

    def internal_force(self, geom: VolumeGeometry, stress: np.ndarray) -> np.ndarray:
        """f_int = ∫ Bᵀ σ dΩ (eq. 5, last term) on the geometry of ``geom``; (n_dofs,)."""
        E, Q = geom.dV.shape
        s = stress.reshape(E, Q, 3, 3)
        fe = np.einsum("eqik,eqak,eq->eai", s, geom.dNdx, geom.dV, optimize=True)
        return self._scatter(fe, self.edofs)

    def body_force(self, geom: VolumeGeometry, b: np.ndarray) -> np.ndarray:
        """∫ Nᵀ ρ b dΩ (eq. 5, first term); pass the reference geometry (mass conserved)."""
        fe = np.einsum("qa,eq,i->eai", self.rule.N, geom.dV, np.asarray(b, float))
        return self._scatter(fe, self.edofs)

    def pressure_force(self, x: np.ndarray, p: float) -> np.ndarray:
        """∫ Nᵀ t dΓ with t = −p n on the pressure facets of coordinates x (eq. 5, middle)."""
        if self.pfacets.shape[0] == 0 or p == 0.0:
            return np.zeros(self.n_dofs)
        nda = facet_normals(x[self.pfacets], self.rule)                    # (F, Qf, 3)
        fe = -p * np.einsum("qa,fqi->fai", self.rule.Nf, nda)
        return self._scatter(fe, self.fdofs)

    def pressure_stiffness(self, x: np.ndarray, p: float) -> np.ndarray:
        """∂f_pressure/∂x per facet (F, 24, 24): the follower-load stiffness."""
        a1, a2 = facet_tangents(x[self.pfacets], self.rule)
        r = self.rule
        # d(a1 × a2) = Σ_b (dN_b/ds δx_b) × a2 + a1 × (dN_b/dt δx_b)
        S1 = -np.einsum("ijk,fqk->fqij", _SKEW, a2)   # u × a2 = −[a2]× u
        S2 = np.einsum("ijk,fqk->fqij", _SKEW, a1)    # a1 × u =  [a1]× u
        ke = -p * np.einsum("q,qa,qb,fqij->faibj", r.Wf, r.Nf, r.dNf[:, :, 0], S1)
        ke += -p * np.einsum("q,qa,qb,fqij->faibj", r.Wf, r.Nf, r.dNf[:, :, 1], S2)
        return ke.reshape(-1, 24, 24)

    # ---- matrices ------------------------------------------------------------------------
    def element_stiffness(self, geom: VolumeGeometry, tangent: np.ndarray, sl: slice) -> np.ndarray:
        """K_e = ∫ Bᵀ D B dΩ (eq. 4) for elements ``sl``: (e, 60, 60)."""
        E, Q = geom.dV.shape
        A = geom.dNdx[sl]
        D = tangent.reshape(E, Q, 3, 3, 3, 3)[sl]
        BD = np.einsum("eqaj,eqijkl->eqaikl", A, D, optimize=True)
        ke = np.einsum("eqaikl,eqbl,eq->eaibk", BD, A, geom.dV[sl], optimize=True)
        return ke.reshape(-1, 60, 60)

    def stiffness(self, geom: VolumeGeometry, tangent: np.ndarray, x_load: np.ndarray | None = None,
                  p: float = 0.0, prescribed: np.ndarray | None = None):
        """Newton matrix on the free DOFs, A_ff = (K − K_pressure)_ff, as CSR.

        With ``prescribed`` (n_dofs,) holding the increments of the prescribed DOFs (zeros
        elsewhere), also returns A_fd · prescribed on the free DOFs (for the first iteration
        of a step); otherwise returns None in its place.
        """
        E = self.conn.shape[0]
        ke = np.empty((E, 60, 60))
        for start in range(0, E, self.chunk):
            sl = slice(start, min(E, start + self.chunk))
            ke[sl] = self.element_stiffness(geom, tangent, sl)
        data = np.bincount(self._slot, weights=ke.reshape(-1)[self._valid], minlength=self.nnz)
        lift = None
        if prescribed is not None:
            pv = np.where(self.free, 0.0, prescribed)
            ve = pv[self.edofs]
            hit = np.flatnonzero(np.any(ve != 0, axis=1))
            lift_full = self._scatter(np.einsum("exy,ey->ex", ke[hit], ve[hit]), self.edofs[hit])
        if x_load is not None and p != 0.0 and self.pfacets.shape[0]:
            kl = self.pressure_stiffness(x_load, p)
            data -= np.bincount(self._fslot, weights=kl.ravel()[self._fvalid], minlength=self.nnz)
            if prescribed is not None:
                lift_full -= self._scatter(np.einsum("fxy,fy->fx", kl, pv[self.fdofs]), self.fdofs)
        if prescribed is not None:
            lift = lift_full[self.free_dofs]
        K = sp.csr_matrix((data, self._indices, self._indptr), shape=(self.n_free, self.n_free))
        return K, lift
