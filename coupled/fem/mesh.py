"""Specimen meshes of section 4: cube and cylinder in 20-node serendipity hexahedra.

Both generators build a block-structured "fine grid" of points (vertices *and* mid-edge
points, i.e. twice the element resolution) from an analytic map, cut it into elements, and
hand the vertex topology to scikit-fem (``MeshHex1``; DOF numbering from ``ElementHexS2``).
The 20 nodes of every element therefore sit exactly where the map puts them: on the
cylinder the mid-edge nodes of the lateral surface lie on the circle.

Node numbering is scikit-fem's ``ElementHexS2`` DOF numbering: vertices first (as in
``mesh1.p``), then one node per mesh edge (``mesh1.edges`` order).  The displacement DOF of
node ``a``, component ``i`` is ``3 * a + i``.

Element counts: cube ``nx * ny * nz``; cylinder ``(n_core**2 + 4 * n_core * n_ring) * n_z``
(square core of ``n_core x n_core`` plus four ring blocks, an O-grid).  The paper's 1024
elements: ``cube_mesh(elements=(8, 8, 16))`` or ``cylinder_mesh(n_core=4, n_ring=3, n_z=16)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from skfem import ElementHex2, ElementHexS2, MeshHex1, MeshHex2
from skfem.assembly import Dofs
from skfem.refdom import RefHex

from .element import HexS2Rule, facet_local_nodes, facet_normals, volume_geometry

_REF_NODES = (2 * ElementHexS2.doflocs).astype(int)  # (20, 3) fine-grid offsets of local nodes
_EDGES = np.array(RefHex.edges)                       # (12, 2) local vertex pairs
_FLIP_FACET = np.array([0, 3, 2, 1, 7, 6, 5, 4])       # reverses a serendipity-quad cycle


@dataclass
class Specimen:
    """A hexahedral specimen mesh with named boundary facet sets.

    ``facets[name]`` is (F, 8) node ids of the quadrilateral facets on boundary ``name``,
    oriented with outward normals (corners cyclic, then mid-edges); ``facet_elements[name]``
    the element owning each.  Names: ``bottom``, ``top`` and ``x0, x1, y0, y1`` (cube) or
    ``lateral`` (cylinder).  ``lateral_faces`` lists the names of the vertical faces.
    """

    kind: str
    nodes: np.ndarray                    # (N, 3) reference coordinates
    conn: np.ndarray                     # (E, 20) node ids, scikit-fem local order
    facets: dict[str, np.ndarray]
    facet_elements: dict[str, np.ndarray]
    mesh1: MeshHex1                      # vertex topology (trilinear), scikit-fem
    lateral_faces: tuple[str, ...]
    dims: dict[str, float] = field(default_factory=dict)

    # ---- sizes -------------------------------------------------------------------------
    @property
    def n_elements(self) -> int:
        return self.conn.shape[0]

    @property
    def n_nodes(self) -> int:
        return self.nodes.shape[0]

    @property
    def n_dofs(self) -> int:
        return 3 * self.n_nodes

    @property
    def n_vertices(self) -> int:
        return self.mesh1.nvertices

    @property
    def height(self) -> float:
        return float(self.nodes[:, 2].max() - self.nodes[:, 2].min())

    # ---- node sets ---------------------------------------------------------------------
    def node_set(self, *names: str) -> np.ndarray:
        """Unique node ids on the union of the named facet sets."""
        return np.unique(np.concatenate([self.facets[n].ravel() for n in names]))

    @cached_property
    def boundary_nodes(self) -> np.ndarray:
        return self.node_set(*self.facets)

    @cached_property
    def edge_nodes(self) -> tuple[np.ndarray, np.ndarray]:
        """(mid-edge node ids (M,), their two vertex ids (M, 2)), one row per mesh edge."""
        mids = self.conn[:, 8:].ravel()
        ends = self.conn[:, _EDGES].reshape(-1, 2)
        mids, first = np.unique(mids, return_index=True)
        return mids, ends[first]

    # ---- geometry ----------------------------------------------------------------------
    def volume(self, x: np.ndarray | None = None, rule: HexS2Rule | None = None) -> float:
        x = self.nodes if x is None else x
        return volume_geometry(x[self.conn], rule or HexS2Rule()).volume

    def facet_area_vector(self, name: str, x: np.ndarray | None = None,
                          rule: HexS2Rule | None = None) -> np.ndarray:
        """∫ n dA over facet set ``name`` (3,) on coordinates x (default: reference)."""
        x = self.nodes if x is None else x
        return facet_normals(x[self.facets[name]], rule or HexS2Rule()).sum(axis=(0, 1))

    def facet_area(self, name: str, x: np.ndarray | None = None,
                   rule: HexS2Rule | None = None) -> float:
        """∫ dA over facet set ``name`` on coordinates x (default: reference)."""
        x = self.nodes if x is None else x
        nda = facet_normals(x[self.facets[name]], rule or HexS2Rule())
        return float(np.linalg.norm(nda, axis=-1).sum())

    # ---- scikit-fem views ----------------------------------------------------------------
    def fill_quadratic(self, values: np.ndarray) -> np.ndarray:
        """Extend nodal values (N, ...) to all 27-node ``MeshHex2`` DOF locations.

        Face-centre and body-centre values are the serendipity interpolant, so a field (or
        geometry) on the 27-node mesh is exactly the 20-node one.
        """
        m2 = self._mesh2_topology
        ed = m2.dofs.element_dofs  # (27, E)
        out = np.zeros((m2.doflocs.shape[1],) + values.shape[1:])
        out[: self.n_nodes] = values
        out[ed[20:].T] = np.einsum("ja,ea...->ej...", _FILL_N, values[self.conn])
        return out

    def skfem_mesh(self, x: np.ndarray | None = None) -> MeshHex2:
        """A scikit-fem ``MeshHex2`` (quadratic geometry) on nodal coordinates x."""
        x = self.nodes if x is None else x
        return MeshHex2(doflocs=self.fill_quadratic(x).T.copy(), t=self.mesh1.t.copy())

    @cached_property
    def _mesh2_topology(self) -> MeshHex2:
        return MeshHex2.from_mesh(self.mesh1)

    def with_nodes(self, nodes: np.ndarray) -> "Specimen":
        """The same topology on new reference coordinates."""
        return Specimen(self.kind, np.asarray(nodes, float).copy(), self.conn, self.facets,
                        self.facet_elements, self.mesh1, self.lateral_faces, dict(self.dims))


_FILL_N = np.stack([ElementHexS2().lbasis(ElementHex2.doflocs[20:].T, i)[0]
                    for i in range(20)], axis=1)  # (7, 20)
assert np.allclose(ElementHex2.doflocs[:20], ElementHexS2.doflocs)


# ---------------------------------------------------------------------------------------
# construction from block-structured fine grids
# ---------------------------------------------------------------------------------------
def _merge_points(blocks: list[np.ndarray], scale: float):
    """Merge coincident points of 2-D fine-grid blocks (each (ni, nj, 2)) → (P, 2), id grids."""
    flat = np.concatenate([b.reshape(-1, 2) for b in blocks])
    key = np.round(flat / scale, 9)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    pts = flat[first]
    grids, k = [], 0
    for b in blocks:
        n = b.shape[0] * b.shape[1]
        grids.append(inv.ravel()[k:k + n].reshape(b.shape[:2]))
        k += n
    return pts, grids


def _extrude(pts2: np.ndarray, grids: list[np.ndarray], z_fine: np.ndarray):
    """Fine 3-D points and per-element (3,3,3) fine-id sub-grids from a 2-D block layout."""
    n2 = pts2.shape[0]
    pts = np.concatenate([np.column_stack([pts2, np.full(n2, z)]) for z in z_fine])
    nz = (len(z_fine) - 1) // 2
    subs = []
    for g in grids:
        ni, nj = (g.shape[0] - 1) // 2, (g.shape[1] - 1) // 2
        I, J, K = np.meshgrid(np.arange(ni), np.arange(nj), np.arange(nz), indexing="ij")
        I, J, K = I.ravel(), J.ravel(), K.ravel()
        a = np.arange(3)
        sub = (g[2 * I[:, None, None] + a[None, :, None], 2 * J[:, None, None] + a[None, None, :]]
               [:, :, :, None] + n2 * (2 * K[:, None, None, None] + a[None, None, None, :]))
        subs.append(sub)
    return pts, np.concatenate(subs)


def _build(kind: str, pts: np.ndarray, sub: np.ndarray, classify, lateral_faces, dims,
           mid_edges_straight: bool = False) -> Specimen:
    """Turn fine points and element sub-grids (E,3,3,3) into a :class:`Specimen`."""
    fine = sub[:, _REF_NODES[:, 0], _REF_NODES[:, 1], _REF_NODES[:, 2]]  # (E, 20)
    # orient every element positively (det J > 0): mirror the first reference axis if needed
    rule = HexS2Rule()
    centre = volume_geometry(pts[fine], rule).detJ.mean(axis=1)
    flip = centre < 0
    if np.any(flip):
        fine[flip] = sub[flip][:, 2 - _REF_NODES[:, 0], _REF_NODES[:, 1], _REF_NODES[:, 2]]
    vert_fine, t = np.unique(fine[:, :8], return_inverse=True)
    t = t.reshape(-1, 8)
    mesh1 = MeshHex1(pts[vert_fine].T.copy(), t.T.copy())
    conn = Dofs(mesh1, ElementHexS2()).element_dofs.T.astype(np.int64)  # (E, 20)
    nodes = np.empty((conn.max() + 1, 3))
    nodes[conn.ravel()] = pts[fine.ravel()]
    if not np.allclose(nodes[conn], pts[fine]):
        raise RuntimeError("inconsistent fine-grid numbering")  # pragma: no cover
    if mid_edges_straight:
        nodes[conn[:, 8:]] = 0.5 * nodes[conn[:, _EDGES]].sum(axis=2)
    facets, owners = _boundary_facets(mesh1, conn, nodes, classify)
    return Specimen(kind, nodes, conn, facets, owners, mesh1, tuple(lateral_faces), dims)


def _boundary_facets(mesh1: MeshHex1, conn, nodes, classify):
    bf = mesh1.boundary_facets()
    e = mesh1.f2t[0, bf]
    lf = np.argmax(mesh1.t2f[:, e] == bf[None, :], axis=0)
    fn = conn[e[:, None], facet_local_nodes()[lf]]  # (F, 8)
    rule = HexS2Rule()
    area = facet_normals(nodes[fn], rule).sum(axis=1)
    out = nodes[fn].mean(axis=1) - nodes[conn[e]].mean(axis=1)
    inward = np.einsum("fi,fi->f", area, out) < 0
    fn[inward] = fn[inward][:, _FLIP_FACET]
    names = classify(nodes[fn].mean(axis=1))
    facets, owners = {}, {}
    for name in dict.fromkeys(names):
        sel = names == name
        facets[str(name)], owners[str(name)] = fn[sel], e[sel]
    return facets, owners


def cube_mesh(size=(0.05, 0.05, 0.1), elements=(2, 2, 4)) -> Specimen:
    """Structured box [0,lx]x[0,ly]x[0,lz] of nx*ny*nz 20-node hexahedra (section 4 cube).

    Boundary sets: ``bottom`` (z=0), ``top`` (z=lz), ``x0, x1, y0, y1``.
    """
    (lx, ly, lz), (nx, ny, nz) = (map(float, size)), (map(int, elements))
    u = np.linspace(0, lx, 2 * nx + 1)
    v = np.linspace(0, ly, 2 * ny + 1)
    block = np.stack(np.meshgrid(u, v, indexing="ij"), axis=-1)
    pts2, grids = _merge_points([block], max(lx, ly))
    pts, sub = _extrude(pts2, grids, np.linspace(0, lz, 2 * nz + 1))
    tol = 1e-9 * max(lx, ly, lz)

    def classify(c):
        names = np.full(len(c), "", dtype=object)
        for name, axis, val in (("x0", 0, 0), ("x1", 0, lx), ("y0", 1, 0), ("y1", 1, ly),
                                ("bottom", 2, 0), ("top", 2, lz)):
            names[np.abs(c[:, axis] - val) < tol] = name
        return names.astype(str)

    return _build("cube", pts, sub, classify, ("x0", "x1", "y0", "y1"),
                  {"lx": lx, "ly": ly, "lz": lz, "nx": nx, "ny": ny, "nz": nz})


def cylinder_mesh(diameter=0.05, height=0.1, n_core=2, n_ring=1, n_z=4,
                  core_fraction=0.45, curved=True) -> Specimen:
    """Cylinder (axis z, base centre at the origin) as a hexahedral O-grid.

    A square core of half-side ``core_fraction * r`` with ``n_core x n_core`` elements, and
    four ring blocks of ``n_core x n_ring`` elements blending the core sides into the circle
    (linear transfinite interpolation, uniform angle on the circle); ``n_z`` layers.
    Elements: ``(n_core**2 + 4*n_core*n_ring) * n_z``.  ``curved=True`` places every node on
    the map (mid-edge nodes of the lateral surface on the circle); ``curved=False`` puts all
    mid-edge nodes at chord midpoints (a polygonal, trilinear-geometry cylinder).
    Boundary sets: ``bottom`` (z=0), ``top`` (z=height), ``lateral``.
    """
    r = 0.5 * float(diameter)
    a = core_fraction * r
    s = np.linspace(-1, 1, 2 * n_core + 1)
    t = np.linspace(0, 1, 2 * n_ring + 1)
    U, V = np.meshgrid(s, s, indexing="ij")
    blocks = [np.stack([a * U, a * V], axis=-1)]
    S, T = np.meshgrid(s, t, indexing="ij")
    inner = np.stack([np.full_like(S, a), a * S], axis=-1)
    outer = r * np.stack([np.cos(np.pi / 4 * S), np.sin(np.pi / 4 * S)], axis=-1)
    ring = (1 - T)[..., None] * inner + T[..., None] * outer
    for k in range(4):
        c, sn = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
        rot = np.array([[c, -sn], [sn, c]])
        blocks.append(ring @ rot.T)
    pts2, grids = _merge_points(blocks, r)
    pts, sub = _extrude(pts2, grids, np.linspace(0, height, 2 * n_z + 1))
    tol = 1e-9 * max(r, height)

    def classify(c):
        names = np.full(len(c), "lateral", dtype=object)
        names[np.abs(c[:, 2]) < tol] = "bottom"
        names[np.abs(c[:, 2] - height) < tol] = "top"
        return names.astype(str)

    return _build("cylinder", pts, sub, classify, ("lateral",),
                  {"diameter": 2 * r, "height": float(height), "n_core": n_core,
                   "n_ring": n_ring, "n_z": n_z}, mid_edges_straight=not curved)


def perturb_interior(spec: Specimen, amplitude: float = 0.15, seed: int = 0,
                     straight_edges: bool = True) -> Specimen:
    """Randomly move the interior nodes (boundary untouched), e.g. for patch tests.

    Each interior vertex moves by up to ``amplitude`` times its shortest incident edge in
    each direction.  Interior mid-edge nodes follow the mean of their vertices' moves; with
    ``straight_edges=True`` they are then put at their edge's midpoint (trilinear geometry
    inside), otherwise they get their own random move of half that amplitude (curved edges).
    """
    rng = np.random.default_rng(seed)
    x = spec.nodes.copy()
    mids, ends = spec.edge_nodes
    length = np.linalg.norm(x[ends[:, 0]] - x[ends[:, 1]], axis=1)
    h = np.full(spec.n_nodes, np.inf)
    np.minimum.at(h, ends[:, 0], length)
    np.minimum.at(h, ends[:, 1], length)
    interior = np.ones(spec.n_nodes, bool)
    interior[spec.boundary_nodes] = False
    verts = np.flatnonzero(interior[: spec.n_vertices])
    move = np.zeros_like(x)
    move[verts] = amplitude * h[verts, None] * rng.uniform(-1, 1, (len(verts), 3))
    x += move
    inner_edges = interior[mids]
    m, e = mids[inner_edges], ends[inner_edges]
    if straight_edges:
        x[m] = 0.5 * (x[e[:, 0]] + x[e[:, 1]])
    else:
        lm = length[inner_edges]
        x[m] += 0.5 * (move[e[:, 0]] + move[e[:, 1]])
        x[m] += 0.5 * amplitude * lm[:, None] * rng.uniform(-1, 1, (len(m), 3))
    out = spec.with_nodes(x)
    if volume_geometry(x[spec.conn], HexS2Rule(3)).detJ.min() <= 0:
        raise ValueError("perturbation too large: an element inverted")
    return out
