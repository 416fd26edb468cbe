"""The classical band orientations beside the measured one, from the packing's own angles.

Compression positive throughout, as the paper: principal stresses σ1 ≥ σ2 ≥ σ3 > 0 (σ3 the
minor), strains ε > 0 in compression, ε_v = −ΔV/V0 > 0 when the packing contracts (so a
dilating packing has dε_v < 0). Angles in degrees; the band's orientation θ is its angle to
the minor principal stress direction (horizontal in CTC and PBC, vertical in CTE).

* peak friction angle, from the peak stress ratio:  sin φ = max (σ1 − σ3)/(σ1 + σ3)
* peak dilatancy angle, from the peak dilatancy rate (the Mohr–Coulomb flow rule,
  g = (σ1 − σ3) − (σ1 + σ3) sin ψ, at the path's corner):

  - triaxial compression (CTC: ε1 = ε_a, the axial strain; ε2 = ε3 lateral):
    sin ψ = −(dε_v/dε1) / (2 − dε_v/dε1)
  - plane strain (PBC: dε2 = dε_yy = 0; ε1 = ε_zz, ε3 = ε_xx, the principal strains of the
    plane of deformation): sin ψ = −(dε1 + dε3) / (dε1 − dε3)  (with dε2 = 0 this is the
    triaxial expression above: dε_v = dε1 + dε3)
  - triaxial extension (CTE: the axial strain is the minor principal strain ε3 = ε_a < 0, the
    two lateral ones ε1 = ε2 are the major; the flow rule at the σ1 = σ2 corner):
    sin ψ = (dε_v/dε3) / (2 − dε_v/dε3)

  each the largest over the test (the peak dilatancy rate), ψ > 0 for dilation.
* the band orientations:  Mohr–Coulomb θ = 45° + φ/2, Roscoe θ = 45° + ψ/2,
  Arthur et al. θ = 45° + (φ + ψ)/4.

φ and ψ come from the pure-RVE element test of the run's own packing and path
(:mod:`studies.report.rve_reference`, the open circles of the report's Fig. 6: the same confining
pressure and DEM steps per unit strain, to the run's final strain), its noisy curves smoothed
by a moving least-squares line over a window of strain (:data:`STRESS_WINDOW`,
:data:`DILATANCY_WINDOW`).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

STRESS_WINDOW = 0.002      # |ε_a| window of the stress ratio's moving mean
DILATANCY_WINDOW = 0.005   # |ε_a| window of the moving least-squares slope dε_v/dε_a


# ------------------------------------------------------------------------------ formulas
def mohr_coulomb(phi: float) -> float:
    return 45.0 + phi / 2


def roscoe(psi: float) -> float:
    return 45.0 + psi / 2


def arthur(phi: float, psi: float) -> float:
    return 45.0 + (phi + psi) / 4


def orientations(phi: float, psi: float) -> dict:
    """The three theories' θ (degrees, to the minor principal stress direction)."""
    return {"mohr_coulomb": mohr_coulomb(phi), "roscoe": roscoe(psi), "arthur": arthur(phi, psi)}


THEORIES = (("mohr_coulomb", "Mohr–Coulomb 45° + φ/2"), ("roscoe", "Roscoe 45° + ψ/2"),
            ("arthur", "Arthur 45° + (φ + ψ)/4"))


def sin_psi(path: str, rate: np.ndarray) -> np.ndarray:
    """sin ψ from the dilatancy rate ``rate`` = dε_v/dε_a (compression positive; for PBC the
    in-plane form with dε_yy = 0, for which the same expression holds) of the ``path``."""
    r = np.asarray(rate, float)
    if path == "cte":
        return r / (2 - r)          # dε_a = dε3 < 0 (extension)
    return -r / (2 - r)             # ctc, pbc: dε_a = dε1 > 0


def sin_psi_plane_strain(d1: np.ndarray, d3: np.ndarray) -> np.ndarray:
    """sin ψ = −(dε1 + dε3)/(dε1 − dε3) from the in-plane principal strain increments."""
    d1, d3 = np.asarray(d1, float), np.asarray(d3, float)
    return -(d1 + d3) / (d1 - d3)


# ----------------------------------------------------------------------- from a curve
def _uniform(x, ys, dx):
    """The curves ys(x) resampled at a uniform step dx over the range of x (sorted)."""
    order = np.argsort(x)
    x = np.asarray(x, float)[order]
    keep = np.concatenate([[True], np.diff(x) > 0])
    x = x[keep]
    grid = np.arange(x[0], x[-1] + 1e-15, dx)
    return grid, [np.interp(grid, x, np.asarray(y, float)[order][keep]) for y in ys]


def _moving_slope(x, y, half: int):
    """The least-squares slope of y(x) over ±half samples around each point (NaN near the
    ends, where the window is not full)."""
    out = np.full(len(x), np.nan)
    for i in range(half, len(x) - half):
        xs, ys = x[i - half:i + half + 1], y[i - half:i + half + 1]
        xm = xs - xs.mean()
        out[i] = float((xm * (ys - ys.mean())).sum() / (xm * xm).sum())
    return out


def _moving_mean(y, half: int):
    if half < 1:
        return np.asarray(y, float)
    k = np.ones(2 * half + 1) / (2 * half + 1)
    out = np.full(len(y), np.nan)
    out[half:len(y) - half] = np.convolve(y, k, mode="valid")
    return out


def angles_from_curves(path: str, axial_strain, principal, eps_v, strain_xx=None,
                       stress_window: float = STRESS_WINDOW,
                       dilatancy_window: float = DILATANCY_WINDOW) -> dict:
    """φ and ψ of one element test: ``axial_strain`` ε_a (compression +; CTE negative),
    ``principal`` (n, 3) principal stresses (compression +, any order), ``eps_v``
    (compression +), ``strain_xx`` (compression +; PBC: the in-plane lateral strain for the
    plane-strain form). Returns φ, ψ, their strains and the three orientations."""
    ea = np.asarray(axial_strain, float)
    sig = np.sort(np.asarray(principal, float), axis=1)
    s1, s3 = sig[:, 2], sig[:, 0]
    ratio = (s1 - s3) / (s1 + s3)
    mag = np.abs(ea)
    span = mag.max() - mag.min()
    n_grid = max(int(np.ceil(span / 1e-4)), 20)
    dx = span / n_grid
    ys = [ratio, np.asarray(eps_v, float)] + ([np.asarray(strain_xx, float)]
                                              if strain_xx is not None else [])
    grid, res = _uniform(mag, ys, dx)
    fit = (len(grid) - 1) // 2                     # a window never wider than the curve
    ratio_s = _moving_mean(res[0], min(int(round(stress_window / 2 / dx)), fit))
    i = int(np.nanargmax(ratio_s))
    phi = math.degrees(math.asin(float(np.clip(ratio_s[i], -1, 1))))
    half = max(1, min(int(round(dilatancy_window / 2 / dx)), fit))
    sign = -1.0 if path == "cte" else 1.0          # dε_a = sign · d|ε_a|
    if path == "pbc" and strain_xx is not None:
        d1 = _moving_slope(grid, grid, half)                      # dε1/d|ε_a| = 1
        d3 = _moving_slope(grid, res[2], half)
        s = sin_psi_plane_strain(d1, d3)
    else:
        rate = _moving_slope(grid, res[1], half) * sign          # dε_v/dε_a
        s = sin_psi(path, rate)
    j = int(np.nanargmax(s))
    psi = math.degrees(math.asin(float(np.clip(s[j], -1, 1))))
    return {"phi": phi, "phi_strain": float(sign * grid[i]),
            "psi": psi, "psi_strain": float(sign * grid[j]),
            "stress_ratio_peak": float(ratio_s[i]),
            "stress_window": stress_window, "dilatancy_window": dilatancy_window,
            **orientations(phi, psi)}


def angles_from_element_test(folder) -> dict:
    """φ, ψ and the orientations from an element test folder (``rve_test.nc`` of
    studies/rve_test.py; its ``reference.json`` names the path)."""
    import xarray as xr
    folder = Path(folder)
    key = json.loads((folder / "reference.json").read_text())
    with xr.open_dataset(folder / "rve_test.nc", engine="h5netcdf") as ds:
        stress = ds.stress.values                   # tension positive
        strain = ds.strain.values                   # tension positive
        ea = ds.axial_strain.values                 # compression positive
        ev = ds.volumetric_strain.values            # compression positive
    sym = 0.5 * (stress + np.swapaxes(stress, 1, 2))
    principal = np.linalg.eigvalsh(-sym)
    path = key["path"]
    out = angles_from_curves(path, ea, principal, ev,
                             strain_xx=-strain[:, 0, 0] if path == "pbc" else None)
    return {**out, "path": path, "element_test": str(folder),
            "strain": float(np.abs(ea).max()), "particles": key["spec"]["n_particles"],
            "steps_per_strain": key["steps_per_strain"], "confining": key["confining"]}


def element_test_for(run, folders) -> Path | None:
    """The element-test folder among ``folders`` (each holding ``<path>*/reference.json``)
    made for the run's packing and loading (studies.report.rve_reference's key, any strain at least
    its peak's): the first found, or None."""
    from studies.report.rve_reference import reference_key
    want = reference_key(run, 0.0)
    want.pop("strain")
    for base in folders:
        base = Path(base)
        if not base.is_dir():
            continue
        for meta in sorted(base.glob("*/reference.json")):
            have = json.loads(meta.read_text())
            have.pop("strain", None)
            if have == want and (meta.parent / "rve_test.nc").exists():
                return meta.parent
    return None
