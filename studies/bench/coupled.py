"""Benchmark of the reference scheme (issue 22): today's restore solver, the authors'
serialized transport and a learned first iterate, side by side on one scene, judged against
the perturbed ensemble of the reference (studies/ensemble/, docs/ensemble.md).

    .venv/bin/python -m studies.bench coupled [--scene studies/scenes/bench.toml] [--steps 10]
        [--out runs/bench_coupled] [--members 4] [--repeats 1] [--ensemble DIR]
        [--only 9 serialized-authors-today-s-solver]

First the ensemble of the scene's first ``--steps`` load steps in OUT/ensemble: ``--members``
runs of today's restore solver, member k ≥ 1 with every step's first Newton iterate perturbed
(``studies.ensemble.run_members``; its members are variant 1's runs, not run twice), their
tolerances measured (``Ensemble.measure``, saved as OUT/ensemble/ensemble.json: ``femxdem
compare --ensemble OUT/ensemble`` reads it). ``--ensemble DIR`` uses one made before (by
``femxdem ensemble``: its scene overrides are taken for every variant). Then each variant,
``--repeats`` times (repeat k with member k's perturbation: one draw of the path's chaos each,
so a cost is a median with its spread), every setting it depends on given explicitly:

  1. restore, today's solver: eq. 9 tangent, Anderson 4, extrapolated first iterate;
  9. the serialized transport of the authors (restore, today's solver);

and with ``--model MODEL`` (``femxdem train --kind response``, trained on other seeds' data:
issue 23) the learned first iterate:

 10. 1 with each step's first iterate from the model (coupled.fem.predictor).

A variant's number never changes (docs/results.md cites them): 2 (cheap trial rounds), 3
(+ the rate correction), 4 (two-pass), 5 (stall cut), 6 (the secant first iterate), 7 (rate
correction + stall cut), 8 (the secant Newton matrix along the iterate + the noise-aware
acceptance) and 11 (10 + 8's solver) were measured and deleted with their solver keys
(coupled.scene.RETIRED, RETIRED_VALUES). ``--only`` takes numbers or the variants' names as
folder slugs (the learned one without the model's hash).

Printed per variant (medians over the repeats, their range in brackets): the verdicts
(``studies.ensemble.judge``: PASS count, the worst quantity and its largest distance in units
of its tolerance; variant 1's runs are members, judged leave-one-out below the table), Newton
rounds per load step (every RVE round, failed ones included), full-solve
equivalents (DEM steps over those of the committed straight solves), DEM steps and their
ratio to variant 1's median, cut steps, the share of rounds in failed attempts, the
median distance of the first iterate to the committed increment (with a learned one, the
non-ML one's beside it and the step after which the model was off), wall per load step. Runs
that exist (summary.json) are kept: the study resumes.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

from coupled.scene import RETIRED, RETIRED_VALUES, load_scene
from rve_sampling.packing import packing_provider
from studies.cli import parse_overrides
from studies.ensemble import (BY_NAME, Ensemble, cost_lines, divergence_line, first_steps,
                              judge, leave_one_out, median_range, member_name, member_overrides,
                              ratio_text, run_cost, run_members, run_one,
                              tolerance_table, verdict_table)

TODAY = {"rve.update": "restore", "parallel.transport": "resident", "solver.anderson": 4,
         "solver.predictor": "extrapolate"}
# number -> (name, overrides); the numbers are fixed (the docs cite them), never reused
VARIANTS = {
    1: ("restore, today's solver", {}),
    9: ("serialized (authors), today's solver", {"parallel.transport": "serialized"}),
}
SERIALIZED = 9
LEARNED = {10: ("learned first iterate", {})}
# variants deleted with their solver keys: number -> (name, the key or key=value; its
# measurement is coupled.scene.RETIRED's or RETIRED_VALUES')
DELETED = {2: ("cheap trial rounds (trial_rate 0.3)", "solver.trial_rate"),
           3: ("cheap rounds + rate correction", "solver.rate_correction"),
           4: ("two-pass (corrections, then a straight re-solve)", "solver.two_pass"),
           5: ("stall cut", "solver.stall_cut"),
           6: ("secant first iterate", "solver.predictor=secant"),
           7: ("rate correction + stall cut", "solver.stall_cut"),
           8: ("secant along the iterate + noise-aware", "solver.secant"),
           11: ("learned first iterate + secant along the iterate + noise-aware",
                "solver.secant")}


def deleted_why(key: str) -> str:
    """When and why a DELETED variant's key (or key=value) was retired."""
    dotted, _, value = key.partition("=")
    sec, name = dotted.split(".")
    r = RETIRED_VALUES[(sec, name, value)] if value else RETIRED[(sec, name)]
    return f"{r.date}: {r.why}"


def slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=str(Path(__file__).parents[1] / "scenes" / "bench.toml"))
    ap.add_argument("--steps", type=int, default=10, help="load steps to run (0: all)")
    ap.add_argument("--out", default="runs/bench_coupled")
    add_members_option(ap)
    ap.add_argument("--repeats", type=int, default=1,
                    help="runs of each variant, repeat k with member k's perturbation (at "
                    "most --members: variant 1's repeats are the members)")
    ap.add_argument("--ensemble", metavar="DIR",
                    help="judge against this ensemble (femxdem ensemble's folder; its scene "
                    "overrides are used) instead of making one in OUT/ensemble")
    ap.add_argument("--json", help="write the table as JSON here too")
    ap.add_argument("--set", action="append", default=[], metavar="section.key=value",
                    help="scene overrides for every run (e.g. specimen.elements=[1,1,2])")
    ap.add_argument("--only", nargs="+", metavar="K",
                    help="run only these variants, by number or name slug (e.g. 9 or "
                    "serialized-authors-today-s-solver; 1 and the ensemble always run)")
    ap.add_argument("--model", help="a response model (femxdem train --kind response): adds "
                    "variant 10, the learned first iterate")
    a = ap.parse_args(argv)
    model, variants = None, dict(VARIANTS)
    if a.model:
        from surrogate import MatrixPredictor
        model = MatrixPredictor.load(a.model)
        if model.kind != "response":
            raise SystemExit(f"--model {a.model}: a model of kind 'response' gives the "
                             f"first iterate; this one is of kind {model.kind!r}")
        variants.update({k: (f"{name} ({model.data_hash[:8]})", over)
                         for k, (name, over) in LEARNED.items()})
    chosen = chosen_variants(a.only, variants)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.ensemble:
        ens = Ensemble.load(a.ensemble)
        common = {**ens.overrides, **parse_overrides(a.set), **TODAY}
    else:
        extra = parse_overrides(a.set)
        common = {**extra, **first_steps(load_scene(a.scene, extra), a.steps), **TODAY}
        ens = bench_ensemble(a.scene, out, common, a.members)
    if not 1 <= a.repeats <= len(ens.members):
        raise SystemExit(f"--repeats must be in 1..{len(ens.members)} (the members), "
                         f"got {a.repeats}")
    base = load_scene(a.scene, common)
    provide = packing_provider(log=lambda m: None)
    rows = []
    for k in chosen:
        name, over = variants[k]
        runs = []
        # variant 1's runs are all the members (the cost distribution others are read
        # against); the serialized transport (only slower, never other numbers) runs once
        repeats = len(ens.members) if k == 1 else 1 if k == SERIALIZED else a.repeats
        for r in range(repeats):
            folder = (Path(ens.members[member_name(r)]) if k == 1
                      else out / slug(name) / member_name(r))
            if k != 1:   # kept when finished, resumed when interrupted
                run_one(a.scene, folder,
                        {**common, **over, **member_overrides(base, r, ens.perturbation)},
                        log=lambda m: print(m, flush=True), provide=provide,
                        label=f"{k}. {name}, repeat {r}",
                        predictor=model if k in LEARNED else None)
            runs.append(row(k, name, folder, ens))
        rows.append(aggregate(k, name, runs))
    _print(rows, ens, a, base)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1, default=float))
    return 0


def chosen_variants(only, variants: dict) -> list[int]:
    """The numbers of the variants ``--only`` names (numbers or name slugs; a learned one's
    slug with or without the model's hash), with 1; all without ``--only``. A deleted
    number, a learned one without ``--model`` and an unknown name are refused."""
    if not only:
        return sorted(variants)
    names = {slug(name): k for table in (DELETED, LEARNED, variants)
             for k, (name, _) in table.items()}
    chosen = {1}
    for word in only:
        k = int(word) if word.isdigit() else names.get(word)
        if k in variants:
            chosen.add(k)
        elif k in DELETED:
            name, key = DELETED[k]
            raise SystemExit(f"--only {word}: variant {k} ({name}) was deleted with {key} on "
                             f"{deleted_why(key)}")
        elif k in LEARNED:
            raise SystemExit(f"--only {word}: variant {k} needs --model (a response model)")
        else:
            known = ", ".join(f"{k} ({slug(name)})" for k, (name, _) in variants.items())
            raise SystemExit(f"--only {word}: no such variant; the variants: {known}")
    return sorted(chosen)


def add_members_option(ap) -> None:
    ap.add_argument("--members", type=int, default=4,
                    help="K members of the ensemble in OUT/ensemble (at least 4; member 0 is "
                    "variant 1)")


def bench_ensemble(scene, out: Path, common: dict, members: int) -> Ensemble:
    """The ensemble of the benchmark's runs in ``out``/ensemble: ``members`` runs of the
    scene with ``common`` (finished ones kept, so a second benchmark on the same ``--out``
    reuses them), measured and saved there (ensemble.json)."""
    folder = out / "ensemble"
    print(f"== ensemble: {scene}, {members} members, load steps "
          f"{_steps_text(load_scene(scene, common))}, in {folder}", flush=True)
    folder.mkdir(parents=True, exist_ok=True)
    ran = run_members(scene, folder, range(members), common,
                      log=lambda m: print("  " + m, flush=True))
    ens = Ensemble.measure(scene, ran, common)
    ens.save(folder)
    return ens


def _steps_text(scene) -> str:
    strains = scene.load_strains
    return f"1–{len(strains)} (to ε_a = {100 * strains[-1]:.3g} %)"


def member_zero(ens: Ensemble) -> Path:
    """Member 0 of the ensemble: the scene with today's solver, variant 1."""
    return Path(ens.members[member_name(0)])


def attempts(folder) -> list[dict]:
    """The committed attempts of a restore run, from its RVE log: per attempt, each round's
    iterate's distance to the committed one, |H_k − H*| / |H*| (Frobenius norm over all
    Gauss points' ∇Δu), and the rounds' force residuals (summary.json)."""
    from data_schema import read_records
    folder = Path(folder)
    rec = read_records(folder / "rve_log.h5", ["iteration", "gauss_point", "grad_du",
                                               "committed"])
    residuals = json.loads((folder / "summary.json").read_text())["newton_residuals"]
    gp, it = rec["gauss_point"], rec["iteration"]
    points = np.unique(gp)
    committed = {g: np.flatnonzero((gp == g) & rec["committed"].astype(bool)) for g in points}
    own = {g: np.flatnonzero(gp == g) for g in points}
    out = []
    for j, rf in enumerate(residuals):
        n = len(rf)
        h = np.zeros((n, len(points), 3, 3))
        for p, g in enumerate(points):
            c = committed[g][j]
            rows = own[g][np.searchsorted(own[g], c) - n + 1: np.searchsorted(own[g], c) + 1]
            # (a cut step's sub-steps go on counting the failed attempt's iterations)
            if len(rows) != n or not np.all(np.diff(it[rows]) == 1):
                raise ValueError(f"{folder}: attempt {j} of point {g} is not {n} consecutive "
                                 "rounds")
            h[:, p] = rec["grad_du"][rows]
        star = np.linalg.norm(h[-1])
        out.append({"distance": [float(np.linalg.norm(h[k] - h[-1]) / star) for k in range(n)],
                    "rf": [float(f) for f in rf]})
    return out


def logged_first_distances(folder: Path) -> list[float]:
    """The committed attempts' first-iterate distances read from the RVE log, for runs made
    before summary.json recorded them (:func:`attempts`; [] where it cannot tell)."""
    try:
        return [a["distance"][0] for a in attempts(folder)]
    except (ValueError, IndexError, KeyError, FileNotFoundError):
        return []


def row(k, name, folder, ens: Ensemble) -> dict:
    s = json.loads((folder / "summary.json").read_text())
    c = run_cost(folder)
    v = judge(folder, ens)
    first = s.get("first_iterate") or {}
    med = lambda v: float(np.median(v)) if v else None  # noqa: E731
    return dict(k=k, variant=name, folder=str(folder), rounds_per_step=c["rounds_per_step"],
                rounds=c["rounds"], cut_steps=c["cut_steps"], dem_steps=c["dem_steps"],
                solve_equivalents=c["solve_equivalents"],
                failed_share=(c["failed_attempt_rounds"] / c["rounds"]
                              if c["failed_attempt_rounds"] is not None else None),
                solves=c["dem_solves"], seconds_per_step=s["seconds_per_step"],
                outside_share=s["outside_dem_stepping_share"], completed=s["completed"],
                passed=v.passed, worst=v.worst, worst_label=BY_NAME[v.worst].label,
                distance=v.distance, verdict=v.line(), cost=v.cost, quantities=v.rows,
                first_distance=med([d for d in first.get("distance", []) if d is not None]
                                   or logged_first_distances(folder)),
                nonml_distance=med([d for d in first.get("nonml_distance", [])
                                    if d is not None]),
                learned_off=first.get("learned_off_after_step"))


def verdict_cells(r: dict) -> str:
    """Table cells: verdict | worst quantity (× its tolerance) | rounds / step and DEM steps
    as ratios to the members' median (spread)."""
    return (f"{'PASS' if r['passed'] else 'FAIL'} | {r['worst_label']} "
            f"({r['distance']:.2f} ×) | {ratio_text(r['cost'], 'rounds_per_step')} | "
            f"{ratio_text(r['cost'], 'dem_steps')}")


VERDICT_HEAD = ("verdict | worst quantity (distance, × its tolerance) | rounds / step vs "
                "members' median (spread) | DEM steps vs median (spread)")


def ensemble_lines(ens: Ensemble) -> list[str]:
    """What the verdicts stand on: the tolerances, the members' cost, their divergence and
    their leave-one-out verdicts (the false-fail check)."""
    return ["", f"ensemble: {len(ens.members)} members ({', '.join(ens.members.values())})",
            divergence_line(ens), "", *tolerance_table(ens), "", *cost_lines(ens), "",
            "the members judged against each other (leave-one-out):", "",
            *verdict_table(leave_one_out(ens))]


def aggregate(k, name, runs: list[dict]) -> dict:
    """A variant's repeats as one row: each cost's median and range, the verdicts' PASS count
    and their worst quantity at its largest distance."""
    worst = max(runs, key=lambda r: r["distance"])
    return dict(k=k, variant=name, runs=runs, passed=sum(r["passed"] for r in runs),
                repeats=len(runs), worst_label=worst["worst_label"], distance=worst["distance"],
                completed=all(r["completed"] for r in runs),
                **{key: median_range(runs, key) for key in ("rounds_per_step", "solve_equivalents",
                                              "dem_steps", "cut_steps", "failed_share",
                                              "first_distance", "nonml_distance",
                                              "seconds_per_step")},
                learned_off=[r["learned_off"] for r in runs])


def _spread(s, fmt="{:.1f}", scale=1.0) -> str:
    if s is None:
        return "–"
    text = fmt.format(scale * s["median"])
    if s["max"] > s["min"]:
        text += f" ({fmt.format(scale * s['min'])}–{fmt.format(scale * s['max'])})"
    return text


def _first_cell(r) -> str:
    """Median first-iterate distance; with a learned one, the non-ML one's beside it and the
    steps after which the model was off."""
    text = _spread(r["first_distance"], "{:.1f} %", 100.0)
    if r["nonml_distance"] is None:
        return text
    off = [str(x) for x in r["learned_off"] if x is not None]
    after = f"; off after step {', '.join(off)}" if off else ""
    return f"{text} ({_spread(r['nonml_distance'], '{:.1f} %', 100.0)}{after})"


def _ratio(s, ref) -> str:
    if s is None or ref is None or not ref["median"]:
        return "–"
    text = f"{s['median'] / ref['median']:.2f}"
    if s["max"] > s["min"]:
        text += f" ({s['min'] / ref['median']:.2f}–{s['max'] / ref['median']:.2f})"
    return text


def _print(rows, ens: Ensemble, a, base) -> None:
    ref = next(r for r in rows if r["k"] == 1)
    print("\n| variant | runs PASS | worst quantity (largest distance, × its tolerance) | "
          "rounds / step | full-solve equivalents | DEM steps vs 1 | cut steps | rounds in "
          "failed attempts | first iterate's distance to the committed increment (the "
          "non-ML one's) | s / load step |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        member = " (members)" if r["k"] == 1 else ""
        print(f"| {r['k']}. {r['variant']}{member} | {r['passed']}/{r['repeats']} | "
              f"{r['worst_label']} ({r['distance']:.2f} ×) | {_spread(r['rounds_per_step'])} | "
              f"{_spread(r['solve_equivalents'], '{:.2f}')} | "
              f"{_ratio(r['dem_steps'], ref['dem_steps'])} | "
              f"{_spread(r['cut_steps'], '{:.0f}')} | "
              f"{_spread(r['failed_share'], '{:.0f} %', 100.0)} | "
              f"{_first_cell(r)} | {_spread(r['seconds_per_step'])} |")
    print("\nmedians over the repeats (their range in brackets); variant 1's runs are the "
          "ensemble's members, judged against an ensemble that holds them (the leave-one-out "
          "verdicts below are their honest check)")
    print("\n".join(ensemble_lines(ens)))
    print(f"scene {a.scene}, {len(base.load_strains)} load steps (to ε_a = "
          f"{100 * base.load_strains[-1]:.3g} %), {base.specimen.elements} elements, "
          f"{base.rve.particles}-particle RVEs, {base.rve.steps_per_strain:g} DEM steps per "
          f"unit strain, backend {base.parallel.backend}")


if __name__ == "__main__":
    sys.exit(main())
