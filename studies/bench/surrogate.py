"""Benchmark of the warm start (a learned Newton matrix): today's pure restore solver and the
warm start side by side on one scene, judged against the perturbed ensemble of the reference
(studies/ensemble/, docs/ensemble.md).

    .venv/bin/python -m studies.bench surrogate --model MODEL.pt
        [--scene studies/scenes/bench.toml] [--steps 10] [--out runs/bench_surrogate]
        [--members 4] [--set section.key=value ...]

The model must be trained on data that does not come from these runs (e.g. restore logs of
another packing seed: docs/surrogate.md). The ensemble (OUT/ensemble, ``--members`` runs)
is that of studies/bench/coupled.py: give both scripts the same ``--out`` and the runs are
shared (a finished run is kept: the study resumes). The warm start's folder is named after
the model's data hash, so another model runs anew.

  1. pure restore, today's solver (eq. 9 matrix, Anderson 4, extrapolated first iterate):
     member 0 of the ensemble;
  3. the warm start: 1 with the learned Newton matrix wherever the model is trusted (eq. 9
     where it is not).

(2, the non-ML solver of the secant Newton matrix along the iterate and the noise-aware
convergence, and 3's use of it were measured and retired on 2026-12-24:
coupled.scene.RETIRED.)

Printed: the verdict of each (``studies.ensemble.judge``: PASS/FAIL, the worst quantity and
its distance in units of its tolerance), rounds per load step, cut steps, DEM steps, rounds
per step and DEM steps as ratios to the members' median with their spread, worker seconds,
wall per load step, the ratios to 1, the learned matrix's use (Gauss-point iterations
shaped by it, and fall-backs), and the issue's targets. ``rounds_per_step.png``: the
rounds each committed (sub)step took, for both.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from coupled.run import run_scene
from coupled.scene import load_scene
from data_schema import read_records
from rve_sampling.packing import packing_provider
from studies.bench.coupled import (TODAY, VERDICT_HEAD, add_members_option, bench_ensemble,
                                   ensemble_lines, member_zero, row, verdict_cells)
from studies.cli import parse_overrides
from studies.ensemble import first_steps

TARGETS = {"rounds vs 1": 0.5, "DEM steps vs 1": 0.5, "wall vs 1": 0.55}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="MODEL.pt from femxdem train")
    ap.add_argument("--scene", default=str(Path(__file__).parents[1] / "scenes" / "bench.toml"))
    ap.add_argument("--steps", type=int, default=10, help="load steps to run (0: all)")
    ap.add_argument("--out", default="runs/bench_surrogate")
    add_members_option(ap)
    ap.add_argument("--set", action="append", default=[], metavar="section.key=value",
                    help="scene overrides for every run (e.g. loading.test=pbc)")
    ap.add_argument("--json", help="write the table as JSON here too")
    a = ap.parse_args(argv)
    from data_schema import SCHEMA_VERSION
    from surrogate import MatrixPredictor
    predictor = MatrixPredictor.load(a.model)
    predictor.check_schema(SCHEMA_VERSION)   # refused before any DEM runs
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    extra = parse_overrides(a.set)
    base = load_scene(a.scene, extra)
    common = {**extra, **first_steps(base, a.steps), **TODAY}
    say = lambda m: print("  " + m, flush=True)  # noqa: E731
    ens = bench_ensemble(a.scene, out, common, a.members)
    provide = packing_provider(log=lambda m: None)
    variants = [
        (1, "pure restore, today's solver", member_zero(ens), {}, None),
        (3, "warm start: learned Newton matrix (eq. 9 where unsure)",
         out / f"warm-start-{predictor.data_hash[:8]}", {}, predictor),
    ]
    rows = []
    for k, name, folder, over, pred in variants:
        if not (folder / "summary.json").exists():
            print(f"== {k}. {name}", flush=True)
            run_scene(load_scene(a.scene, {**common, **over}), folder, provide, overwrite=True,
                      predictor=pred, log=lambda m: say(m) if m.startswith("step") else None)
        summary = json.loads((folder / "summary.json").read_text())
        rows.append({**row(k, name, folder, ens), "predictor": summary.get("predictor"),
                     "worker_seconds": summary["time_breakdown"]["dem"]})
    _print(rows, ens, a, base, predictor)
    plot_rounds(rows, out / "rounds_per_step.png")
    print(f"\nwrote {out / 'rounds_per_step.png'}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


def rounds_per_substep(folder) -> np.ndarray:
    """RVE rounds of every committed (sub)step as the solve log holds them (failed attempts
    and noise probes included): the number of distinct trials logged for it. The table's
    rounds are summary.json's trials_total, which counts every round the solver asked for."""
    r = read_records(Path(folder) / "rve_log.h5", ["step", "iteration", "committed"])
    trials = ~np.asarray(r["committed"], bool)
    steps, it = np.asarray(r["step"])[trials], np.asarray(r["iteration"])[trials]
    return np.array([len(np.unique(it[steps == s])) for s in np.unique(steps)])


def _print(rows, ens, a, base, predictor) -> None:
    r1, w = rows
    print(f"\n| variant | {VERDICT_HEAD} | rounds / step | cut steps | DEM steps | rounds vs 1 | "
          "DEM steps vs 1 | worker s | s / load step (vs 1) | learned matrix: points shaped "
          "/ fall-backs |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        p = r["predictor"]
        use = "–" if not p else f"{p['learned_points']} / {p['fallback_points']}"
        print(f"| {r['k']}. {r['variant']} | {verdict_cells(r)} | "
              f"{r['rounds_per_step']:.1f} | {r['cut_steps']} | "
              f"{r['dem_steps']} | {r['rounds'] / r1['rounds']:.2f} | "
              f"{r['dem_steps'] / r1['dem_steps']:.2f} | "
              f"{r['worker_seconds']:.0f} | {r['seconds_per_step']:.1f} "
              f"({r['seconds_per_step'] / r1['seconds_per_step']:.2f}) | {use} |")
    print("\n".join(ensemble_lines(ens)))
    got = {"rounds vs 1": w["rounds"] / r1["rounds"], "DEM steps vs 1": w["dem_steps"] / r1["dem_steps"],
           "wall vs 1": w["seconds_per_step"] / r1["seconds_per_step"]}
    print("targets of the warm start: " + ", ".join(
        f"{k} {v:.2f} (<= {TARGETS[k]}: {'met' if v <= TARGETS[k] else 'NOT met'})"
        for k, v in got.items()) + f", ensemble {'PASS' if w['passed'] else 'FAIL'} "
        f"(worst: {w['worst_label']}, {w['distance']:.2f} × its tolerance)")
    print(f"model {predictor!r}; validation: {json.dumps(_short(predictor.validation))}")
    print(f"scene {a.scene} {' '.join(a.set)}, first {a.steps} load steps, "
          f"{base.specimen.elements} elements, {base.rve.particles}-particle RVEs")


def _short(v: dict) -> dict:
    return {k: round(x, 3) if isinstance(x, float) else x for k, x in v.items()}


def plot_rounds(rows, path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(7, 4), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for i, r in enumerate(rows):
        n = rounds_per_substep(r["folder"])
        ax.plot(np.arange(1, len(n) + 1) + (i - 1) * 0.08, n, "o-", label=
                f"{r['variant']} ({int(n.sum())} rounds)")
    ax.set_xlabel("committed (sub)step")
    ax.set_ylabel("RVE rounds in the solve log")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


if __name__ == "__main__":
    sys.exit(main())
