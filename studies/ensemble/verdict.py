"""The verdict: a candidate run against the ensemble — PASS when every quantity's deviation
is within its tolerance, its distance |deviation| / T, the worst named — its cost as ratios
to the members' median, and the leave-one-out check of the members themselves."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .quantities import BY_NAME, COMPLETED, QUANTITIES, RunQuantities, read_quantities, run_cost
from .tolerance import MIN_MEMBERS, Ensemble, Tolerance, deviations, reference_of, tolerances


@dataclass
class Verdict:
    passed: bool
    worst: str                 # the quantity farthest out, in units of its tolerance
    distance: float            # |deviation| / T of the worst
    rows: list                 # per quantity: name, label, deviation, bound, distance
    cost: dict                 # cost ratios to the members' median, with their range

    def line(self) -> str:
        q = BY_NAME[self.worst]
        r = next(x for x in self.rows if x["name"] == self.worst)
        out = sum(x["distance"] > 1 for x in self.rows)
        return (f"{'PASS' if self.passed else 'FAIL'}: worst quantity {q.label}: "
                f"{r['deviation']:+.3g} {q.unit} = {self.distance:.2f} × its tolerance "
                f"({r['bound']:.3g} {q.unit}); {out} of {len(self.rows)} quantities outside "
                "the ensemble's tolerance")


def judge_quantities(cand: RunQuantities, runs: list[RunQuantities],
                     tol: dict[str, Tolerance]) -> list[dict]:
    ref = reference_of(runs)
    missing = int(np.sum(ref.strain > cand.strain.max() + 1e-12)) if len(cand.strain) else len(ref.strain)
    if missing:   # curves past its end would be extrapolated: the run is not judged on them
        return [{"name": COMPLETED.name, "label": COMPLETED.label, "unit": COMPLETED.unit,
                 "deviation": -missing, "bound": 0.0, "distance": math.inf}]
    dev = deviations(cand, ref)
    rows = []
    for q in QUANTITIES:
        if q.name in tol and q.name in dev:
            t = tol[q.name]
            rows.append({"name": q.name, "label": q.label, "unit": q.unit,
                         "deviation": dev[q.name], "bound": t.bound,
                         "distance": _distance(dev[q.name], t.bound)})
    return rows


def _distance(deviation: float, bound: float) -> float:
    if bound > 0:
        return abs(deviation) / bound
    return 0.0 if deviation == 0 else math.inf


def judge(candidate, ens: Ensemble, quantities: RunQuantities | None = None) -> Verdict:
    """The candidate run folder against the ensemble: PASS when every quantity is within
    its tolerance; the cost as ratios to the members' median. ``quantities``: the
    candidate's, if read already."""
    tol = {n: Tolerance(**t) for n, t in ens.tolerance.items()}
    cand = quantities or read_quantities(candidate)
    rows = judge_quantities(cand, ens.runs(), tol)
    missing = sorted(set(tol) - {r["name"] for r in rows})
    if missing and rows[0]["name"] != COMPLETED.name:
        from coupled.errors import UserError
        raise UserError(f"{candidate}: cannot be judged on {', '.join(missing)} (the run is "
                        "shorter than the ensemble's, or has no ε_q field at its last step)",
                        "judge a finished run of the ensemble's scene and outputs")
    worst = max(rows, key=lambda r: r["distance"])
    per = min(len(ens.runs()[0].strain), len(cand.strain))
    return Verdict(all(r["distance"] <= 1 for r in rows), worst["name"], worst["distance"],
                   rows, cost_ratio(run_cost(candidate, cand, per), ens))


def cost_ratio(cost: dict, ens: Ensemble) -> dict:
    """The candidate's cost over the members' median, and over their max and min (its
    spread); where the members' median is 0 (cut steps, often) only the value."""
    out = {}
    for key, m in ens.cost_summary().items():
        if cost.get(key) is None:
            continue
        out[key] = {"value": cost[key], "ratio": cost[key] / m["median"] if m["median"] else None,
                    "low": cost[key] / m["max"] if m["max"] else None,
                    "high": cost[key] / m["min"] if m["min"] else None}
    return out


def leave_one_out(ens: Ensemble) -> list[tuple[str, Verdict]]:
    """Each member judged against the others (K−1 members, their own tolerances): the
    false-fail check that needs no extra run."""
    runs = ens.runs()
    names = list(ens.members)
    out = []
    for i, name in enumerate(names):
        rows, worst = judge_against(runs[i], runs[:i] + runs[i + 1:])
        out.append((name, Verdict(all(r["distance"] <= 1 for r in rows), worst["name"],
                                  worst["distance"], rows, cost_ratio(ens.costs[name], ens))))
    return out


def judge_against(cand: RunQuantities, others: list[RunQuantities],
                  tol: dict[str, Tolerance] | None = None) -> tuple[list[dict], dict]:
    """``cand`` judged against ``others``: its rows and the worst row. ``tol``: the others'
    tolerances if measured already, else their own as the leave-one-out check measures
    them (no refusal of a degenerate quantity; three runs are enough)."""
    if tol is None:
        tol = tolerances(others, refuse_degenerate=False, minimum=MIN_MEMBERS - 1)
    rows = judge_quantities(cand, others, tol)
    return rows, max(rows, key=lambda r: r["distance"])
