"""Boundary conditions of section 4: platens, confining pressure, plane strain (PBC), gravity.

A :class:`BoundaryConditions` is pure data: which displacement DOFs are prescribed and how
they move per unit of the step's prescribed top displacement, which facets carry the
confining pressure (a follower load on the current faces), and an optional body force.
The load *magnitudes* (top displacement increment, pressure) belong to the loading steps
(:class:`coupled.fem.newton.Increment`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import Specimen


@dataclass(frozen=True)
class BoundaryConditions:
    """Dirichlet data, pressure facets, body force.

    dirichlet_dofs:    (nD,) global DOF ids (3 * node + component), unique, sorted
    dirichlet_pattern: (nD,) increment of each prescribed DOF per unit prescribed load
                       (1 on the top platen's z DOFs, 0 on fixed DOFs)
    pressure_facets:   (F, 8) outward facets on which the confining pressure acts
    axial_dofs:        z DOFs of the top platen (their reaction is the axial force)
    top_facets:        facets of the top face (its area normalizes the axial force)
    body_force:        (3,) ρ b in N/m³ (eq. 1), or None for no gravity (the paper's case)
    """

    dirichlet_dofs: np.ndarray
    dirichlet_pattern: np.ndarray
    pressure_facets: np.ndarray
    axial_dofs: np.ndarray
    top_facets: np.ndarray
    body_force: np.ndarray | None = None
    description: str = ""


def _dofs(nodes: np.ndarray, comps) -> np.ndarray:
    return (3 * np.asarray(nodes)[:, None] + np.asarray(comps)[None, :]).ravel()


def _merge(groups):
    """Union of (dofs, pattern) groups; a DOF in several groups keeps the non-zero pattern."""
    dofs = np.concatenate([g[0] for g in groups])
    pat = np.concatenate([np.broadcast_to(g[1], g[0].shape) for g in groups]).astype(float)
    order = np.lexsort((-np.abs(pat), dofs))
    dofs, pat = dofs[order], pat[order]
    keep = np.r_[True, dofs[1:] != dofs[:-1]]
    return dofs[keep], pat[keep]


def _rigid_body_pins(spec: Specimen, nodes: np.ndarray):
    """x,y of the bottom node nearest the face centroid; y of a second node on its x line."""
    x = spec.nodes[nodes]
    c = x.mean(axis=0)
    pin = nodes[np.argmin(np.linalg.norm(x[:, :2] - c[:2], axis=1))]
    xp = spec.nodes[pin]
    tol = 1e-9 * spec.height
    same_y = np.abs(x[:, 1] - xp[1]) < tol
    if np.count_nonzero(same_y) > 1:
        other, comp = nodes[same_y][np.argmax(np.abs(x[same_y, 0] - xp[0]))], 1
    else:  # pragma: no cover - meshes built here always have a node line through the pin
        other, comp = nodes[np.argmax(np.abs(x[:, 1] - xp[1]))], 0
    return [(_dofs([pin], [0, 1]), 0.0), (_dofs([other], [comp]), 0.0)]


def platen_bc(spec: Specimen, top: str = "rough", bottom: str = "fixed",
              confined: tuple[str, ...] | None = None, plane_strain: bool = False,
              density: float | None = None, gravity=(0.0, 0.0, -9.81)) -> BoundaryConditions:
    """Section 4 boundary conditions.

    top:    ``"rough"`` — no lateral motion, uniform prescribed vertical displacement (paper);
            ``"smooth"`` — only the vertical displacement prescribed.
    bottom: ``"fixed"`` (paper) or ``"smooth"`` (only u_z = 0).  With both platens smooth,
            the rigid-body modes are removed by pinning x, y of the bottom node nearest the
            centroid and y of a second bottom node on the same x line (no reaction in a
            homogeneous test).
    confined: facet sets with the confining pressure; default all lateral faces, or
            ``("x0", "x1")`` with ``plane_strain``.
    plane_strain: the paper's PBC — u_y = 0 on faces y0 and y1 (cube only).
    density:  with a value, body force ρ g (``gravity``, m/s²) is applied; None = no gravity.
    """
    if top not in ("rough", "smooth") or bottom not in ("fixed", "smooth"):
        raise ValueError("top must be rough|smooth, bottom fixed|smooth")
    topn, botn = spec.node_set("top"), spec.node_set("bottom")
    groups = [(_dofs(topn, [2]), 1.0)]
    if top == "rough":
        groups.append((_dofs(topn, [0, 1]), 0.0))
    groups.append((_dofs(botn, [0, 1, 2] if bottom == "fixed" else [2]), 0.0))
    if top == "smooth" and bottom == "smooth":
        groups += _rigid_body_pins(spec, botn)
    if plane_strain:
        if not {"y0", "y1"} <= set(spec.facets):
            raise ValueError("plane strain (PBC) needs a cube specimen with y0/y1 faces")
        groups.append((_dofs(spec.node_set("y0", "y1"), [1]), 0.0))
        if confined is None:
            confined = ("x0", "x1")
    if confined is None:
        confined = spec.lateral_faces
    dofs, pat = _merge(groups)
    pf = (np.concatenate([spec.facets[n] for n in confined]) if confined
          else np.zeros((0, 8), np.int64))
    body = None if density is None else float(density) * np.asarray(gravity, float)
    desc = (f"top {top}, bottom {bottom}, pressure on {','.join(confined) or 'none'}"
            + (", plane strain y" if plane_strain else "") + (", gravity" if body is not None else ""))
    return BoundaryConditions(dofs, pat, pf, _dofs(topn, [2]), spec.facets["top"], body, desc)


def prescribed_bc(spec: Specimen, nodes: np.ndarray, values: np.ndarray,
                  pressure_faces: tuple[str, ...] = ()) -> BoundaryConditions:
    """All three components of ``nodes`` prescribed, moving by ``values`` (n,3) per unit load.

    Used for patch tests (a linear field on all boundary nodes).
    """
    nodes = np.asarray(nodes)
    dofs = _dofs(nodes, [0, 1, 2])
    pat = np.asarray(values, float).reshape(-1)
    order = np.argsort(dofs)
    pf = (np.concatenate([spec.facets[n] for n in pressure_faces]) if pressure_faces
          else np.zeros((0, 8), np.int64))
    return BoundaryConditions(dofs[order], pat[order], pf, _dofs(spec.node_set("top"), [2]),
                              spec.facets["top"], None, "prescribed nodes")
