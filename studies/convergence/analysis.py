"""What a refinement study measured: per knob and level the quantities (mean ± standard error
over the members), their limits (studies.convergence.limits), each level's distance to the
limit in units of the packing scatter, and the cost; the settings that are converged enough.

Quantities (compression positive, as the paper): the peak σ_a, the strain at the peak, the
mean σ_a before the peak (the load-step ends up to the held point's peak) and after it, the
volumetric strain at the last step; and two curves judged pointwise (each load-step end its own
sequence and limit): σ_a before the peak (RMS distance, kPa) and ε_v (RMS, % strain).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from .limits import Limit, limit
from .study import Knob, Point, Spec, point_folder

SCALARS = {   # name: (label, unit)
    "peak": ("peak σ_a", "kPa"),
    "peak_strain": ("strain at the peak", "%"),
    "pre_mean": ("mean σ_a before the peak", "kPa"),
    "post_mean": ("mean σ_a after the peak", "kPa"),
    "eps_v_last": ("ε_v at the last step", "%"),
}
CURVES = {
    "sigma_a_pre": ("σ_a curve before the peak (RMS)", "kPa"),
    "eps_v": ("ε_v curve (RMS)", "% strain"),
}


@dataclass
class Run:
    """One finished run's curves at the load-step ends and its cost."""

    folder: Path
    strain: np.ndarray
    sigma_a: np.ndarray      # kPa
    eps_v: np.ndarray        # %
    cost: dict

    def scalars(self, split: int) -> dict[str, float]:
        i = int(np.argmax(self.sigma_a))
        post = self.sigma_a[split + 1:]
        return {"peak": float(self.sigma_a[i]), "peak_strain": 100 * float(self.strain[i]),
                "pre_mean": float(np.mean(self.sigma_a[:split + 1])),
                "post_mean": float(np.mean(post)) if len(post) else float("nan"),
                "eps_v_last": float(self.eps_v[-1])}


def read_run(folder) -> Run | None:
    """A finished run of the study (None if it has not finished)."""
    from studies.ensemble import read_quantities, run_cost
    folder = Path(folder)
    summary = folder / "summary.json"
    if not summary.exists() or not json.loads(summary.read_text()).get("completed"):
        return None
    q = read_quantities(folder)
    cost = run_cost(folder, q)
    s = json.loads((folder / "summary.json").read_text())
    cost["wall_seconds"] = s.get("wall_seconds")
    cost["bounded_corrections"] = s.get("bounded_corrections")
    return Run(folder, q.strain, q.sigma_a / 1e3, 100 * q.eps_v, cost)


@dataclass
class Level:
    """One point of a sequence: its members' runs."""

    point: Point
    value: object
    h: float
    runs: list[Run]
    stopped: int = 0          # members that ran and stopped short (a step Newton gave up on)

    def stat(self, name: str, split: int) -> tuple[float, float, np.ndarray]:
        v = np.array([r.scalars(split)[name] for r in self.runs])
        return float(np.mean(v)), _se(v), v

    def curve(self, which: str) -> tuple[np.ndarray, np.ndarray]:
        c = np.array([getattr(r, which) for r in self.runs])
        return c.mean(axis=0), (c.std(axis=0, ddof=1) / np.sqrt(len(c)) if len(c) > 1
                                else np.zeros(c.shape[1]))

    def cost(self, key: str) -> dict | None:
        from studies.ensemble import median_range
        return median_range([r.cost for r in self.runs], key)

    @property
    def cut(self) -> bool:
        return any(r.cost.get("cut_steps") for r in self.runs)


def _se(v) -> float:
    v = np.asarray(v, float)
    return float(np.std(v, ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0


@dataclass
class Sequence:
    knob: Knob
    levels: list[Level]                     # coarse to fine, those with ≥ 1 finished run
    limits: dict[str, Limit] = field(default_factory=dict)
    curve_limits: dict[str, list[Limit]] = field(default_factory=dict)

    def distance(self, level: Level, name: str, split: int) -> tuple[float, float]:
        """|level − limit| less what the level's own scatter explains (√max(0, d² − s²), s
        its standard error, the RMS of a curve's pointwise ones: a curve's RMS distance
        adds every point's noise) and the distance's standard deviation (the level's and
        the limit's), in the quantity's unit."""
        if name in CURVES:
            mean, se = level.curve("sigma_a" if name == "sigma_a_pre" else "eps_v")
            sl = slice(0, split + 1) if name == "sigma_a_pre" else slice(None)
            lim = self.curve_limits[name]
            d = np.array([mean[j] - lim[j].value for j in range(len(lim))])[sl]
            lu = np.array([lim[j].uncertainty for j in range(len(lim))])[sl]
            d2, s2 = float(np.mean(d ** 2)), float(np.mean(se[:len(lim)][sl] ** 2))
            return float(np.sqrt(max(0.0, d2 - s2))), float(np.sqrt(s2 + np.mean(lu ** 2)))
        m, se, _ = level.stat(name, split)
        d, u = self.limits[name].distance(m, se)
        return float(np.sqrt(max(0.0, d * d - se * se))), u


@dataclass
class Study:
    spec: Spec
    sequences: list[Sequence]
    packings: dict[int, list[Run]]          # particles: the held point at each packing
    split: int                              # load-step end of the held point's peak
    peak: float                             # kPa, the held point's mean peak
    held: Level | None = None               # the held point's members
    variants: list[Level] = field(default_factory=list)

    def overall_limit(self, name: str) -> tuple[float, float]:
        """The quantity's limit with every knob refined (the knobs' corrections to the held
        point add: each was measured with the others held) and its standard deviation."""
        q0 = self.held.stat(name, self.split)[0]
        v, u2 = q0, 0.0
        for seq in self.sequences:
            L = seq.limits.get(name)
            if L is not None and L.kind != "one level":
                v += L.value - q0
                u2 += L.uncertainty ** 2
        return v, float(np.sqrt(u2))

    @cached_property
    def scatter(self) -> dict[str, float]:
        """Per quantity the standard deviation over the packings at the held RVE size (the
        yardstick); {} with fewer than 2."""
        runs = self.packings.get(self.spec.held_particles, [])
        if len(runs) < 2:
            return {}
        out = {n: float(np.std([r.scalars(self.split)[n] for r in runs], ddof=1))
               for n in SCALARS}
        sig = np.array([r.sigma_a for r in runs])
        ev = np.array([r.eps_v for r in runs])
        out["sigma_a_pre"] = float(np.sqrt(np.mean(sig.std(axis=0, ddof=1)[:self.split + 1] ** 2)))
        out["eps_v"] = float(np.sqrt(np.mean(ev.std(axis=0, ddof=1) ** 2)))
        return out


def measure(spec: Spec, root) -> Study:
    """The study's finished runs under ``root`` (a run folder or the archive) measured."""
    from studies.ensemble import member_name
    root = Path(root)

    read: dict[str, list[Run]] = {}     # the held point is a level of every sequence

    def runs_of(p: Point, members: int) -> list[Run]:
        if p.name not in read:
            got = [read_run(point_folder(root, p) / member_name(k)) for k in range(members)]
            read[p.name] = [r for r in got if r is not None]
        return read[p.name]

    def stopped_of(p: Point, members: int) -> int:
        return sum(1 for k in range(members)
                   if (f := point_folder(root, p) / member_name(k) / "summary.json").exists()
                   and not json.loads(f.read_text()).get("completed"))

    held = runs_of(spec.point(), spec.members)
    if not held:
        raise ValueError(f"{root}: the held point {spec.point().name} has no finished run")
    sig = np.mean([r.sigma_a for r in held], axis=0)
    split = int(np.argmax(sig))
    seqs = []
    for kn in spec.knobs:
        levels = [Level(p, v, kn.size(v), runs_of(p, spec.members),
                        stopped_of(p, spec.members))
                  for p, v in zip(spec.sequence(kn), kn.levels)]
        seqs.append(_limits(Sequence(kn, [lv for lv in levels if lv.runs]), split))
    packings: dict[int, list[Run]] = {}
    for p in spec.packing_points():
        r = held[0] if spec.is_held(p) else read_run(point_folder(root, p) / member_name(0))
        if r is not None:
            packings.setdefault(p.extra[1][1], []).append(r)
    variants = [Level(p, None, float("nan"), runs_of(p, spec.members))
                for p in spec.variant_points()]
    return Study(spec, seqs, packings, split, float(sig[split]),
                 Level(spec.point(), None, float("nan"), held),
                 [v for v in variants if v.runs])


def _limits(seq: Sequence, split: int) -> Sequence:
    lv = seq.levels
    if not lv:
        return seq
    h = [x.h for x in lv]
    for name in SCALARS:
        stats = [x.stat(name, split) for x in lv]
        seq.limits[name] = limit(h, [s[0] for s in stats], [s[1] for s in stats])
    for name, which in (("sigma_a_pre", "sigma_a"), ("eps_v", "eps_v")):
        curves = [x.curve(which) for x in lv]
        n = min(len(c[0]) for c in curves)
        seq.curve_limits[name] = [limit(h, [c[0][j] for c in curves], [c[1][j] for c in curves])
                                  for j in range(n)]
    return seq
