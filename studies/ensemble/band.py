"""The measured band, retired in favour of the perturbed ensemble (studies/ensemble/,
docs/ensemble.md): what ``femxdem compare --band BAND_DIR`` still reads of a band folder made
before. ``femxdem band`` now runs ``femxdem ensemble``; no band is made any more.

A band folder holds ``band.json``: reference runs of a scene (``rve.update = "restore"``)
that differ only in settings that should not matter and, for every pair of them, the largest
and the mean |Δσ_a| over the curve (as a fraction of the peak) and the difference of the ε_q
fields at the last common output step. The band is the worst pair. A candidate run is within
the band when its median distance to the members (per measure) is no larger than the band
(``judge``).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import xarray as xr

WIDE_BAND = 0.03   # a band wider than this (of the peak) on the default scene is a finding


@dataclass(frozen=True)
class Distance:
    """How far run b is from run a."""

    max_of_peak: float     # max |Δσ_a| / peak of a, over a's strains within both curves
    mean_of_peak: float    # mean |Δσ_a| / peak of a
    eps_q: float | None    # max |Δε_q| / max ε_q of a, at the last common output step

    def within(self, band: "Distance") -> bool:
        ok = self.max_of_peak <= band.max_of_peak and self.mean_of_peak <= band.mean_of_peak
        if self.eps_q is not None and band.eps_q is not None:
            ok &= self.eps_q <= band.eps_q
        return bool(ok)


def curve(run) -> tuple[np.ndarray, np.ndarray]:
    """(axial strain, nominal axial stress) of a run, compression positive."""
    with xr.open_dataset(Path(run) / "results.nc", engine="h5netcdf") as ds:
        return ds["axial_strain"].values.copy(), ds["axial_stress"].values.copy()


def _eps_q_fields(run) -> dict:
    with xr.open_dataset(Path(run) / "results.nc", engine="h5netcdf") as ds:
        if "field_eps_q" not in ds:
            return {}
        steps = ds["output_step_number"].values
        return {int(k): ds["field_eps_q"].values[i] for i, k in enumerate(steps)}


def distance(a, b) -> Distance:
    """How far runs a and b are apart, per measure the larger of the two directions (each
    direction measures on its own run's strains and peak): symmetric, so that a member of a
    band is within it — measured, the one-way distance let the band's own reference fail its
    band (mean 0.46 % against 0.43 %)."""
    return worst([_one_way(a, b), _one_way(b, a)])


def _one_way(a, b) -> Distance:
    ea, sa = curve(a)
    eb, sb = curve(b)
    peak = float(np.max(np.abs(sa)))
    lo, hi = max(ea.min(), eb.min()), min(ea.max(), eb.max())
    inside = (ea >= lo - 1e-12) & (ea <= hi + 1e-12)
    order = np.argsort(eb)
    d = np.abs(np.interp(ea[inside], eb[order], sb[order]) - sa[inside]) / peak
    fa, fb = _eps_q_fields(a), _eps_q_fields(b)
    common = sorted(set(fa) & set(fb))
    eq = None
    if common:
        k = common[-1]
        eq = float(np.max(np.abs(fa[k] - fb[k])) / max(float(np.max(fa[k])), 1e-300))
    return Distance(float(d.max()), float(d.mean()), eq)


@dataclass
class Band:
    members: dict          # name -> run folder
    pairs: list            # (name a, name b, Distance as dict)
    band: Distance
    costs: dict            # name -> {dem_steps, worker_seconds, rounds_per_step, cut_steps}
    realizations: dict     # name -> run folder (other packing seeds)
    spread: Distance | None

    def to_json(self) -> str:
        d = asdict(self)
        return json.dumps(d, indent=1, default=str)

    @classmethod
    def load(cls, folder) -> "Band":
        d = json.loads((Path(folder) / "band.json").read_text())
        spread = Distance(**d["spread"]) if d.get("spread") else None
        return cls(d["members"], d["pairs"], Distance(**d["band"]), d["costs"],
                   d.get("realizations", {}), spread)


def worst(distances: list[Distance]) -> Distance:
    eqs = [x.eps_q for x in distances if x.eps_q is not None]
    return Distance(max(x.max_of_peak for x in distances),
                    max(x.mean_of_peak for x in distances), max(eqs) if eqs else None)


def median(distances: list[Distance]) -> Distance:
    eqs = [x.eps_q for x in distances if x.eps_q is not None]
    return Distance(float(np.median([x.max_of_peak for x in distances])),
                    float(np.median([x.mean_of_peak for x in distances])),
                    float(np.median(eqs)) if eqs else None)


def judge(candidate, band: Band) -> tuple[bool, str, list[Distance]]:
    """PASS when the candidate's median distance to the members is within the band."""
    ds = [distance(m, candidate) for m in band.members.values()]
    far = median(ds)
    ok = far.within(band.band)
    b = band.band
    eq = (f", ε_q {100 * far.eps_q:.2f} % (band {100 * b.eps_q:.2f} %)"
          if far.eps_q is not None and b.eps_q is not None else "")
    line = (f"{'PASS' if ok else 'FAIL'}: max |Δσ_a| {100 * far.max_of_peak:.2f} % of the peak "
            f"(band {100 * b.max_of_peak:.2f} %), mean {100 * far.mean_of_peak:.2f} % "
            f"(band {100 * b.mean_of_peak:.2f} %){eq}, median over {len(ds)} reference runs")
    return ok, line, ds


def band_table(band: Band) -> list[str]:
    """Markdown: the members, their pairwise distances, the band and the costs."""
    rows = ["| pair | max |Δσ_a| / peak | mean | ε_q |", "|---|---|---|---|"]
    for a, b, d in band.pairs:
        eq = "" if d["eps_q"] is None else f"{100 * d['eps_q']:.2f} %"
        rows.append(f"| {a} – {b} | {100 * d['max_of_peak']:.2f} % | "
                    f"{100 * d['mean_of_peak']:.2f} % | {eq} |")
    b = band.band
    rows.append(f"| **band (worst pair)** | **{100 * b.max_of_peak:.2f} %** | "
                f"**{100 * b.mean_of_peak:.2f} %** | "
                f"{'' if b.eps_q is None else f'**{100 * b.eps_q:.2f} %**'} |")
    if band.spread is not None:
        s = band.spread
        rows.append(f"| realization spread (other packing seeds; physics, not the band) | "
                    f"{100 * s.max_of_peak:.2f} % | {100 * s.mean_of_peak:.2f} % | "
                    f"{'' if s.eps_q is None else f'{100 * s.eps_q:.2f} %'} |")
    rows += ["", "| run | folder | DEM steps | worker s | rounds / step | cut steps |",
             "|---|---|---|---|---|---|"]
    for n, c in band.costs.items():
        folder = band.members.get(n) or band.realizations.get(n)
        rows.append(f"| {n} | `{folder}` | {c['dem_steps']} | {c['worker_seconds']:.1f} | "
                    f"{c['rounds_per_step']:.1f} | {c['cut_steps']} |")
    if b.max_of_peak > WIDE_BAND:
        rows += ["", f"Finding: the band is wider than {100 * WIDE_BAND:.0f} % of the peak."]
    return rows
