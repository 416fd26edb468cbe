"""The report's lines: the tolerance table, the members' divergence and cost, one row per
judged run, and the whole ``ensemble.md`` of a study."""
from __future__ import annotations

from .quantities import BY_NAME, QUANTITIES
from .tolerance import Ensemble
from .verdict import Verdict


def tolerance_table(ens: Ensemble) -> list[str]:
    rows = ["| quantity | σ̂ (path scatter) | tolerance T | members' leave-one-out deviations |",
            "|---|---|---|---|"]
    for q in QUANTITIES:
        t = ens.tolerance.get(q.name)
        if t:
            rows.append(f"| {q.label} | {t['sigma']:.3g} {q.unit} | {t['bound']:.3g} {q.unit} | "
                        + ", ".join(f"{d:+.3g}" for d in t["loo"]) + " |")
    return rows


def divergence_line(ens: Ensemble) -> str:
    return ("members' σ_a spread per load step (std, % of the peak): "
            + " ".join(f"{d:.2g}" for d in ens.divergence))


def cost_lines(ens: Ensemble) -> list[str]:
    out = []
    for key, m in ens.cost_summary().items():
        out.append(f"{key}: median {m['median']:.4g} (range {m['min']:.4g}–{m['max']:.4g}) "
                   f"over {len(ens.costs)} members")
    return out


def ratio_text(cost: dict, key: str) -> str:
    """A cost ratio to the members' median with its spread (to their largest and smallest
    value): ``0.91 (0.86–1.02)``; '–' when the median is 0 (no ratio)."""
    c = cost.get(key)
    if not c or c["ratio"] is None:
        return "–"
    spread = "" if c["low"] is None or c["high"] is None else \
        f" ({c['low']:.2f}–{c['high']:.2f})"
    return f"{c['ratio']:.2f}{spread}"


def verdict_table(named: list[tuple[str, Verdict]]) -> list[str]:
    """One row per judged run: the verdict, its worst quantity, and its cost (rounds per
    load step, DEM steps and full-solve equivalents as ratios to the members' median with
    the range over the members, cut steps)."""
    rows = ["| run | verdict | worst quantity | distance (× tolerance) | rounds / step | "
            "vs median | DEM steps vs median | full-solve equivalents vs median | cut steps |",
            "|---|---|---|---|---|---|---|---|---|"]
    for name, v in named:
        r, cut = v.cost.get("rounds_per_step"), v.cost.get("cut_steps")
        rounds = f"{r['value']:.1f}" if r else "–"
        rows.append(f"| {name} | {'PASS' if v.passed else 'FAIL'} | {BY_NAME[v.worst].label} | "
                    f"{v.distance:.2f} | {rounds} | "
                    f"{ratio_text(v.cost, 'rounds_per_step')} | {ratio_text(v.cost, 'dem_steps')} | "
                    f"{ratio_text(v.cost, 'solve_equivalents')} | "
                    f"{cut['value'] if cut else '–'} |")
    return rows


def report_lines(ens: Ensemble, judged: list[tuple[str, Verdict]]) -> list[str]:
    fails = [n for n, v in judged if not v.passed and ("left out" in n or "kept out" in n
                                                        or "(check)" in n)]
    exchangeable = [n for n, _ in judged if "left out" in n or "kept out" in n or "(check)" in n]
    lines = [f"# Ensemble of {ens.scene}" + (f" ({', '.join(f'{k}={v}' for k, v in ens.overrides.items())})"
                                            if ens.overrides else ""),
             "", f"{len(ens.members)} members: member 0 the scene, member k every step's first "
             f"Newton iterate × (1 + {ens.perturbation:g}·ξ) per free DOF, ξ seeded by k",
             "", divergence_line(ens), "", *tolerance_table(ens), "", *cost_lines(ens), "",
             *verdict_table(judged), "",
             f"false fails: {len(fails)} of {len(exchangeable)} runs that should pass"
             + (f" ({', '.join(fails)})" if fails else "")]
    power = [(n, v) for n, v in judged if "(power)" in n]
    if power:
        caught = [n.split(" (")[0] for n, v in power if not v.passed]
        missed = [n.split(" (")[0] for n, v in power if v.passed]
        lines += ["", f"power: FAILED (detected) {', '.join(caught) or 'none'}; passed (not "
                  f"detected) {', '.join(missed) or 'none'}"]
    return lines
