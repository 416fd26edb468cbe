"""A setting judged by pairs: every member of an ensemble run again with the setting and
nothing else changed (the same perturbation seed), each pair compared (docs/ensemble.md,
"Paired runs").

A setting that changes a run only from some event on — ``solver.keep_cut`` from the first
step cut — leaves a run without that event the same run, bit for bit. One run of it against
the members' spread is then a draw where it differs and no information where it does not;
over pairs (common random numbers) its cost is measured as the ratio of each pair, and the
sign test over the pairs whose cost differs says whether the setting is cheaper or a draw. Each
setting run is also judged by the verdict, against the ensemble without its own pair
(K − 1 members, their own tolerances, as the leave-one-out check), so that no run is judged
against a member that shares its path.

    python -m studies.ensemble.paired studies/ensembles/default studies/ensembles/default-keep-cut
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from .quantities import BY_NAME, RunQuantities, read_quantities, run_cost
from .tolerance import MIN_MEMBERS, Ensemble, tolerances
from .verdict import judge_against

SIGN_TEST_LEVEL = 0.05
"""One-sided level of the sign test that calls a setting cheaper (or costlier) than its pairs."""


def setting_runs(folder) -> dict[str, Path]:
    """The finished member runs in ``folder`` (``member-KK``, as ``femxdem ensemble`` or
    :func:`studies.ensemble.members.run_members` with chosen members writes them): {name: folder}.
    Pairs need no whole ensemble: a member whose base run has no cut is the same run with
    keep_cut, so the pairs that can differ may be run alone."""
    return {p.name: p for p in sorted(Path(folder).glob("member-*"))
            if (p / "summary.json").exists() and (p / "results.nc").exists()}


def pair_rows(base: Ensemble, setting: dict[str, Path],
              kept_out: dict[str, Path] | None = None) -> list[dict]:
    """Per member present in both: its DEM steps, rounds and cut steps without and with the
    setting, their ratio, whether the two runs are the same (every curve and the ε_q field
    equal), and the verdict on the setting run against the base ensemble without that
    member. ``kept_out``: pair these runs of the base's scene instead (kept out of the
    ensemble, so judged against all its members)."""
    runs = dict(zip(base.members, base.runs()))
    tol = None   # a member's pair: the others' own tolerances, measured per pair
    if kept_out is None:
        pool = {n: (runs[n], base.costs[n]) for n in base.members}
    else:
        pool = {n: (q, run_cost(f, q)) for n, f in kept_out.items()
                for q in [read_quantities(f)]}
        # a kept-out run is no member: every pair is judged against all of them, once measured
        tol = tolerances(list(runs.values()), refuse_degenerate=False,
                           minimum=MIN_MEMBERS - 1)
    rows = []
    for name in [n for n in pool if n in setting]:
        theirs, a = pool[name]
        mine = read_quantities(setting[name])
        b = run_cost(setting[name], mine)
        _, worst = judge_against(mine, [q for n, q in runs.items() if n != name], tol)
        rows.append(dict(member=name, dem_steps=a["dem_steps"], dem_steps_setting=b["dem_steps"],
                         ratio=b["dem_steps"] / a["dem_steps"], rounds=a["rounds"],
                         rounds_setting=b["rounds"], cut_steps=a["cut_steps"],
                         cut_steps_setting=b["cut_steps"], same=_same(theirs, mine),
                         passed=worst["distance"] <= 1, worst=BY_NAME[worst["name"]].label,
                         distance=worst["distance"]))
    return rows


def _same(a: RunQuantities, b: RunQuantities) -> bool:
    return all(np.array_equal(getattr(a, k), getattr(b, k))
               for k in ("strain", "sigma_a", "eps_v", "eps_q"))


def summary(rows: list[dict]) -> dict:
    """The paired ratios' median and range; of the pairs whose DEM steps differ, how many
    the setting made cheaper, and the one-sided sign-test p-values of "cheaper" and of
    "costlier". A pair may end with the same results at another cost (keep_cut: the same
    committed halves without the failed attempts), so the count goes by the cost."""
    from scipy.stats import binomtest
    cheaper = sum(r["ratio"] < 1 for r in rows)
    costlier = sum(r["ratio"] > 1 for r in rows)
    n = cheaper + costlier   # ties (the same DEM steps) say nothing either way
    p = (lambda k: binomtest(k, n, 0.5, alternative="greater").pvalue if n else 1.0)
    ratios = np.array([r["ratio"] for r in rows])
    return dict(pairs=len(rows), same=sum(r["same"] for r in rows), cheaper=cheaper,
                costlier=costlier, p_cheaper=p(cheaper), p_costlier=p(costlier),
                median=float(np.median(ratios)), low=float(ratios.min()),
                high=float(ratios.max()), passed=sum(r["passed"] for r in rows))


def verdict_line(s: dict) -> str:
    """CHEAPER / COSTLIER / NO SAVING, with the counts that make it."""
    if s["p_cheaper"] < SIGN_TEST_LEVEL:
        word = "CHEAPER"
    elif s["p_costlier"] < SIGN_TEST_LEVEL:
        word = "COSTLIER"
    else:
        word = "NO SAVING"
    return (f"{word}: {s['cheaper']} of the {s['cheaper'] + s['costlier']} pairs whose DEM "
            f"steps differ cheaper (sign test p = {s['p_cheaper']:.3g}; costlier p = "
            f"{s['p_costlier']:.3g}), {s['same']} of {s['pairs']} with the same results; "
            f"DEM steps ratio median "
            f"{s['median']:.2f} ({s['low']:.2f}–{s['high']:.2f}); the verdict passes "
            f"{s['passed']} of {s['pairs']} setting runs")


def markdown(base_dir, setting_dir, rows: list[dict], s: dict) -> str:
    out = [f"# Paired runs: {setting_dir} against {base_dir}", "",
           "Each member run again with the setting, the same perturbation; its verdict is "
           # (the name of the module when the archives' paired tables were made: the
           # tables stay the same, studies/ensembles/*-keep-cut/paired*.md)
           "against the ensemble without that member (studies/paired.py).", "",
           f"**{verdict_line(s)}**", "",
           "| member | DEM steps | with the setting | ratio | rounds | with | cut steps | with "
           "| same results | verdict (worst quantity, × T) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['member']} | {r['dem_steps']:.4g} | {r['dem_steps_setting']:.4g} | "
                   f"{r['ratio']:.3f} | {r['rounds']} | {r['rounds_setting']} | {r['cut_steps']} "
                   f"| {r['cut_steps_setting']} | {'yes' if r['same'] else 'no'} | "
                   f"{'PASS' if r['passed'] else 'FAIL'} ({r['worst']}, {r['distance']:.2f}) |")
    return "\n".join(out) + "\n"


def figure(groups: dict[str, list[dict]], path) -> None:
    """DEM steps of each pair, without the setting against with it, one marker per group
    of pairs (a scene's members, its kept-out runs); below the diagonal: cheaper."""
    from coupled.figures import figure as new_figure, save
    fig, (ax,) = new_figure(width=5.2, height=4.6)
    top = max(max(r["dem_steps"], r["dem_steps_setting"]) for rows in groups.values()
              for r in rows) * 1.05
    low = min(min(r["dem_steps"], r["dem_steps_setting"]) for rows in groups.values()
              for r in rows) * 0.9
    ax.plot([low, top], [low, top], color="0.6", lw=1, zorder=0)
    for (label, rows), marker in zip(groups.items(), "osD^v<>"):
        ax.scatter([r["dem_steps"] for r in rows], [r["dem_steps_setting"] for r in rows],
                   marker=marker, label=f"{label} ({len(rows)})", alpha=0.8)
    ax.set(xlim=(low, top), ylim=(low, top), xlabel="DEM steps, reference run",
           ylabel="DEM steps, the same run with the setting",
           title="Paired runs: below the diagonal the setting is cheaper")
    ax.legend(fontsize=8, loc="upper left")
    save(fig, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", metavar="BASE SETTING", help="pairs of folders: "
                    "the ensemble's (its ensemble.json and members), then the folder of the "
                    "same members' runs with the setting (femxdem ensemble … --set KEY=VALUE, "
                    "or some of them, as member-KK); several pairs of folders may follow")
    ap.add_argument("--kept-out", action="store_true", help="pair the kept-out runs "
                    "(BASE/kept_out and SETTING/kept_out) instead of the members")
    ap.add_argument("--out", help="also write the tables to this markdown file")
    ap.add_argument("--figure", help="draw every pair, the members' and the kept-out runs', "
                    "of every BASE SETTING into this PNG")
    a = ap.parse_args(argv)
    if len(a.folders) % 2:
        ap.error("folders come in pairs: BASE SETTING [BASE SETTING ...]")
    tables, groups = [], {}
    for base_dir, setting_dir in zip(a.folders[::2], a.folders[1::2]):
        base, setting_dir = Ensemble.load(base_dir), Path(setting_dir)
        members = pair_rows(base, setting_runs(setting_dir)) \
            if a.figure or not a.kept_out else []
        kept = pair_rows(base, setting_runs(setting_dir / "kept_out"),
                         setting_runs(Path(base_dir) / "kept_out")) \
            if a.figure or a.kept_out else []
        rows = kept if a.kept_out else members
        if not rows:
            raise SystemExit(f"{base_dir} and {setting_dir} have no "
                             f"{'kept-out run' if a.kept_out else 'member'} in common")
        tables.append(markdown(base_dir, setting_dir, rows, summary(rows)))
        groups.update({f"{Path(base_dir).name}, {what}": g for what, g in
                       (("members", members), ("kept-out runs", kept)) if g})
    md = "\n".join(tables)
    print(md)
    if a.out:
        Path(a.out).write_text(md)
    if a.figure:
        figure(groups, a.figure)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
