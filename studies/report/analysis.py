"""Numbers of one run: the σ_a curve, the ε_q field and its band, rotation, two points.

Compression positive (p = −tr σ/3, ε_v = −tr ε, σ_a nominal); every function reads arrays
of a :class:`~studies.report.runs.RunData` and returns plain dicts.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from data_schema.invariants import deviatoric_stress, mean_stress, symmetric

from .runs import RunData

BAND_PERCENTILE = 80.0     # band points: ε_q above this percentile of the last field
DIFFUSE_RATIO = 2.0        # max/median ε_q below this: no band (diffuse)
ROTATION_RATIO = 1.5       # "rotation concentrated in the bands": mean |θ| inside ≥ this × rest


@dataclass
class RunReport:
    """What the report says of one run: its numbers, points, RVE snapshots and figures."""

    run: RunData
    curve: dict
    stats: dict | None = None
    band: dict | None = None
    rotation: dict | None = None
    points: dict | None = None
    hist: dict = field(default_factory=dict)
    micro: dict = field(default_factory=dict)   # which -> snapshot
    micro_step: int | None = None
    micro_note: str = ""
    principal: tuple | None = None              # mean-stress principal values, minor direction
    figures: list = field(default_factory=list)  # (caption, relative path)
    void_ratio: float | None = None             # e0 the [rve] packing reached (not the target)
    weak_void_ratio: float | None = None        # e0 the weak packing reached


def by_path(reports, path: str, weak: bool = False, shape: str = "cube"):
    """The first report of a ``path`` run (uniform or weak, of that specimen shape), or None."""
    for rr in reports:
        r = rr.run
        if r.test == path and r.weak == weak and r.shape == shape:
            return rr
    return None


def curve_measures(run: RunData) -> dict:
    """Peak, minimum and residual of the nominal σ_a curve (compression positive)."""
    ea, sa = run.res["axial_strain"], run.res["axial_stress"]
    i = int(np.argmax(sa))
    j = int(np.argmin(sa[1:]) + 1) if len(sa) > 1 else 0  # row 0 is the isotropic start
    span = np.abs(ea).max() if len(ea) else 0.0
    late = np.abs(ea) >= 0.75 * span
    return {"peak": float(sa[i]), "peak_strain": float(ea[i]), "min": float(sa[j]),
            "min_strain": float(ea[j]), "final": float(sa[-1]), "final_strain": float(ea[-1]),
            "residual": float(sa[late].mean()) if late.any() else float(sa[-1]),
            "softening": float((sa[i] - sa[-1]) / sa[i]) if sa[i] > 0 else 0.0}


def _minor_direction(test: str, n: np.ndarray) -> np.ndarray:
    """The minor principal (compressive) stress direction the band angle is measured to."""
    if test == "pbc":
        return np.array([1.0, 0.0, 0.0])      # y is the plane-strain direction
    if test == "cte":
        return np.array([0.0, 0.0, 1.0])      # σ_a is the minor stress in extension
    h = np.array([n[0], n[1], 0.0])           # CTC: lateral, in the band's dip plane
    return h / np.linalg.norm(h) if np.linalg.norm(h) > 1e-12 else np.array([1.0, 0.0, 0.0])


def fit_band(xyz: np.ndarray, eps_q: np.ndarray, test: str, percentile: float = BAND_PERCENTILE,
             diffuse_ratio: float = DIFFUSE_RATIO, points: int | None = None) -> dict:
    """Shear-band plane from the points with ε_q above ``percentile`` (or the ``points``
    highest): weighted PCA.

    The band's centre is the ε_q-weighted mean of those points, its normal the direction of
    least weighted variance. Angles (degrees): ``dip`` between the plane and the horizontal;
    ``angle_to_minor`` between the plane and the minor principal (compressive) stress
    direction: the lateral direction in the band's dip plane for CTC, x for PBC (y is the
    plane-strain direction), vertical for CTE (σ_a is the minor stress in extension, as the
    paper's Fig. 12 measures it). ``planarity`` = λ_min/λ_mid (0: a plane; 1: no plane).
    ``diffuse``: max/median ε_q below ``diffuse_ratio`` (no band). Fewer than 4 points above
    the percentile define no plane: the angles are then NaN.
    """
    xyz, e = np.asarray(xyz, float), np.asarray(eps_q, float)
    if points is not None:
        sel = np.zeros(len(e), bool)
        sel[np.argsort(-e, kind="stable")[:points]] = True
        thr = float(e[sel].min())
    else:
        thr = np.percentile(e, percentile)
        sel = e > thr
        if sel.sum() < 3:
            sel = e >= thr
    w, X = e[sel], xyz[sel]
    w = w if w.sum() > 0 else np.ones_like(w)
    c = (w[:, None] * X).sum(0) / w.sum()
    d = X - c
    C = np.einsum("n,ni,nj->ij", w, d, d) / w.sum()
    lam, V = np.linalg.eigh(C)
    n = V[:, 0] * (1 if V[2, 0] >= 0 else -1)
    dip = float(np.degrees(np.arccos(np.clip(abs(n[2]), 0, 1))))
    minor = _minor_direction(test, n)
    to_minor = float(np.degrees(np.arcsin(np.clip(abs(n @ minor), 0, 1))))
    med = float(np.median(e))
    ratio = float(e.max() / med) if med > 0 else float("inf")
    lam = np.clip(lam, 0.0, None)
    planarity = float(lam[0] / lam[1]) if lam[1] > 0 else 1.0
    if sel.sum() < 4:
        dip = to_minor = planarity = float("nan")
    return {"normal": n, "centre": c, "dip": dip, "angle_to_minor": to_minor,
            "minor_direction": minor, "planarity": planarity,
            "n_points": int(sel.sum()), "selected": sel, "threshold": float(thr),
            "max_over_median": ratio,
            "diffuse": bool(ratio < diffuse_ratio)}


def eps_q_stats(e: np.ndarray, xyz: np.ndarray) -> dict:
    """Percentiles of the ε_q field (eq. 8) and where its maximum is."""
    q = np.percentile(e, [20, 50, 80])
    i = int(np.argmax(e))
    return {"min": float(e.min()), "p20": float(q[0]), "median": float(q[1]),
            "mean": float(e.mean()), "p80": float(q[2]), "max": float(e.max()),
            "max_at": xyz[i], "max_gp": i,
            "max_over_median": float(e.max() / q[1]) if q[1] > 0 else float("inf")}


def rotation_contrast(run: RunData) -> dict | None:
    """Mean |θ| (eq. 16) at the top-20 % ε_q points against the rest, last output step."""
    rot, e = run.field("mean_rotation"), run.field("eps_q")
    if rot is None or e is None:
        return None
    mag = np.linalg.norm(rot, axis=1)
    band = e > np.percentile(e, BAND_PERCENTILE)
    if band.all() or not band.any():
        return None
    a, b = float(mag[band].mean()), float(mag[~band].mean())
    return {"inside": a, "rest": b, "ratio": a / b if b > 0 else float("inf"),
            "max": float(mag.max())}


def principal_stresses(stress: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal values of the mean Gauss-point stress (compression positive, ascending:
    minor first) and the minor direction, signed so that its largest component is positive."""
    w, v = np.linalg.eigh(-symmetric(stress.mean(axis=0)))
    return w, v[:, 0] * np.sign(v[np.argmax(np.abs(v[:, 0])), 0])


def pick_points(run: RunData) -> dict:
    """"inside" = max ε_q and "outside" = min ε_q at the last output step, both among the
    Gauss points away from the platens (not in the element layers touching them)."""
    from coupled.run import element_layers
    e = run.field("eps_q")
    nz = run.scene.specimen.elements[2]
    layers = np.repeat(element_layers(run.spec, nz), 8)
    away = ~np.isin(layers, [0, nz - 1]) if nz >= 3 else np.ones(len(e), bool)
    ids = np.flatnonzero(away)
    inside = int(ids[np.argmax(e[ids])])
    outside = int(ids[np.argmin(e[ids])])
    return {"inside": inside, "outside": outside, "away_from_platens": nz >= 3,
            "xyz": run.gauss_xyz(0)}


def point_histories(run: RunData, gp: int) -> dict:
    """ε_v, ε_q, p, q (eqs. 7–8, compression positive) and F_a (eq. 15) of Gauss point gp
    at the output steps."""
    out = {"axial_strain": run.output_strain()}
    r = run.res
    if "field_eps_v" in r:
        out["eps_v"] = r["field_eps_v"][:, gp]
    if "field_eps_q" in r:
        out["eps_q"] = r["field_eps_q"][:, gp]
    if "field_stress" in r:
        s = r["field_stress"][:, gp]
        out["p"], out["q"] = mean_stress(s), deviatoric_stress(s)
    if "field_fabric_anisotropy" in r:
        out["F_a"] = r["field_fabric_anisotropy"][:, gp]
    return out
