"""Benchmark of coupled runs: the reference scheme's solvers, the cheaper schemes and the
authors' serialized transport, side by side on one scene, judged with a measured band.

    .venv/bin/python studies/bench_coupled.py [--scene studies/scenes/bench.toml] [--steps 10]
        [--out runs/bench_coupled] [--only 1 4 6]

First the band of the scene's first ``--steps`` load steps (studies/band.py: three runs of
today's restore solver that differ only in settings that should not matter; its "reference"
member is variant 1 below, not run twice). Then each variant, one after the other in this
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

Printed per variant: Newton rounds per load step (every RVE round: failed attempts and noise
probes included), cut steps, DEM steps, wall per load step, the ratio to serialized, the share
outside DEM stepping, rounds and DEM steps as a ratio of variant 1, and max / mean |Δσ_a| /
peak against the band with its verdict. Runs that exist (summary.json) are kept: the study
resumes.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from coupled.run import run_scene
from coupled.scene import load_scene
from studies.band import Band, band_line, judge, make_band, run_cost
from studies.cli import parse_overrides, first_steps, packing_provider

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
    ap.add_argument("--json", help="write the table as JSON here too")
    ap.add_argument("--set", action="append", default=[], metavar="section.key=value",
                    help="scene overrides for every run (e.g. specimen.elements=[1,1,2])")
    ap.add_argument("--only", type=int, nargs="+", metavar="K",
                    help="run only these variants (1-based; 1 and the band always run)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    extra = parse_overrides(a.set)
    base = load_scene(a.scene, extra)
    common = {**extra, **first_steps(base, a.steps), **TODAY}
    print(f"== band: {a.scene}, first {common['loading.steps']} steps", flush=True)
    band = make_band(a.scene, out / "band", common, log=lambda m: print("  " + m, flush=True))
    provide = packing_provider(log=lambda m: None)
    chosen = sorted(set(a.only or range(1, len(VARIANTS) + 1)) | {1})
    rows = []
    for k in chosen:
        name, over = VARIANTS[k - 1]
        folder = Path(band.members["reference"]) if k == 1 else out / slug(name)
        if not (folder / "summary.json").exists():
            print(f"== {k}. {name}", flush=True)
            run_scene(load_scene(a.scene, {**common, **over}), folder, provide, overwrite=True,
                      log=lambda m: print("  " + m, flush=True) if m.startswith("step") else None)
        rows.append(row(k, name, folder, band))
    _print(rows, band, a, base)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


def row(k, name, folder, band: Band) -> dict:
    s = json.loads((folder / "summary.json").read_text())
    c = run_cost(folder)
    from studies.band import median
    ok, line, dist = judge(folder, band)
    mid = median(dist)
    return dict(k=k, variant=name, folder=str(folder), rounds_per_step=c["rounds_per_step"],
                rounds=c["rounds"], cut_steps=c["cut_steps"], dem_steps=c["dem_steps"],
                solves=c["dem_solves"], seconds_per_step=s["seconds_per_step"],
                outside_share=s["outside_dem_stepping_share"], completed=s["completed"],
                max_of_peak=mid.max_of_peak, mean_of_peak=mid.mean_of_peak, eps_q=mid.eps_q,
                within_band=ok, verdict=line,
                noise=s.get("noise"))


def _print(rows, band: Band, a, base) -> None:
    ref = next(r for r in rows if r["k"] == 1)
    ser = next((r for r in rows if r["k"] == 6), None)
    print("\n| variant | rounds / step | cut steps | DEM steps | rounds vs 1 | DEM steps vs 1 | "
          "s / load step | vs serialized | outside DEM stepping | max / mean |Δσ_a| / peak, ε_q "
          "(median over the band's runs) | band |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        vs_ser = f"{r['seconds_per_step'] / ser['seconds_per_step']:.2f}" if ser else "–"
        eq = "–" if r["eps_q"] is None else f"{100 * r['eps_q']:.2f} %"
        print(f"| {r['k']}. {r['variant']} | {r['rounds_per_step']:.1f} | {r['cut_steps']} | "
              f"{r['dem_steps']} | {r['rounds'] / ref['rounds']:.2f} | "
              f"{r['dem_steps'] / ref['dem_steps']:.2f} | {r['seconds_per_step']:.1f} | "
              f"{vs_ser} | {100 * r['outside_share']:.1f} % | {100 * r['max_of_peak']:.2f} / "
              f"{100 * r['mean_of_peak']:.2f} % / "
              f"{eq} | "
              f"{'PASS' if r['within_band'] else 'FAIL'} |")
    print("\n" + band_line(band))
    print(f"scene {a.scene}, first {a.steps} load steps, {base.specimen.elements} elements, "
          f"{base.rve.particles}-particle RVEs, {base.rve.steps_per_strain:g} DEM steps per "
          f"unit strain, backend {base.parallel.backend}")


if __name__ == "__main__":
    sys.exit(main())
