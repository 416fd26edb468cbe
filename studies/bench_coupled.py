"""Benchmark of coupled runs: the reference scheme's solvers, the cheaper schemes and the
authors' serialized transport, side by side on one scene, judged against the perturbed
ensemble of the reference (studies/ensemble.py, docs/ensemble.md).

    .venv/bin/python studies/bench_coupled.py [--scene studies/scenes/bench.toml] [--steps 10]
        [--out runs/bench_coupled] [--members 4] [--only 1 4 6]

First the ensemble of the scene's first ``--steps`` load steps in OUT/ensemble: ``--members``
runs of today's restore solver, member k ≥ 1 with every step's first Newton iterate perturbed
(``studies.ensemble.run_members``; its member 0 is variant 1 below, not run twice), their
tolerances measured (``Ensemble.measure``, saved as OUT/ensemble/ensemble.json: ``femxdem
compare --ensemble OUT/ensemble`` reads it). Then each variant, one after the other in this
process, with every setting it depends on given explicitly (independent of the scene's
defaults):

  1. restore, today's solver: eq. 9 tangent, Anderson 4, extrapolated first iterate;
  2. + the secant Newton matrix alone (softened along the current iterate by the point's
     last committed secant ratio, floor 5 % of eq. 9, rise-guarded: coupled/fem/secant.py);
  3. + the noise-aware convergence alone (σ̂ measured at stalled tails, at most once a step;
     stagnation exit after 2 iterations without progress beyond σ̂, within rtol + 2σ̂ and at
     most 2·rtol; noise-regularized Anderson);
  4. the new solver: 2 and 3 together;
  5. incremental updates (today's solver; RVE checkpoint every 10 commits);
  6. the serialized transport of the authors (restore, today's solver).

Printed per variant: the verdict (``studies.ensemble.judge``: PASS/FAIL, the worst quantity and
its distance in units of its tolerance; variant 1, a member, is judged against an ensemble
that holds it — the members' leave-one-out verdicts below the table are its honest check),
Newton rounds per load step (every RVE round: failed attempts and noise probes included), cut
steps, DEM steps, rounds per step and DEM steps as a ratio to the members' median with their
spread (the ratios to the members' max and min), wall per load step, the ratio to
serialized, the share outside DEM stepping, rounds and DEM steps as a ratio of variant 1.
Runs that exist (summary.json) are kept: the study resumes.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from coupled.run import run_scene
from coupled.scene import load_scene
from studies.cli import parse_overrides, first_steps, packing_provider
from studies.compare import ratio_text
from studies.ensemble import (BY_NAME, Ensemble, cost_lines, divergence_line, judge,
                              leave_one_out, member_name, run_cost, run_members,
                              tolerance_table, verdict_table)

TODAY = {"rve.update": "restore", "parallel.transport": "resident", "solver.secant": False,
         "solver.noise_every": 0, "solver.anderson": 4, "solver.predictor": "extrapolate"}
NOISE_AWARE = {"solver.noise_every": 1, "solver.stagnation": 2, "solver.noise_k": 2.0,
               "solver.noise_cap": 1.0, "solver.anderson_noise": True}
SECANT = {"solver.secant": True, "solver.secant_mode": "iterate", "solver.secant_floor": 0.05}
VARIANTS = [
    ("restore, today's solver", {}),
    ("restore + secant along the iterate", SECANT),
    ("restore + noise-aware convergence", NOISE_AWARE),
    ("restore, new solver (iterate secant + noise-aware)", {**SECANT, **NOISE_AWARE}),
    ("incremental, today's solver", {"rve.update": "incremental", "rve.checkpoint_every": 10}),
    ("serialized (authors), today's solver", {"parallel.transport": "serialized"}),
]


def slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=str(Path(__file__).parent / "scenes" / "bench.toml"))
    ap.add_argument("--steps", type=int, default=10, help="load steps to run (0: all)")
    ap.add_argument("--out", default="runs/bench_coupled")
    add_members_option(ap)
    ap.add_argument("--json", help="write the table as JSON here too")
    ap.add_argument("--set", action="append", default=[], metavar="section.key=value",
                    help="scene overrides for every run (e.g. specimen.elements=[1,1,2])")
    ap.add_argument("--only", type=int, nargs="+", metavar="K",
                    help="run only these variants (1-based; 1 and the ensemble always run)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    extra = parse_overrides(a.set)
    base = load_scene(a.scene, extra)
    common = {**extra, **first_steps(base, a.steps), **TODAY}
    ens = bench_ensemble(a.scene, out, common, a.members)
    provide = packing_provider(log=lambda m: None)
    chosen = sorted(set(a.only or range(1, len(VARIANTS) + 1)) | {1})
    rows = []
    for k in chosen:
        name, over = VARIANTS[k - 1]
        folder = member_zero(ens) if k == 1 else out / slug(name)
        if not (folder / "summary.json").exists():
            print(f"== {k}. {name}", flush=True)
            run_scene(load_scene(a.scene, {**common, **over}), folder, provide, overwrite=True,
                      log=lambda m: print("  " + m, flush=True) if m.startswith("step") else None)
        rows.append(row(k, name, folder, ens))
    _print(rows, ens, a, base)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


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


def row(k, name, folder, ens: Ensemble) -> dict:
    s = json.loads((folder / "summary.json").read_text())
    c = run_cost(folder)
    v = judge(folder, ens)
    return dict(k=k, variant=name, folder=str(folder), rounds_per_step=c["rounds_per_step"],
                rounds=c["rounds"], cut_steps=c["cut_steps"], dem_steps=c["dem_steps"],
                solves=c["dem_solves"], seconds_per_step=s["seconds_per_step"],
                outside_share=s["outside_dem_stepping_share"], completed=s["completed"],
                passed=v.passed, worst=v.worst, worst_label=BY_NAME[v.worst].label,
                distance=v.distance, verdict=v.line(), cost=v.cost, quantities=v.rows,
                noise=s.get("noise"))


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


def _print(rows, ens: Ensemble, a, base) -> None:
    ref = next(r for r in rows if r["k"] == 1)
    ser = next((r for r in rows if r["k"] == 6), None)
    print(f"\n| variant | {VERDICT_HEAD} | rounds / step | cut steps | DEM steps | rounds vs 1 | "
          "DEM steps vs 1 | s / load step | vs serialized | outside DEM stepping |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        vs_ser = f"{r['seconds_per_step'] / ser['seconds_per_step']:.2f}" if ser else "–"
        member = " (member 0)" if r["k"] == 1 else ""
        print(f"| {r['k']}. {r['variant']}{member} | {verdict_cells(r)} | "
              f"{r['rounds_per_step']:.1f} | {r['cut_steps']} | "
              f"{r['dem_steps']} | {r['rounds'] / ref['rounds']:.2f} | "
              f"{r['dem_steps'] / ref['dem_steps']:.2f} | {r['seconds_per_step']:.1f} | "
              f"{vs_ser} | {100 * r['outside_share']:.1f} % |")
    print("\n".join(ensemble_lines(ens)))
    print(f"scene {a.scene}, first {a.steps} load steps, {base.specimen.elements} elements, "
          f"{base.rve.particles}-particle RVEs, {base.rve.steps_per_strain:g} DEM steps per "
          f"unit strain, backend {base.parallel.backend}")


if __name__ == "__main__":
    sys.exit(main())
