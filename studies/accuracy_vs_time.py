"""What accuracy costs in time (issue 7): one scene, the knobs that trade one for the other.

    .venv/bin/python -m studies.accuracy_vs_time [--full] [--surrogate MODEL.pt]
        [--out runs/accuracy_vs_time] [--doc docs/accuracy_vs_time.md]

The scene is a drained CTC on a cube with rough platens (``BASE``). Every run changes one knob
from the base setting — RVE particles (125, 300, 580, 1000, several realizations each, as
the paper's Fig. 3), DEM steps per unit strain, load-step size, Newton tolerance, mesh, the
RVE update scheme, the warm start (a learned Newton matrix, on or off, with the model file
named: which data it was trained on is in the file) — and is measured against the reference, the
finest value of every knob at once (``REFERENCE``):

* curve error: mean |σ_a − σ_a,ref| over the reference's strains, / peak σ_a,ref;
* peak error: |peak − peak_ref| / peak_ref;
* ε_q field error: the final ε_q averaged over horizontal slabs (mesh-independent),
  mean |Δ| / max of the reference profile;
* realization spread: the standard deviation of the peak over seeds / their mean;
* cost: wall seconds, DEM particle-steps, and the run's time breakdown.

Runs are kept in ``--out`` (a completed run is not redone: the sweep resumes). Writes
``pareto.png`` and ``table.md`` there and, with ``--doc``, the Markdown report.
``--full`` adds the finer values (1e6 steps per unit strain, 48 steps, rtol 3e-3, 2×2×4
elements, 5 realizations) and makes the reference finer to match: hours, not minutes.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

BASE = {
    "scene.name": "accuracy-vs-time", "specimen.shape": "cube",
    "specimen.size": [0.05, 0.05, 0.1], "specimen.elements": [1, 1, 2],
    "rve.particles": 300, "rve.void_ratio": 0.53, "rve.void_ratio_tol": 0.03, "rve.seed": 1,
    "rve.update": "restore", "rve.steps_per_strain": 1e5,
    "loading.test": "ctc", "loading.platens": "rough", "loading.confining": 1e5,
    "loading.axial_strain": 0.03, "loading.steps": 12,
    "solver.rtol_force": 3e-2,
    "parallel.backend": "local", "parallel.workers": 0,
    "outputs.fields": ["eps_q", "stress"], "outputs.every": 1000, "outputs.vtk": False,
    "outputs.figures": False, "outputs.log": False, "outputs.checkpoint_every": 0,
}
SMALL = {
    "rve.particles": [125, 300, 580, 1000],
    "rve.steps_per_strain": [3e4, 3e5],
    "loading.steps": [6, 24],
    "solver.rtol_force": [1e-1, 5e-2, 1e-2],
    "specimen.elements": [[1, 1, 1]],
    "rve.update": ["incremental"],
    "solver": ["noise-aware", "iterate secant", "new solver"],
}
# the solver issue's parts as knobs (studies/bench_coupled.py's variants 2-4)
SOLVERS = {
    "noise-aware": {"solver.noise_every": 1},
    "iterate secant": {"solver.secant": True, "solver.secant_mode": "iterate",
                       "solver.secant_floor": 0.05},
    "new solver": {"solver.noise_every": 1, "solver.secant": True,
                   "solver.secant_mode": "iterate", "solver.secant_floor": 0.05},
}
FULL = {
    "rve.steps_per_strain": [1e6], "loading.steps": [48], "solver.rtol_force": [3e-3],
    "specimen.elements": [[2, 2, 4]],
}
# packing seeds per RVE size (the small sweep takes fewer of the costly large RVEs)
REALIZATIONS = {"small": {125: [1, 2, 3], 300: [1, 2, 3], 580: [1, 2], 1000: [1, 2]},
                "full": {n: [1, 2, 3, 4, 5] for n in (125, 300, 580, 1000)}}
REFERENCE = {"small": {"rve.particles": 1000, "rve.steps_per_strain": 3e5, "loading.steps": 24,
                       "solver.rtol_force": 1e-2},
             "full": {"rve.particles": 1000, "rve.steps_per_strain": 1e6, "loading.steps": 48,
                      "solver.rtol_force": 3e-3, "specimen.elements": [2, 2, 4]}}
SHORT = {"rve.particles": "particles", "rve.steps_per_strain": "DEM steps/strain",
         "loading.steps": "load steps", "solver.rtol_force": "Newton rtol",
         "specimen.elements": "elements", "rve.update": "update", "surrogate": "warm start",
         "solver": "solver",
         "reference": "reference", "base": "base"}


@dataclass
class Case:
    label: str
    knob: str
    value: object
    over: dict = field(default_factory=dict)
    surrogate: str | None = None


def cases(full: bool, surrogate: str | None) -> list[Case]:
    scale = "full" if full else "small"
    out = [Case("reference", "reference", "finest", dict(REFERENCE[scale]))]
    out.append(Case("base", "base", "base", {}))
    grid = {k: list(v) for k, v in SMALL.items()}
    if full:
        for k, v in FULL.items():
            grid[k] = grid.get(k, []) + v
    for knob, values in grid.items():
        for v in values:
            seeds = REALIZATIONS[scale][v] if knob == "rve.particles" else [1]
            for s in seeds:
                if knob != "rve.particles" and v == BASE.get(knob):
                    continue
                if knob == "rve.particles" and v == BASE[knob] and s == 1:
                    continue  # that is the base run
                over = {**SOLVERS[v]} if knob == "solver" else {knob: v, "rve.seed": s}
                tag = "x".join(map(str, v)) if isinstance(v, list) else f"{v:g}" if \
                    isinstance(v, float) else str(v)
                out.append(Case(f"{knob.split('.')[-1]}-{tag.replace(' ', '-')}"
                                + (f"-seed{s}" if s != 1 else ""),
                                knob, v, over))
    if surrogate:   # the warm start on top of the new solver (its secant where unsure)
        out.append(Case("surrogate", "surrogate", Path(surrogate).name,
                        dict(SOLVERS["new solver"]), surrogate))
    return out


def run_case(case: Case, out: Path, provide, log) -> Path:
    from coupled.run import run_scene
    from coupled.scene import scene_from_text
    folder = out / case.label
    if (folder / "summary.json").exists():   # done (a run that stopped is a result too)
        return folder
    over = {**BASE, **case.over}
    sc = scene_from_text(_toml(over))
    predictor = None
    if case.surrogate:
        from data_schema import SCHEMA_VERSION
        from surrogate import MatrixPredictor
        predictor = MatrixPredictor.load(case.surrogate)
        predictor.check_schema(SCHEMA_VERSION)
    t0 = time.perf_counter()
    # a folder without a summary is a killed run of this case: start it again
    s = run_scene(sc, folder, provide, log=lambda m: None, predictor=predictor, overwrite=True)
    log(f"  {case.label}: {time.perf_counter() - t0:.0f} s, {s['dem_steps']} DEM steps"
        + ("" if s["completed"] else f" — stopped: {s['failure']}"))
    return folder


def _toml(flat: dict) -> str:
    sections: dict = {}
    for k, v in flat.items():
        sec, key = k.split(".")
        sections.setdefault(sec, {})[key] = v
    lines = []
    for sec, kv in sections.items():
        lines.append(f"[{sec}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in kv.items()]
    return "\n".join(lines) + "\n"


def measure(folder: Path) -> dict:
    """Curve, final ε_q slab profile and cost of one run folder."""
    import xarray as xr
    from coupled.run import build_specimen
    from coupled.scene import load_scene
    from studies.report import gauss_coordinates
    sc = load_scene(folder / "scene.toml")
    s = json.loads((folder / "summary.json").read_text())
    with xr.open_dataset(folder / "results.nc", engine="h5netcdf") as ds:
        ea, sa = ds.axial_strain.values.copy(), ds.axial_stress.values.copy()
        eq = ds.field_eps_q.values[-1].copy()
        x = ds.node_xyz.values[-1].copy()
    z = gauss_coordinates(build_specimen(sc), x)[:, 2]
    return dict(strain=ea, stress=sa, eps_q_z=z, eps_q=eq, summary=s,
                # the load steps' loop: without packing preparation (cached after the first
                # run) and worker start-up, which differ between otherwise equal runs
                particles=sc.rve.particles, wall=s["loop_seconds"], total=s["wall_seconds"],
                particle_steps=float(s["dem_steps"]) * sc.rve.particles,
                breakdown=s["time_breakdown"], completed=s["completed"])


def slab_profile(z: np.ndarray, eq: np.ndarray, height: float, n: int = 4) -> np.ndarray:
    """Mean ε_q in n horizontal slabs: a field measure that does not depend on the mesh."""
    k = np.clip((z / height * n).astype(int), 0, n - 1)
    return np.array([eq[k == i].mean() if np.any(k == i) else np.nan for i in range(n)])


def errors(m: dict, ref: dict, height: float) -> dict:
    peak = float(np.max(ref["stress"]))
    grid = ref["strain"][1:]
    done = grid <= m["strain"].max() + 1e-12
    sa = np.interp(grid[done], m["strain"], m["stress"])
    curve = float(np.mean(np.abs(sa - ref["stress"][1:][done])) / peak) if done.any() else np.nan
    pr = slab_profile(ref["eps_q_z"], ref["eps_q"], height)
    pm = slab_profile(m["eps_q_z"], m["eps_q"], height)
    return dict(curve=curve, peak=float(abs(np.max(m["stress"]) - peak) / peak),
                eps_q=float(np.nanmean(np.abs(pm - pr)) / np.nanmax(pr)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full", action="store_true", help="the full sweep (hours)")
    ap.add_argument("--surrogate", metavar="MODEL.pt", help="also run with this warm start")
    ap.add_argument("--out", default="runs/accuracy_vs_time")
    ap.add_argument("--doc", help="write the Markdown report here (figures beside it)")
    a = ap.parse_args(argv)
    from rve_sampling.packing import packing_provider
    out = Path(a.out) / ("full" if a.full else "small")
    out.mkdir(parents=True, exist_ok=True)
    todo = cases(a.full, a.surrogate)
    provide = packing_provider(log=lambda m: print("  " + m, flush=True))
    t0 = time.perf_counter()
    folders = {}
    for i, c in enumerate(todo):
        el = time.perf_counter() - t0
        print(f"[{i + 1}/{len(todo)}] {c.label} ({el / 60:.1f} min so far)", flush=True)
        folders[c.label] = run_case(c, out, provide, lambda m: print(m, flush=True))
    height = BASE["specimen.size"][2]
    meas = {c.label: measure(folders[c.label]) for c in todo}
    ref = meas["reference"]
    rows = []
    for c in todo:
        m = meas[c.label]
        e = errors(m, ref, height)
        rows.append(dict(label=c.label, knob=SHORT[c.knob], value=c.value,
                         seed=c.over.get("rve.seed", 1), wall=m["wall"], total=m["total"],
                         failure=m["summary"].get("failure"),
                         particle_steps=m["particle_steps"], completed=m["completed"],
                         rounds=m["summary"]["trials_total"],
                         peak_kpa=float(np.max(m["stress"])) / 1e3, **e,
                         **{f"t_{k}": v for k, v in m["breakdown"].items()}))
    spread = realization_spread(rows)
    verdict = cheapest_within(rows, 0.05)
    (out / "rows.json").write_text(json.dumps(rows, indent=1, default=str))
    table = markdown_table(rows)
    (out / "table.md").write_text(table)
    pareto_figure(rows, out / "pareto.png")
    print("\n" + table)
    print("\n" + spread_table(spread))
    print("\n" + settings_table(rows))
    print("\n" + verdict)
    if a.doc:
        write_doc(Path(a.doc), rows, spread, verdict, out, a, time.perf_counter() - t0)
    return 0


def groups(rows) -> dict:
    """Runs by setting (knob, value), the reference left out: the realizations of an RVE size
    together, the base run being the 300-particle seed 1."""
    out: dict = {}
    for r in rows:
        if r["label"] == "reference":
            continue
        key = ("particles", str(BASE["rve.particles"])) if r["label"] == "base" else (r["knob"], str(r["value"]))
        out.setdefault(key, []).append(r)
    return out


def realization_spread(rows) -> list[dict]:
    """Per RVE size with several realizations: the peak's spread and the mean curve error."""
    out = []
    for (knob, value), rs in sorted(groups(rows).items(), key=lambda kv: int(kv[0][1])
                                    if kv[0][0] == "particles" else 0):
        if knob != "particles" or len(rs) < 2:
            continue
        peaks = [r["peak_kpa"] for r in rs]
        out.append(dict(particles=int(value), realizations=len(rs), mean_peak=float(np.mean(peaks)),
                        spread=float(np.std(peaks, ddof=1) / np.mean(peaks)),
                        mean_curve_error=float(np.mean([r["curve"] for r in rs]))))
    return out


def settings(rows) -> list[dict]:
    """Every setting with its errors and load-step seconds averaged over its runs."""
    return [dict(knob=knob, value=value, runs=len(rs), completed=all(r["completed"] for r in rs),
                 curve=float(np.mean([r["curve"] for r in rs])),
                 eps_q=float(np.mean([r["eps_q"] for r in rs])),
                 wall=float(np.mean([r["wall"] for r in rs])))
            for (knob, value), rs in groups(rows).items()]


def cheapest_within(rows, tol: float) -> str:
    """The cheapest setting whose mean error (over its realizations) is within tol: a single
    realization's error is as noisy as the realization spread."""
    ok = [g for g in settings(rows) if g["completed"] and g["curve"] <= tol and g["eps_q"] <= 2 * tol]
    ref = next(r for r in rows if r["label"] == "reference")
    if not ok:
        return f"No setting is within {100 * tol:.0f} % of the reference curve."
    best = min(ok, key=lambda g: g["wall"])
    return (f"Cheapest setting within {100 * tol:.0f} % of the reference curve (and "
            f"{200 * tol:.0f} % of its ε_q profile), errors averaged over its realizations: "
            f"**{best['knob']} = {best['value']}**, the base otherwise ({best['runs']} run(s)): "
            f"curve error {100 * best['curve']:.1f} %, ε_q error {100 * best['eps_q']:.1f} %, "
            f"{best['wall']:.0f} s of load steps against the reference's {ref['wall']:.0f} s "
            f"({ref['wall'] / best['wall']:.1f}x less time).")


def settings_table(rows) -> str:
    lines = ["| setting | runs | mean curve error | mean ε_q error | mean load-step seconds |",
             "|---|---|---|---|---|"]
    for g in sorted(settings(rows), key=lambda g: g["wall"]):
        flag = "" if g["completed"] else " (stopped)"
        lines.append(f"| {g['knob']} = {g['value']}{flag} | {g['runs']} | {100 * g['curve']:.1f} % | "
                     f"{100 * g['eps_q']:.1f} % | {g['wall']:.0f} |")
    return "\n".join(lines)


def markdown_table(rows) -> str:
    head = ("| run | knob | value | load-step s | Newton rounds | DEM particle-steps | peak σ_a kPa | "
            "curve error | peak error | ε_q error | DEM s | FEM s | transport s | logging s | "
            "other s |")
    lines = [head, "|" + "---|" * 15]
    for r in sorted(rows, key=lambda r: r["wall"]):
        flag = "" if r["completed"] else " (stopped)"
        lines.append(
            f"| {r['label']}{flag} | {r['knob']} | {r['value']} | {r['wall']:.0f} | "
            f"{r['rounds']} | {r['particle_steps']:.2e} | {r['peak_kpa']:.0f} | {100 * r['curve']:.1f} % | "
            f"{100 * r['peak']:.1f} % | {100 * r['eps_q']:.1f} % | {r['t_dem']:.0f} | "
            f"{r['t_fem']:.1f} | {r['t_transport']:.1f} | {r['t_logging']:.1f} | {r['t_other']:.1f} |")
    return "\n".join(lines)


def spread_table(spread) -> str:
    lines = ["| particles | realizations | mean peak σ_a kPa | peak spread (std/mean) | "
             "mean curve error vs reference |", "|---|---|---|---|---|"]
    for s in spread:
        lines.append(f"| {s['particles']} | {s['realizations']} | {s['mean_peak']:.0f} | "
                     f"{100 * s['spread']:.1f} % | {100 * s['mean_curve_error']:.1f} % |")
    return "\n".join(lines)


def pareto_figure(rows, path: Path) -> None:
    from studies.plotting import figure, save
    fig, axes = figure(2, width=6.0, height=4.8)
    knobs = sorted({r["knob"] for r in rows})
    colors = dict(zip(knobs, [f"C{i}" for i in range(len(knobs))]))
    for ax, xkey, xlabel in ((axes[0], "wall", "wall time of the load steps (s)"),
                             (axes[1], "particle_steps", "DEM particle-steps")):
        for k in knobs:
            rs = [r for r in rows if r["knob"] == k]
            ax.scatter([r[xkey] for r in rs], [100 * r["curve"] for r in rs], c=colors[k],
                       label=k, s=40, marker="*" if k == "reference" else "o")
            for r in rs:
                ax.annotate(str(r["value"]) if k not in ("base", "reference") else k,
                            (r[xkey], 100 * r["curve"]), fontsize=7, xytext=(3, 3),
                            textcoords="offset points")
        front = pareto_front(rows, xkey)
        ax.plot([r[xkey] for r in front], [100 * r["curve"] for r in front], "k--", lw=0.8,
                label="Pareto front")
        ax.axhline(5.0, color="grey", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("σ_a curve error vs reference (% of its peak)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[0].set_title("error against wall time")
    axes[1].set_title("error against DEM work")
    save(fig, path)


def pareto_front(rows, xkey) -> list[dict]:
    front, best = [], np.inf
    for r in sorted((r for r in rows if r["label"] != "reference"), key=lambda r: r[xkey]):
        if r["curve"] < best:
            front.append(r)
            best = r["curve"]
    return front


def write_doc(doc: Path, rows, spread, verdict, out: Path, a, seconds: float) -> None:
    import shutil
    fig_dir = doc.parent / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    shutil.copy(out / "pareto.png", fig_dir / "accuracy_vs_time_pareto.png")
    cmd = "python -m studies.accuracy_vs_time" + (" --full" if a.full else "") + \
        (f" --surrogate {a.surrogate}" if a.surrogate else "") + f" --doc {doc}"
    base = ", ".join(f"{k} = {v}" for k, v in BASE.items() if k.split(".")[0] in
                     ("specimen", "rve", "loading", "solver"))
    text = f"""# Accuracy versus time

`{cmd}` ({'full' if a.full else 'small'} sweep: {len(rows)} runs, {sum(r['total'] for r in rows) / 60:.0f} min
on this 2-core machine including the packings' preparation; runs already in the output folder
are reused when the command is repeated, so the tables can be remade in a minute).

Base scene: {base}. Each run changes one knob; the reference sets every knob to its finest
value at once ({', '.join(f'{k} = {v}' for k, v in REFERENCE['full' if a.full else 'small'].items())}).
Errors: σ_a curve, mean |Δσ_a| over the reference's strains / its peak; ε_q, the final ε_q
averaged over 4 horizontal slabs (comparable across meshes), mean |Δ| / the reference's
largest slab value.

![Pareto plot](figures/accuracy_vs_time_pareto.png)

{verdict}

Settings (the realizations of an RVE size averaged):

{settings_table(rows)}

Every run (seconds: the load steps' loop, without packing preparation and worker start-up;
the breakdown columns are of the whole run):

{markdown_table(rows)}

Realizations (the packing seed; the reference is seed 1 of 1000 particles, so the error of the
other seeds includes the realization spread):

{spread_table(spread)}
"""
    doc.write_text(text)


if __name__ == "__main__":
    sys.exit(main())
