"""Synthetic bands on a mesh's own Gauss points: what the band measurement reads of a known
plane, and its error over many planes (docs/localization.md, "How good the fit is").

    .venv/bin/python -m studies.localization.synthetic [--elements 4 4 8] [--trials 60]

The field: ε_q = 0.02 + 0.3·exp(−d²/2σ²) at the Gauss points, d the distance to the plane,
σ = width/2.5 (a smooth profile, as a field interpolated from RVE responses), or a top hat of
the width (``profile="hat"``, for the width). The planes: dip uniform in 20–70°, azimuth
uniform, through the centre ± 4 mm, widths 0.8–1.8 element edges.
"""
from __future__ import annotations

import math

import numpy as np


def unit(dip: float, azimuth: float) -> np.ndarray:
    """The normal of a plane dipping ``dip`` degrees from the horizontal towards the
    horizontal direction at ``azimuth`` degrees from +x."""
    d, a = math.radians(dip), math.radians(azimuth)
    return np.array([math.sin(d) * math.cos(a), math.sin(d) * math.sin(a), math.cos(d)])


def band_field(xyz, normal, width: float, centre, profile: str = "gauss") -> np.ndarray:
    """ε_q of a band of ``width`` (m) about the plane through ``centre`` with ``normal``."""
    d = (np.asarray(xyz, float) - centre) @ normal
    if profile == "hat":   # the tiny slope orders the ties by the distance to the plane
        return 0.02 + 0.3 * (np.abs(d) < width / 2) + 1e-3 * np.exp(-(d / 0.01) ** 2)
    return 0.02 + 0.3 * np.exp(-0.5 * (d / (width / 2.5)) ** 2)


def trace(normal, axis) -> tuple[float, float]:
    """The plane's trace on a vertical plane of horizontal direction ``axis``: its angle to
    the horizontal (degrees) and the factor f of its in-plane width (= width / f)."""
    a, b = abs(float(normal @ axis)), abs(float(normal[2]))
    return math.degrees(math.atan2(a, b)), math.hypot(a, b)


def cube_gauss_points(elements=(4, 4, 8), size=(0.05, 0.05, 0.1)):
    """Gauss points of the cube mesh, its bounds and element edges."""
    from coupled.fem.mesh import cube_mesh
    from studies.report.runs import gauss_coordinates
    spec = cube_mesh(size=tuple(size), elements=tuple(elements))
    lo, hi = spec.nodes.min(0), spec.nodes.max(0)
    return gauss_coordinates(spec, spec.nodes), lo, hi, (hi - lo) / np.asarray(elements, float)


def estimator_error(elements=(4, 4, 8), trials: int = 60, seed: int = 2,
                    size=(0.05, 0.05, 0.1)) -> dict:
    """Measured minus known angle (degrees) over ``trials`` random planes: per plane of
    :data:`~studies.localization.measure.PLANES` and in 3D, mean, RMS, 90th percentile of
    |error| and max |error|; and the one-point resolution's median (what the records quote)."""
    from .measure import PLANES, band_3d, plane_band, slab
    xyz, lo, hi, h = cube_gauss_points(elements, size)
    he = float(np.prod(h) ** (1 / 3))
    rng = np.random.default_rng(seed)
    err = {k: [] for k in (*PLANES, "3d")}
    res = {k: [] for k in err}
    for _ in range(trials):
        dip, az = rng.uniform(20, 70), rng.uniform(0, 360)
        n = unit(dip, az)
        centre = (lo + hi) / 2 + rng.uniform(-0.004, 0.004, 3)
        e = band_field(xyz, n, he * rng.uniform(0.8, 1.8), centre)
        for name in PLANES:
            sl = slab(name, xyz, xyz, lo, hi, h)
            b = plane_band(sl, e, None, "ctc", he)
            err[name].append(b["angle"] - trace(n, sl["axis"])[0])
            res[name].append(b["angle_step"])
        b = band_3d(xyz, e, None, "ctc", he)
        err["3d"].append(b["angle"] - dip)
        res["3d"].append(b["angle_step"])
    out = {}
    for k, v in err.items():
        v = np.asarray(v)
        v = v[np.isfinite(v)]
        if not len(v):   # a mesh too coarse for any fit
            out[k] = {"mean": math.nan, "rms": math.nan, "p90": math.nan, "max": math.nan,
                      "resolution_median": math.nan, "n": 0}
            continue
        out[k] = {"mean": float(v.mean()), "rms": float(np.sqrt((v ** 2).mean())),
                  "p90": float(np.percentile(np.abs(v), 90)), "max": float(np.abs(v).max()),
                  "resolution_median": float(np.nanmedian(res[k]))
                  if np.isfinite(res[k]).any() else math.nan, "n": int(len(v))}
    return out


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="python -m studies.localization.synthetic",
                                 description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--elements", type=int, nargs=3, default=[4, 4, 8])
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--seed", type=int, default=2)
    a = ap.parse_args(argv)
    print("| plane | mean error | RMS | 90th percentile of the absolute error | largest "
          "absolute error | median one-point resolution |\n|---|---|---|---|---|---|")
    for k, s in estimator_error(tuple(a.elements), a.trials, a.seed).items():
        print(f"| {k} | {s['mean']:+.2f}° | {s['rms']:.2f}° | {s['p90']:.2f}° | "
              f"{s['max']:.2f}° | {s['resolution_median']:.2f}° |")
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main())
