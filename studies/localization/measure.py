"""The shear band of one run, measured from the ε_q field of its last output step.

In 3D: :func:`studies.ensemble.band_geometry` (the plane of
:func:`studies.report.analysis.fit_band` through the top-20 % ε_q Gauss points, its angle to
the minor principal stress direction, its width √(12 λ) from the ε_q-weighted variance λ of
those points' distance to the plane, and what one Gauss point more or fewer in the band
changes them by: the resolution the mesh gives them).

On three planes, as the paper's Fig. 12: the x–z surface plane (the y = 0 face), the y–z
surface plane (the x = 0 face) and the vertical diagonal plane through the corners (0, 0) and
(l_x, l_y) (the diagonal slice x = y of the run's own contour figure). A plane's **slab** is
the Gauss points within half an element layer of it in the reference configuration (at a
face: the one Gauss layer beside it; the diagonal: ±h/2), taken at their deformed in-plane
positions (s, z), s the horizontal coordinate along the plane. The band's trace is a line
fitted in-plane the same way: fit_band's selection of the top-20 % ε_q points of the slab
(and its diffuse verdict, max/median ε_q < 2), their ε_q-weighted principal axes in (s, z),
the normal the least one; its angle to the in-plane minor principal stress direction
(horizontal for CTC and PBC, vertical for CTE, as :func:`fit_band`), its width as above, and
the same one-point-more-or-fewer resolution.

The width reported is the full width at half maximum of the ε_q profile across the band
(:func:`profile_width`); the selection's √(12 λ) is kept beside it, but the top-20 %
selection bounds it (near one element whatever the band). :func:`band_history` measures the
band at every output step, not only the last.

Beside the angle and width: the mean ε_q (and ε_v) inside the band (the selected points) and
outside (the rest), with the same resolution; widths in element sizes h (the mean element
edge of the mesh). Conjugate bands (an X, as in the paper's plane strain) are looked for by
a two-plane fit of the band points (:func:`two_planes`).

Compression positive (ε_v = −tr ε), angles in degrees.
"""
from __future__ import annotations

import math

import numpy as np

PLANES = ("xz", "yz", "diagonal")
PLANE_LABEL = {"xz": "x–z surface plane (y = 0 face)",
               "yz": "y–z surface plane (x = 0 face)",
               "diagonal": "vertical diagonal plane (through (0, 0) and (l_x, l_y))"}
# two-plane fit: what makes the band points two conjugate planes (an X) rather than one
CONJUGATE_MIN_SHARE = 0.25     # each plane holds at least this share of the band's ε_q
CONJUGATE_DIP = (15.0, 75.0)   # each plane's dip from the horizontal within this range
CONJUGATE_DIP_DIFF = 15.0      # the two dips differ by at most this (degrees)
# the two planes' residual at most this × the one plane's, each plane planar: a synthetic X
# on the 4 x 4 x 8 Gauss points, with noise up to 10 % of the band's ε_q, leaves ≤ 0.07 and
# λ_min/λ_mid ≤ 0.044; what fooled looser bounds: two parallel strips (0.22), one band's
# horizontal trace (0.38), uniform noise (0.31, λ ratio 0.06-0.12)
CONJUGATE_GAIN = 0.15
PLANAR = 0.1                   # a cluster is planar when λ_min/λ_mid (2D: λ_min/λ_max) ≤ this
IN_PLANE_Y = 0.35              # a plane contains the y axis when |n_y| ≤ this (~20°)


# ----------------------------------------------------------------------------- geometry
def reference_gauss_xyz(run) -> np.ndarray:
    """Gauss points (G, 3) in the reference (undeformed) mesh."""
    from studies.report.runs import gauss_coordinates
    return gauss_coordinates(run.spec, run.spec.nodes)


def element_edges(run) -> np.ndarray:
    """(h_x, h_y, h_z) of the cube mesh: its extent over its elements per direction."""
    n = run.spec.nodes
    return (n.max(0) - n.min(0)) / np.asarray(run.scene.specimen.elements, float)


def element_size(run) -> float:
    """The mean element edge h (the cube root of an element's volume)."""
    return float(np.prod(element_edges(run)) ** (1 / 3))


def slab(name: str, xyz0: np.ndarray, xyz: np.ndarray, lo, hi, h) -> dict:
    """The Gauss points of plane ``name`` (within half an element layer of it in the
    reference coordinates ``xyz0``) and their deformed in-plane coordinates (s, z) from
    ``xyz``: {"ids", "s", "z", "axis" (the 3D direction of s), "normal"}."""
    lo, hi, h = (np.asarray(v, float) for v in (lo, hi, h))
    if name == "xz":
        ids = np.flatnonzero(xyz0[:, 1] - lo[1] <= h[1] / 2)
        axis, normal = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    elif name == "yz":
        ids = np.flatnonzero(xyz0[:, 0] - lo[0] <= h[0] / 2)
        axis, normal = np.array([0, 1.0, 0]), np.array([1.0, 0, 0])
    elif name == "diagonal":
        d = (hi - lo)[:2] / np.linalg.norm((hi - lo)[:2])
        axis, normal = np.array([d[0], d[1], 0.0]), np.array([-d[1], d[0], 0.0])
        dist = np.abs((xyz0 - lo) @ normal)
        ids = np.flatnonzero(dist <= 0.5 * min(h[0], h[1]) + 1e-12)
    else:
        raise ValueError(f"plane must be one of {PLANES}, got {name!r}")
    s = (xyz[ids] - lo) @ axis
    return {"name": name, "ids": ids, "s": s, "z": xyz[ids, 2], "axis": axis,
            "normal": normal}


# ----------------------------------------------------------------------- in-plane line fit
def _embedded(s, z) -> np.ndarray:
    return np.stack([s, np.zeros_like(s), z], axis=1)


def thickness_variance(xyz, eps_q, fit) -> float:
    """ε_q-weighted variance of the band points' (``fit["selected"]``) distance to the
    fitted plane (a uniform slab of width w has w²/12): band_geometry's width rule, for a
    line of a plane's slab (band_geometry itself serves the 3D plane)."""
    sel = fit["selected"]
    if sel.sum() < 4:
        return float("nan")
    d = (np.asarray(xyz)[sel] - fit["centre"]) @ fit["normal"]
    w = np.asarray(eps_q)[sel]
    return float((w * d * d).sum() / w.sum())


PROFILE_BIN = 0.25      # of an element size h: the bins of |d| of the ε_q profile
PROFILE_REACH = 3.0     # h: a profile still above its half level there is "wider than 6 h"


def profile_width(X, eps_q, centre, normal, h: float, others=()) -> float:
    """The band's full width at half maximum across it (m): the mean ε_q in bins of the
    distance |d| to the plane (``centre``, ``normal``) of all points ``X`` (n, d), from the
    peak within h/2 of the plane down to the profile's floor (its lowest bin within
    ``PROFILE_REACH`` h); linearly between bin centres. Points
    nearer another band's plane (``others``: (centre, normal) pairs, the other arm of an X)
    are left out. Unlike the selection's width (√(12 λ) of the top-20 % points, bounded by
    the selection itself) it reads the field around the band: a top hat of width w gives w,
    a Gaussian of standard deviation σ 2.35 σ. NaN when the profile does not fall to its
    half level within ``PROFILE_REACH`` h."""
    X, e = np.asarray(X, float), np.asarray(eps_q, float)
    d = np.abs((X - np.asarray(centre, float)) @ np.asarray(normal, float))
    keep = np.ones(len(X), bool)
    for c, n in others:
        keep &= d <= np.abs((X - np.asarray(c, float)) @ np.asarray(n, float))
    d, e = d[keep], e[keep]
    edges = np.arange(0.0, PROFILE_REACH + 1e-9, PROFILE_BIN) * h
    idx = np.digitize(d, edges) - 1
    mids, means = [], []
    for k in range(len(edges) - 1):
        m = idx == k
        if m.any():
            mids.append(0.5 * (edges[k] + edges[k + 1]))
            means.append(float(e[m].mean()))
    if len(means) < 2:
        return float("nan")
    # the peak within half an element of the plane (a fit a little off the ridge), the
    # floor the profile's lowest bin: a band holding most points leaves no median outside it
    top = int(np.argmax(means[:2]))
    half = 0.5 * (means[top] + min(means))
    for k in range(top + 1, len(means)):
        if means[k] < half:
            f = (means[k - 1] - half) / (means[k - 1] - means[k])
            return 2.0 * (mids[k - 1] + f * (mids[k] - mids[k - 1]))
    return float("nan")


def fit_line(s, z, eps_q, test: str, points: int | None = None) -> dict:
    """The band's trace on a plane: fit_band's selection (top-20 % ε_q, or the ``points``
    highest) and diffuse verdict, a line through their ε_q-weighted centre along their
    principal axis in (s, z). ``angle_to_minor``: to the horizontal (CTC, PBC) or the
    vertical (CTE), as fit_band measures it; ``dip`` from the horizontal; the width
    √(12 λ) of the ε_q-weighted distances of the selected points to the line."""
    from studies.report.analysis import fit_band
    P = _embedded(np.asarray(s, float), np.asarray(z, float))
    e = np.asarray(eps_q, float)
    fit = fit_band(P, e, "cte" if test == "cte" else "ctc", points=points)
    sel = fit["selected"]
    w = e[sel] if e[sel].sum() > 0 else np.ones(int(sel.sum()))
    X = P[sel][:, [0, 2]]
    c = (w[:, None] * X).sum(0) / w.sum()
    C = np.einsum("n,ni,nj->ij", w, X - c, X - c) / w.sum()
    lam, V = np.linalg.eigh(C)
    n2 = V[:, 0] * (1 if V[1, 0] >= 0 else -1)
    normal = np.array([n2[0], 0.0, n2[1]])
    dip = float(np.degrees(np.arccos(np.clip(abs(n2[1]), 0, 1))))
    to_minor = 90.0 - dip if test == "cte" else dip
    line = {"normal": normal, "centre": np.array([c[0], 0.0, c[1]]), "selected": sel}
    lam = np.clip(lam, 0, None)
    width = math.sqrt(12 * thickness_variance(P, e, line))
    if sel.sum() < 4:
        dip = to_minor = width = float("nan")
    return {**fit, "normal": normal, "centre": line["centre"], "dip": dip,
            "angle_to_minor": to_minor, "width": width,
            "planarity": float(lam[0] / lam[1]) if lam[1] > 0 else 1.0,
            "residual": float(lam[0])}


def _in_out(values, sel) -> tuple[float, float]:
    v = np.asarray(values, float)
    inside = float(v[sel].mean()) if sel.any() else float("nan")
    outside = float(v[~sel].mean()) if (~sel).any() else float("nan")
    return inside, outside


def _resolved(fit_n, e, n_total: int, extra: dict, key_fns: dict) -> dict:
    """Each quantity of the fit to the default selection and half the difference of its
    fits to one point more and one fewer (NaN below 5 points or at all of them)."""
    base = fit_n(None)
    n = base["n_points"]
    out = {k: fn(base) for k, fn in key_fns.items()}
    steps = {k: float("nan") for k in key_fns}
    if 5 <= n < n_total:
        lo, hi = fit_n(n - 1), fit_n(n + 1)
        steps = {k: abs(fn(hi) - fn(lo)) / 2 for k, fn in key_fns.items()}
    out.update({f"{k}_step": v for k, v in steps.items()})
    out.update(extra(base))
    return out


def _quantities(e, ev, h):
    """The quantities every band measurement reports, as functions of a fit."""
    fns = {"angle": lambda f: f["angle_to_minor"],
           "width": lambda f: f["width"],
           "eps_q_in": lambda f: _in_out(e, f["selected"])[0],
           "eps_q_out": lambda f: _in_out(e, f["selected"])[1]}
    if ev is not None:
        fns["eps_v_in"] = lambda f: _in_out(ev, f["selected"])[0]
        fns["eps_v_out"] = lambda f: _in_out(ev, f["selected"])[1]
    return fns


def _finish(m: dict, h: float) -> dict:
    m["width_el"] = m["width"] / h
    m["width_el_step"] = m["width_step"] / h
    m["fwhm_el"] = m["fwhm"] / h
    return m


def plane_band(sl: dict, e, ev, test: str, h: float) -> dict:
    """The band's trace on the slab ``sl``: angle, width (m and element sizes), ε_q (ε_v)
    inside and outside, each with its one-point resolution (``*_step``), and the fit."""
    e_s = np.asarray(e, float)[sl["ids"]]
    ev_s = None if ev is None else np.asarray(ev, float)[sl["ids"]]

    def fit_n(points):
        return fit_line(sl["s"], sl["z"], e_s, test, points=points)

    def extra(f):
        return {"dip": f["dip"], "planarity": f["planarity"], "diffuse": f["diffuse"],
                "max_over_median": f["max_over_median"], "n_points": f["n_points"],
                "threshold": f["threshold"], "n_slab": len(sl["ids"]),
                "normal_sz": [float(f["normal"][0]), float(f["normal"][2])],
                "centre_sz": [float(f["centre"][0]), float(f["centre"][2])],
                "selected_ids": [int(i) for i in sl["ids"][f["selected"]]],
                "fwhm": profile_width(_embedded(sl["s"], sl["z"]), e_s, f["centre"],
                                      f["normal"], h)}
    return _finish(_resolved(fit_n, e_s, len(e_s), extra, _quantities(e_s, ev_s, h)), h)


def band_3d(xyz, e, ev, test: str, h: float) -> dict:
    """The band plane in 3D: band_geometry's angle and width with their resolution, the
    fit's dip, planarity and diffuse verdict, ε_q (ε_v) inside and outside."""
    from studies.ensemble import band_geometry
    from studies.report.analysis import fit_band
    e = np.asarray(e, float)
    geo = band_geometry(xyz, e, test)

    def fit_n(points):
        f = fit_band(xyz, e, test, points=points)
        return {**f, "width": float("nan")}   # the width: band_geometry's, below

    q = _quantities(e, ev, h)
    q.pop("width")

    def extra(f):
        return {"dip": f["dip"], "planarity": f["planarity"], "diffuse": f["diffuse"],
                "max_over_median": f["max_over_median"], "n_points": f["n_points"],
                "threshold": f["threshold"], "normal": [float(x) for x in f["normal"]],
                "centre": [float(x) for x in f["centre"]],
                "minor_direction": [float(x) for x in f["minor_direction"]],
                "fwhm": profile_width(xyz, e, f["centre"], f["normal"], h)}
    out = _resolved(fit_n, e, len(e), extra, q)
    # band_geometry is the reference of the angle and width and their resolution
    out.update({"angle": geo["angle"], "angle_step": geo["angle_step"],
                "width": geo["width"], "width_step": geo["width_step"]})
    return _finish(out, h)


# -------------------------------------------------------------------- conjugate bands
def two_planes(X, w, normals, iters: int = 30, centres=None) -> dict:
    """Two planes (lines in 2D) fitted to points ``X`` (n, d) with weights ``w``: each point
    to the nearer plane, each plane through its points' weighted centre along their least
    principal axis, from the starting ``normals``; the weighted mean squared distance to the
    nearer plane (``residual``), per plane its normal, share of the weight and planarity."""
    X, w = np.asarray(X, float), np.asarray(w, float)
    c0 = (w[:, None] * X).sum(0) / w.sum()
    centres = [c0, c0] if centres is None else [np.asarray(c, float) for c in centres]
    planes = [(c, np.asarray(n, float) / np.linalg.norm(n)) for c, n in zip(centres, normals)]
    lab = np.zeros(len(X), int)
    for _ in range(iters):
        dist = np.stack([np.abs((X - c) @ n) for c, n in planes], axis=1)
        new = np.argmin(dist, axis=1)
        fitted = []
        for k, (c, n) in enumerate(planes):
            m = new == k
            if w[m].sum() <= 0 or m.sum() < X.shape[1]:
                fitted.append((c, n, np.ones(X.shape[1])))
                continue
            ck = (w[m, None] * X[m]).sum(0) / w[m].sum()
            C = np.einsum("n,ni,nj->ij", w[m], X[m] - ck, X[m] - ck) / w[m].sum()
            lam, V = np.linalg.eigh(C)
            nk = V[:, 0] * (1 if V[-1, 0] >= 0 else -1)
            fitted.append((ck, nk, np.clip(lam, 0, None)))
        planes = [(c, n) for c, n, _ in fitted]
        if np.array_equal(new, lab) and _ > 0:
            break
        lab = new
    dist = np.stack([np.abs((X - c) @ n) for c, n in planes], axis=1)
    res = float((w * dist.min(axis=1) ** 2).sum() / w.sum())
    out = []
    for k, ((c, n), (_, _, lam)) in enumerate(zip(planes, fitted)):
        m = lab == k
        out.append({"normal": [float(x) for x in n], "centre": [float(x) for x in c],
                    "share": float(w[m].sum() / w.sum()), "points": int(m.sum()),
                    "planarity": float(lam[0] / lam[1]) if lam[1] > 0 else 1.0,
                    # each band's own thickness (width_variance's rule on its points): the
                    # one-plane width of an X is the X's spread, no band's
                    "width": float(math.sqrt(12.0 * lam[0])),
                    "dip": float(np.degrees(np.arccos(np.clip(abs(n[-1]), 0, 1))))})
    return {"planes": out, "residual": res, "labels": lab}


def conjugate_bands(points, e, test: str) -> dict:
    """Are the band points two conjugate planes (an X, in 3D each plane containing the y
    axis) rather than one? ``points``: (n, 3) Gauss points, or (n, 2) in-plane (s, z) of a
    slab (lines). The top-20 % ε_q points (fit_band's selection) fitted by two planes started
    at dips ±45° towards ±x (±s); conjugate when each plane holds ≥ 25 % of the band's ε_q,
    both dip 15–75° to opposite sides within 15° of each other, both are planar (λ_min/λ_mid ≤ 0.1; a line: λ_min/λ_max), in 3D contain y
    (|n_y| ≤ 0.35), and together they leave at most 0.15 of the one plane's residual."""
    from studies.report.analysis import fit_band
    X, e = np.asarray(points, float), np.asarray(e, float)
    r = math.radians(45)
    if X.shape[1] == 2:
        one = fit_line(X[:, 0], X[:, 1], e, test)
        centre, normal = one["centre"][[0, 2]], one["normal"][[0, 2]]
        starts = [(math.sin(r), math.cos(r)), (-math.sin(r), math.cos(r))]
    else:
        one = fit_band(X, e, test)
        centre, normal = one["centre"], one["normal"]
        starts = [(math.sin(r), 0, math.cos(r)), (-math.sin(r), 0, math.cos(r))]
    sel = one["selected"]
    P, w = X[sel], e[sel]
    if sel.sum() < 8:
        return {"conjugate": False, "why": "fewer than 8 band points", "planes": []}
    fit = two_planes(P, w, starts)
    d = (P - centre) @ normal
    one_res = float((w * d * d).sum() / w.sum())
    p1, p2 = fit["planes"]
    opposite = p1["normal"][0] * p1["normal"][-1] * p2["normal"][0] * p2["normal"][-1] < 0
    checks = {
        "shares": min(p1["share"], p2["share"]) >= CONJUGATE_MIN_SHARE,
        "dips": all(CONJUGATE_DIP[0] <= p["dip"] <= CONJUGATE_DIP[1] for p in (p1, p2)),
        "opposite": bool(opposite),
        "symmetric": abs(p1["dip"] - p2["dip"]) <= CONJUGATE_DIP_DIFF,
        "planar": all(p["planarity"] <= PLANAR for p in (p1, p2)),
        "gain": fit["residual"] <= CONJUGATE_GAIN * one_res,
    }
    if X.shape[1] == 3:
        checks["contain_y"] = all(abs(p["normal"][1]) <= IN_PLANE_Y for p in (p1, p2))
    for p in (p1, p2):
        p["angle"] = _angle_to_minor(p["dip"], test)
    par = _parallel_bands(P, w, centre, normal, one_res, test)
    conj = all(checks.values())
    return {"conjugate": conj, "parallel": bool(par["parallel"] and not conj),
            "parallel_planes": par["planes"], "checks": checks,
            "why": ", ".join(k for k, v in checks.items() if not v) or "all checks pass",
            "planes": [p1, p2], "residual_two": fit["residual"], "residual_one": one_res,
            "angle": 0.5 * (p1["angle"] + p2["angle"])}


def _angle_to_minor(dip: float, test: str) -> float:
    """A plane's angle to the minor principal stress direction from its dip from the
    horizontal: the dip itself in CTC and PBC (minor horizontal), 90° − dip in CTE."""
    return 90.0 - dip if test == "cte" else dip


ARMS_LABEL = {"conjugate": "conjugate bands", "parallel": "two parallel traces"}


def arms(c: dict, parallel: bool = True) -> tuple[str | None, list]:
    """The two bands a conjugate check ``c`` found: ("conjugate", its planes) for an X,
    ("parallel", the two parallel traces) when ``parallel`` and the check found them, else
    (None, [])."""
    if c.get("conjugate"):
        return "conjugate", c["planes"]
    if parallel and c.get("parallel"):
        return "parallel", c["parallel_planes"]
    return None, []


def _arm_widths(c: dict, X, e, h: float) -> dict:
    """Each band of the conjugate check ``c`` (both fits: the X's and the parallel one) with
    its selection width and its FWHM (from the points ``X`` with ε_q ``e`` nearer its own
    plane than the other's), in m and element sizes ``h``; ``c`` returned."""
    for pair in (c["planes"], c.get("parallel_planes") or []):
        for k, band in enumerate(pair):
            other = pair[1 - k]
            band["width_el"] = band["width"] / h
            band["fwhm"] = profile_width(X, e, band["centre"], band["normal"], h,
                                         others=[(other["centre"], other["normal"])])
            band["fwhm_el"] = band["fwhm"] / h
    return c


def _parallel_bands(P, w, centre, normal, one_res: float, test: str) -> dict:
    """Two parallel planar bands (lines) among the band points ``P``: what a face cut across
    an X shows (PBC's y–z face, where each arm, containing y, leaves a horizontal trace), and
    what one plane's fit joins by a line across them. Started perpendicular to the one fit's
    line (its largest in-plane axis: the direction joining the two) at the centres of the
    points on either side; parallel when each holds ≥ 25 % of the ε_q, both are planar,
    their dips differ ≤ 15° and they leave ≤ 0.15 of the one plane's residual."""
    d = P - centre
    C = np.einsum("n,ni,nj->ij", w, d, d) / w.sum()
    along = np.linalg.eigh(C)[1][:, -1]     # the one fit's longest axis
    side = d @ along > 0
    if side.sum() < 3 or (~side).sum() < 3:
        return {"parallel": False, "planes": []}
    cs = [(w[m, None] * P[m]).sum(0) / w[m].sum() for m in (side, ~side)]
    fit = two_planes(P, w, [along, along], centres=cs)
    p1, p2 = fit["planes"]
    for p in (p1, p2):
        p["angle"] = _angle_to_minor(p["dip"], test)
    ok = (min(p1["share"], p2["share"]) >= CONJUGATE_MIN_SHARE
          and all(p["planarity"] <= PLANAR for p in (p1, p2))
          and abs(p1["dip"] - p2["dip"]) <= CONJUGATE_DIP_DIFF
          and fit["residual"] <= CONJUGATE_GAIN * one_res)
    return {"parallel": bool(ok), "planes": [p1, p2], "residual": fit["residual"]}


def band_angle(m: dict, plane: str | None = None) -> tuple[float, float, bool]:
    """The band's angle to the minor principal stress direction of a measurement ``m`` (in
    3D, or on ``plane``), its resolution and whether it is a conjugate pair's: the mean of the
    two planes of an X (a single plane fitted to an X is their mean plane, no band's), else
    the single fit."""
    b = m["band"] if plane is None else m["planes"].get(plane)
    if b is None:
        return float("nan"), float("nan"), False
    c = b.get("conjugate") if plane is not None else m.get("conjugate")
    if c and c.get("conjugate"):
        return float(c["angle"]), float(b["angle_step"]), True
    return float(b["angle"]), float(b["angle_step"]), False


# ------------------------------------------------------------------------- the whole run
def measure_field(xyz, xyz0, e, ev, test: str, lo, hi, edges) -> dict:
    """The band of one ε_q field ``e`` (ε_v ``ev`` or None) at the Gauss points ``xyz``
    (deformed; ``xyz0`` reference) of a cube mesh of bounds ``lo``, ``hi`` and element edges
    ``edges``: the 3D band, each plane's trace (each with its conjugate-pair check), and
    the 3D conjugate-pair check."""
    e = np.asarray(e, float)
    h = float(np.prod(edges) ** (1 / 3))
    planes = {}
    for name in PLANES:
        sl = slab(name, xyz0, xyz, lo, hi, edges)
        if len(sl["ids"]) < 4:
            planes[name] = None
            continue
        sz, e_s = np.stack([sl["s"], sl["z"]], axis=1), e[sl["ids"]]
        planes[name] = plane_band(sl, e, ev, test, h)
        planes[name]["conjugate"] = _arm_widths(conjugate_bands(sz, e_s, test), sz, e_s, h)
    return _jsonable({"element_size": h, "band": band_3d(xyz, e, ev, test, h),
                      "planes": planes,
                      "conjugate": _arm_widths(conjugate_bands(xyz, e, test), xyz, e, h)})


def measure_run(run) -> dict | None:
    """Everything the localization study measures of one run at its last output step (None
    without an ε_q field): the curve, the 3D band, each plane's trace, conjugate bands, the
    tracked points' histories. Plain JSON-able values."""
    from studies.report.analysis import (curve_measures, eps_q_stats, pick_points,
                                         point_histories)
    if not run.has_fields or run.field("eps_q") is None:
        return None
    e = np.asarray(run.field("eps_q"), float)
    xyz = run.gauss_xyz()
    nodes = run.spec.nodes
    fields = measure_field(xyz, reference_gauss_xyz(run), e, run.field("eps_v"), run.test,
                           nodes.min(0), nodes.max(0), element_edges(run))
    pts = pick_points(run)
    hist = {w: point_histories(run, pts[w]) for w in ("inside", "outside")}
    points = {w: {"gp": int(pts[w]), "xyz": [float(x) for x in pts["xyz"][pts[w]]],
                  "eps_q": float(hist[w]["eps_q"][-1]) if "eps_q" in hist[w] else None,
                  "eps_v": float(hist[w]["eps_v"][-1]) if "eps_v" in hist[w] else None,
                  "q_peak": float(np.max(hist[w]["q"])) if "q" in hist[w] else None,
                  "q_final": float(hist[w]["q"][-1]) if "q" in hist[w] else None}
              for w in ("inside", "outside")}
    points["away_from_platens"] = bool(pts["away_from_platens"])
    return _jsonable({
        "run": run.label, "test": run.test, "weak": run.weak,
        "elements": [int(x) for x in run.scene.specimen.elements],
        "size": [float(x) for x in run.scene.specimen.size],
        "step": int(run.out_steps[-1]), "axial_strain": float(run.output_strain()[-1]),
        "completed": run.completed, "curve": curve_measures(run),
        "eps_q": eps_q_stats(e, xyz), **fields, "points": points})


def band_history(run) -> list[dict]:
    """The band at every output step of ``run``: ε_a, the 3D band's angle and FWHM (each
    arm's, when the band points are a conjugate pair), ε_q max/median and in/out of the band.
    How the band forms and settles (the paper measures it at the end only)."""
    if run.field("eps_q") is None:
        return []
    h = element_size(run)
    rows = []
    for k, (step, ea) in enumerate(zip(run.out_steps, run.output_strain())):
        e = np.asarray(run.field("eps_q", k), float)
        if not np.any(e > 0):   # the initial state: no deformation, no band
            continue
        xyz = run.gauss_xyz(k)
        b = band_3d(xyz, e, None, run.test, h)
        _, x = arms(_arm_widths(conjugate_bands(xyz, e, run.test), xyz, e, h), parallel=False)
        rows.append({"step": int(step), "axial_strain": float(ea), "angle": b["angle"],
                     "fwhm_el": b["fwhm_el"], "diffuse": b["diffuse"],
                     "max_over_median": b["max_over_median"], "eps_q_in": b["eps_q_in"],
                     "eps_q_out": b["eps_q_out"],
                     "conjugate": [{"angle": a["angle"], "fwhm_el": a["fwhm_el"]} for a in x]})
    return _jsonable(rows)


def _jsonable(d):
    if isinstance(d, dict):
        return {k: _jsonable(v) for k, v in d.items() if k != "labels"}
    if isinstance(d, (list, tuple)):
        return [_jsonable(v) for v in d]
    if isinstance(d, (np.floating, np.integer, np.bool_)):
        return d.item()
    if isinstance(d, np.ndarray):
        return d.tolist()
    return d
