"""Meshes: element counts, Gauss ordering, geometry kernel vs scikit-fem, cylinder convergence."""
import numpy as np
import pytest
from skfem import Basis, ElementHexS2

from coupled.fem import HexS2Rule, cube_mesh, cylinder_mesh, perturb_interior
from coupled.fem.element import facet_normals, volume_geometry


def test_counts_and_boundary_sets():
    c = cube_mesh(size=(1.0, 2.0, 3.0), elements=(2, 3, 4))
    assert c.n_elements == 24
    assert set(c.facets) == {"bottom", "top", "x0", "x1", "y0", "y1"}
    assert len(c.facets["top"]) == 6 and len(c.facets["x0"]) == 12
    # 20-node serendipity: vertices + one node per edge
    nv = 3 * 4 * 5
    ne = 2 * 4 * 5 + 3 * 3 * 5 + 3 * 4 * 4
    assert c.n_nodes == nv + ne
    cy = cylinder_mesh(n_core=4, n_ring=3, n_z=16)
    assert cy.n_elements == 1024          # the paper's size
    assert set(cy.facets) == {"bottom", "top", "lateral"}
    assert cube_mesh(elements=(8, 8, 16)).n_elements == 1024


def test_gauss_points_2x2x2_and_skfem_agreement():
    """Our vectorized geometry kernel equals scikit-fem's Basis on a curved distorted mesh."""
    cy = perturb_interior(cylinder_mesh(n_core=2, n_ring=2, n_z=2), 0.1, seed=4,
                          straight_edges=False)
    basis = Basis(cy.skfem_mesh(), ElementHexS2(), intorder=3)
    assert basis.X.shape == (3, 8)
    rule = HexS2Rule()
    np.testing.assert_allclose(rule.X, basis.X)
    g = volume_geometry(cy.nodes[cy.conn], rule)
    np.testing.assert_allclose(g.dV, basis.dx, rtol=1e-12, atol=0)
    # global node id of local dof j in element e is conn[e, j]
    assert np.array_equal(basis.element_dofs.T, cy.conn)
    for j in (0, 7, 8, 19):
        np.testing.assert_allclose(g.dNdx[:, :, j, :].transpose(2, 0, 1),
                                   basis.basis[j][0].grad, rtol=1e-10, atol=1e-9)


def test_facets_outward_and_closed():
    for spec in (cube_mesh(elements=(2, 2, 3)), cylinder_mesh()):
        rule = HexS2Rule()
        total = sum(spec.facet_area_vector(n) for n in spec.facets)
        np.testing.assert_allclose(total, 0.0, atol=1e-15)
        a_top = spec.facet_area_vector("top")
        assert a_top[2] > 0 and abs(a_top[2] - spec.facet_area("top")) < 1e-14
        assert spec.facet_area_vector("bottom")[2] < 0
        # divergence theorem: ∫ x·n dA = 3 V over the closed surface
        flux = 0.0
        for name, f in spec.facets.items():
            xf = spec.nodes[f]
            xq = np.einsum("qa,fai->fqi", rule.Nf, xf)
            flux += np.einsum("fqi,fqi->", xq, facet_normals(xf, rule))
        assert abs(flux - 3 * spec.volume(rule=HexS2Rule(3))) < 1e-12 * spec.volume()


def test_cylinder_mid_edge_nodes_on_circle():
    cy = cylinder_mesh(diameter=0.05, height=0.1, n_core=2, n_ring=2, n_z=2)
    lat = cy.node_set("lateral")
    r = np.hypot(cy.nodes[lat, 0], cy.nodes[lat, 1])
    np.testing.assert_allclose(r, 0.025, rtol=1e-14)
    assert np.count_nonzero(lat >= cy.n_vertices) > 0   # mid-edge nodes among them


def test_cylinder_volume_and_top_area_converge():
    r, h = 0.025, 0.1
    errs_v, errs_a, errs_poly = [], [], []
    for nc, nr in ((2, 1), (4, 2), (8, 4)):
        cy = cylinder_mesh(2 * r, h, n_core=nc, n_ring=nr, n_z=2)
        errs_v.append(abs(cy.volume() / (np.pi * r * r * h) - 1))
        errs_a.append(abs(cy.facet_area("top") / (np.pi * r * r) - 1))
        poly = cylinder_mesh(2 * r, h, n_core=nc, n_ring=nr, n_z=2, curved=False)
        errs_poly.append(abs(poly.volume() / (np.pi * r * r * h) - 1))
    print("volume rel. errors", errs_v, "top area", errs_a, "polygonal", errs_poly)
    assert errs_v[0] > errs_v[1] > errs_v[2] and errs_a[0] > errs_a[1] > errs_a[2]
    assert errs_v[2] < 1e-5 and errs_a[2] < 1e-5
    # quadratic edges converge much faster than chords (O(h^4) vs O(h^2))
    assert errs_v[1] / errs_v[2] > 10 and errs_poly[1] / errs_poly[2] < 5
    assert all(c < p for c, p in zip(errs_v, errs_poly))


def test_perturbation_keeps_boundary_and_rejects_inversion():
    c = cube_mesh(elements=(3, 3, 3))
    p = perturb_interior(c, 0.2, seed=1)
    b = c.boundary_nodes
    np.testing.assert_array_equal(p.nodes[b], c.nodes[b])
    assert np.abs(p.nodes - c.nodes).max() > 0.01 * c.height
    assert abs(p.volume() - c.volume()) < 1e-15
    with pytest.raises(ValueError):
        perturb_interior(c, 3.0, seed=1)
