"""The ensemble's tolerances: the means a deviation is measured from, each quantity's
deviation of a run, the path scatter σ̂ from the members' leave-one-out deviations and the
prediction bound T, and the measured :class:`Ensemble` (its members, tolerances and cost
distribution, saved as ensemble.json)."""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from .members import PERTURBATION
from .quantities import QUANTITIES, Quantity, RunQuantities, median_range, read_quantities, run_cost

ALPHA = 0.01
"""Two-sided level of each quantity's prediction bound (fixed before any candidate)."""
DEGENERATE = 1e-6
"""σ̂ below this fraction of a quantity's scale: the members did not diverge."""
MIN_MEMBERS = 4
"""Fewest members of an ensemble (its leave-one-out check judges each against 3)."""


class DegenerateEnsemble(ValueError):
    """Members that do not diverge: no tolerance can be measured from them."""


@dataclass
class Reference:
    """The ensemble's means a deviation is measured from (K members or K−1 of them)."""

    strain: np.ndarray
    sigma_a: np.ndarray
    eps_v: np.ndarray
    peak_index: int           # load step (0-based) of the mean curve's peak
    peak: float
    eps_q: np.ndarray | None
    eps_q_max: float | None
    band_angle: float | None
    band_width: float | None


def reference_of(runs: list[RunQuantities]) -> Reference:
    strain = runs[0].strain
    for r in runs[1:]:
        if r.strain.shape != strain.shape or not np.allclose(r.strain, strain, rtol=1e-9,
                                                              atol=1e-12):
            raise ValueError(f"ensemble members {runs[0].folder} and {r.folder} have other "
                             "load steps: members run the same scene")
    sig = np.mean([r.sigma_a for r in runs], axis=0)
    eqs = [r.eps_q for r in runs if r.eps_q is not None]
    bands = [r.band for r in runs if r.band is not None]
    i = int(np.argmax(sig))

    def mean_of(key):
        v = [b[key] for b in bands]
        return float(np.mean(v)) if len(bands) == len(runs) and np.isfinite(v).all() else None
    eq = np.mean(eqs, axis=0) if len(eqs) == len(runs) else None
    return Reference(strain, sig, np.mean([r.eps_v for r in runs], axis=0), i, float(sig[i]),
                     eq, float(eq.max()) if eq is not None else None,
                     mean_of("angle"), mean_of("width"))


def deviations(run: RunQuantities, ref: Reference) -> dict[str, float]:
    """Each quantity's deviation of ``run`` from ``ref`` (signed for scalars, RMS ≥ 0 for
    curves and fields), in the units of QUANTITIES; absent ones are left out."""
    sig = np.interp(ref.strain, run.strain, run.sigma_a)
    ev = np.interp(ref.strain, run.strain, run.eps_v)
    p = ref.peak_index
    pre, post = slice(0, p + 1), slice(p + 1, None)
    pc = 100 / ref.peak   # σ_a in % of the ensemble's peak

    def rms(x):
        return float(np.sqrt(np.mean(np.square(x)))) if len(x) else None
    # the peak as the members' is read: at the ensemble's strains, so a run with finer load
    # steps is not credited with a maximum between them (same steps: its own points; a run
    # that stops short is not judged on its curves: judge_quantities)
    i = int(np.argmax(sig))
    out = {
        "sigma_a_pre": pc * rms((sig - ref.sigma_a)[pre]),
        "eps_v_pre": 100 * rms((ev - ref.eps_v)[pre]),
        "peak": pc * (float(sig[i]) - ref.peak),
        "peak_strain": 100 * (float(ref.strain[i]) - float(ref.strain[p])),
    }
    if len(ref.strain[post]):
        out["sigma_a_post"] = pc * rms((sig - ref.sigma_a)[post])
        out["eps_v_post"] = 100 * rms((ev - ref.eps_v)[post])
        out["post_mean"] = pc * (float(np.mean(sig[post])) - float(np.mean(ref.sigma_a[post])))
    if ref.eps_q is not None and run.eps_q is not None and run.eps_q.shape == ref.eps_q.shape:
        eq = 100 / ref.eps_q_max
        out["eps_q_field"] = eq * rms(run.eps_q - ref.eps_q)
        out["eps_q_max"] = eq * (float(run.eps_q.max()) - ref.eps_q_max)
        if (run.band is not None and ref.band_angle is not None and ref.band_width is not None
                and np.isfinite([run.band["angle"], run.band["width"]]).all()):
            out["band_angle"] = run.band["angle"] - ref.band_angle
            out["band_width"] = run.band["width"] - ref.band_width
    return out


BAND_STEP = {"band_angle": "angle_step", "band_width": "width_step"}
"""The band quantities' resolution keys in band_geometry's dict."""


def resolution(name: str, runs: list[RunQuantities], ref: Reference) -> float:
    """The quantisation step of a quantity (0: continuous): the strain at the peak is known
    to a load step; the band's angle and width to what one Gauss point more or less in the
    band changes (band_geometry; the members' mean)."""
    if name == "peak_strain":
        return 100 * float(runs[0].step_size[ref.peak_index])
    if name in BAND_STEP:
        steps = [r.band[BAND_STEP[name]] for r in runs if r.band is not None]
        steps = [x for x in steps if np.isfinite(x)]
        return float(np.mean(steps)) if steps else 0.0
    return 0.0


@dataclass
class Tolerance:
    name: str
    sigma: float        # σ̂: the path scatter of the quantity
    bound: float        # T: the prediction bound of a run exchangeable with the members
    loo: list           # the members' leave-one-out deviations


def tolerances(runs: list[RunQuantities], refuse_degenerate: bool = True,
               minimum: int = MIN_MEMBERS) -> dict[str, Tolerance]:
    """Each quantity's σ̂ and bound T from the members' leave-one-out deviations."""
    k = len(runs)
    if k < minimum:
        raise ValueError(f"an ensemble needs at least {minimum} members, got {k}")
    from scipy.stats import t as student
    ref = reference_of(runs)
    loo = [deviations(r, reference_of(runs[:i] + runs[i + 1:])) for i, r in enumerate(runs)]
    c = float(student.ppf(1 - ALPHA / 2, k - 1))
    out, flat = {}, []
    for q in QUANTITIES:
        d = [x[q.name] for x in loo if q.name in x]
        if len(d) < k:
            continue
        var = float(np.mean(np.square(d))) / (1 + 1 / (k - 1))
        sigma = math.sqrt(var + resolution(q.name, runs, ref) ** 2 / 12)
        scale = _scale(q, ref)
        if q.continuous and sigma <= DEGENERATE * scale:
            flat.append(f"{q.label}: σ̂ = {sigma:.3g} {q.unit}")
        out[q.name] = Tolerance(q.name, sigma, c * sigma * math.sqrt(1 + 1 / k), d)
    if flat and refuse_degenerate:
        raise DegenerateEnsemble(
            f"the {k} members did not diverge ({'; '.join(flat)}): their perturbation "
            f"found no path scatter to measure a tolerance from — a zero band "
            "would fail every other run; run more steps (past the peak) or use another scene")
    return out


def _scale(q: Quantity, ref: Reference) -> float:
    """What 'large' is for a quantity in its unit (for the degeneracy test only): the whole
    peak, the whole max ε_q, the largest |ε_v| of the mean curve."""
    if q.unit == "% strain":
        return 100 * float(np.max(np.abs(ref.eps_v))) + 1e-30
    return 100.0 if q.unit.startswith("% of") else 1.0


@dataclass
class Ensemble:
    """A measured ensemble: its members' folders, the tolerances and the cost distribution."""

    scene: str
    members: dict                 # name -> folder
    tolerance: dict               # quantity -> Tolerance (as dict)
    divergence: list              # per load step: spread of σ_a (std / peak, %)
    costs: dict                   # name -> run_cost
    overrides: dict = field(default_factory=dict)
    perturbation: float = PERTURBATION   # the members' first-iterate perturbation

    @classmethod
    def measure(cls, scene, members: dict, overrides=None,
                perturbation: float = PERTURBATION) -> "Ensemble":
        costs = {n: run_cost(f) for n, f in members.items()}
        stopped = [n for n, c in costs.items() if not c["completed"]]
        if stopped:
            raise ValueError(f"ensemble members {', '.join(stopped)} did not complete their "
                             "load steps: members are finished reference runs (smaller load "
                             "steps, or more solver.max_cuts)")
        runs = [read_quantities(f) for f in members.values()]
        tol = tolerances(runs)
        return cls(str(scene), {n: str(f) for n, f in members.items()},
                   {n: asdict(t) for n, t in tol.items()}, divergence(runs), costs,
                   dict(overrides or {}), float(perturbation))

    @cached_property
    def _runs(self) -> list[RunQuantities]:
        return [read_quantities(f) for f in self.members.values()]

    def runs(self) -> list[RunQuantities]:
        """The members' quantities (read once)."""
        return self._runs

    def save(self, folder) -> Path:
        p = Path(folder) / "ensemble.json"
        p.write_text(json.dumps(asdict(self), indent=1, default=to_json))
        return p

    @classmethod
    def load(cls, folder) -> "Ensemble":
        from coupled.errors import UserError
        p = Path(folder) / "ensemble.json"
        if not p.exists():
            raise UserError(f"{folder}: no ensemble.json", "make one with femxdem ensemble")
        d = json.loads(p.read_text())
        # members live in the ensemble's folder: found there by name, wherever it moved
        d["members"] = {n: str(Path(folder) / Path(f).name) for n, f in d["members"].items()}
        d.setdefault("perturbation", 1e-3)   # the only size before it was stored
        if any("solve_equivalents" not in c for c in d["costs"].values()):
            # saved before the log-based equivalents: costs read again from the members
            d["costs"] = {n: run_cost(f) for n, f in d["members"].items()}
        return cls(**d)

    def cost_summary(self) -> dict:
        """Median and range over the members of rounds per step, DEM steps, cut steps."""
        costs = list(self.costs.values())
        out = {key: median_range(costs, key)
               for key in ("rounds_per_step", "dem_steps", "cut_steps",
                           "solve_equivalents_per_step", "solve_equivalents")}
        return {k: v for k, v in out.items() if v is not None}


def to_json(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return str(x)


def divergence(runs: list[RunQuantities]) -> list[float]:
    """Per load step, the members' σ_a spread (standard deviation, % of the mean peak)."""
    sig = np.array([r.sigma_a for r in runs])
    return list(100 * sig.std(axis=0, ddof=1) / sig.mean(axis=0).max())
