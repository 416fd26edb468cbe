"""What accuracy costs in time, judged by the perturbed ensemble (issues 7 and 21).

    .venv/bin/python -m studies.oneoff.accuracy_vs_time --ensemble runs/ens-default [--full]
        [--doc docs/accuracy_vs_time.md]

The reference is the ensemble of ``femxdem ensemble`` (studies/ensemble/, docs/ensemble.md):
its members' scene is the base, and every run changes one knob of it. Each run is judged by
the ensemble's verdict: its distance, per quantity of interest, in units of that quantity's
tolerance T (the path scatter's prediction bound), the worst one named. Two kinds of knobs:

* **numerical**, on the members' own packing: the Newton tolerance, the loading rate (DEM
  steps per unit strain), the solver variants, the first iterate, the transport, the RVE
  update scheme. Their distance is numerical error: the physics is the members'.
* **realization**: other packing seeds at the members' RVE size (the physics scatter of the
  scene, studies/ensemble/campaign.py's realizations), and other RVE sizes at three seeds each. A
  single packing's distance mixes the size effect with the realization scatter, so the sizes
  are compared by their seeds' means (:func:`sizes`), in units of the seeds' standard error.

Cost: DEM particle-steps (DEM steps × particles per RVE) and DEM worker seconds, as ratios to
the members' median, and full-solve equivalents per load step. The Pareto figure plots the
worst distance against the particle-steps. Runs live in the ensemble's folder
(``variant/``, ``check/``, ``power/`` and ``realization/`` are the ensemble study's own runs,
reused; ``knob/`` holds the rest); a finished run is kept, so the command resumes.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from studies import ensemble as E

REALIZATIONS = 3
"""Packing seeds per RVE size (the members' seed and the next ones)."""


@dataclass(frozen=True)
class Knob:
    """One run: ``folder`` under the ensemble's, what it changes of the members' scene, and
    whether that keeps the packing (``numerical``) or not (``realization``)."""

    folder: str
    kind: str
    change: Callable


def _seed(k):
    return lambda sc: {"rve.seed": sc.rve.seed + k}


def _size(n, k):
    return lambda sc: {"rve.particles": n, "rve.seed": sc.rve.seed + k}


def knobs(full: bool = False) -> list[Knob]:
    """The sweep: the ensemble study's variants, checks and incremental scheme (the same
    folders and changes, so their runs are shared), finer and looser settings, other packings."""
    own = [Knob(f"variant/{n}", "numerical", c) for n, c in E.VARIANTS.items()]
    own += [Knob(f"check/{n}", "numerical", c) for n, c in E.CHECKS.items()]
    own += [Knob("power/incremental", "numerical", E.POWER["incremental"]),
            Knob("knob/rtol_force-0.02", "numerical", lambda sc: {"solver.rtol_force": 0.02}),
            Knob("knob/rtol_force-0.01", "numerical", lambda sc: {"solver.rtol_force": 0.01}),
            Knob("knob/steps_per_strain-1e5", "numerical",
                 lambda sc: {"rve.steps_per_strain": 1e5})]
    own += [Knob(f"realization/seed+{k}", "realization", _seed(k))
            for k in range(1, REALIZATIONS + 1)]
    sizes = (125, 1000) if full else (125,)
    own += [Knob(f"knob/particles-{n}-seed+{k}", "realization", _size(n, k))
            for n in sizes for k in range(REALIZATIONS)]
    if full:
        own += [Knob("knob/steps_per_strain-1e6", "numerical",
                     lambda sc: {"rve.steps_per_strain": 1e6})]
    return own


def label(change: dict) -> str:
    """What a run changes, as scene keys: its name in every table."""
    return ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}"
                     for k, v in change.items())


# ----------------------------------------------------------------------------- measure
def measure(folder: Path, ens: E.Ensemble, particles_ref: int) -> dict:
    """The verdict on a run and its cost as ratios to the members' median."""
    from coupled.scene import load_scene
    q = E.read_quantities(folder)
    v = E.judge(folder, ens, q)
    cost = E.run_cost(folder, q)
    sc = load_scene(folder / "scene.toml", reading=True)   # a run of a retired key too
    members_ps = ens.cost_summary()["dem_steps"]["median"] * particles_ref
    dem_s = np.median([c["worker_seconds"] for c in ens.costs.values()])
    return dict(passed=v.passed, worst=E.BY_NAME[v.worst].label, distance=v.distance,
                distances={r["name"]: r["distance"] for r in v.rows},
                particles=sc.rve.particles, seed=sc.rve.seed,
                particle_steps=cost["dem_steps"] * sc.rve.particles,
                particle_steps_ratio=cost["dem_steps"] * sc.rve.particles / members_ps,
                seconds_ratio=cost["worker_seconds"] / dem_s, seconds=cost["worker_seconds"],
                # an incremental run commits corrections, not straight solves: no equivalents
                equivalents=cost["solve_equivalents"] if sc.rve.update == "restore" else None,
                completed=cost["completed"],
                peak_kpa=float(np.max(q.sigma_a)) / 1e3,
                post_mean_kpa=_post_mean(q, ens) / 1e3)


def _post_mean(q: E.RunQuantities, ens: E.Ensemble) -> float:
    ref = E.reference_of(ens.runs())
    sig = np.interp(ref.strain, q.strain, q.sigma_a)
    return float(np.mean(sig[ref.peak_index + 1:])) if ref.peak_index + 1 < len(sig) else np.nan


def members_row(ens: E.Ensemble) -> dict:
    """The members' own point: cost 1 by definition, their leave-one-out distances."""
    loo = [v.distance for _, v in E.leave_one_out(ens)]
    ps = [c["dem_steps"] for c in ens.costs.values()]
    return dict(median=float(np.median(loo)), max=float(np.max(loo)),
                low=float(np.min(ps) / np.median(ps)), high=float(np.max(ps) / np.median(ps)),
                equivalents=ens.cost_summary().get("solve_equivalents", {}).get("median"))


def sizes(rows: list[dict], ens: E.Ensemble, own: int) -> list[dict]:
    """Per RVE size, over its packings (the members' own packing is member 0): the mean and
    spread of the peak and the post-peak mean σ_a, and how far each size's mean lies from the
    members' size's (``own`` particles), in units of the difference's standard error (a size effect shows as
    several units; realization scatter alone as about one)."""
    m0 = E.read_quantities(next(iter(ens.members.values())))
    by: dict[int, list] = {}
    for r in rows:
        if r["kind"] == "realization" and r["completed"]:
            by.setdefault(r["particles"], []).append((r["peak_kpa"], r["post_mean_kpa"]))
    by.setdefault(own, []).append((float(np.max(m0.sigma_a)) / 1e3, _post_mean(m0, ens) / 1e3))
    out = []
    for n, vals in sorted(by.items()):
        a = np.array(vals)
        out.append(dict(particles=n, packings=len(a), mean=a.mean(axis=0),
                        std=a.std(axis=0, ddof=1) if len(a) > 1 else np.full(2, np.nan)))
    ref = next((s for s in out if s["particles"] == own), None)
    for s in out:
        if ref is None or s is ref:
            s["units"] = np.full(2, np.nan)
            continue
        se = np.sqrt(s["std"] ** 2 / s["packings"] + ref["std"] ** 2 / ref["packings"])
        s["units"] = (s["mean"] - ref["mean"]) / se
    return out


def cheapest(rows: list[dict]) -> list[dict]:
    """The passing runs, cheapest first (DEM particle-steps)."""
    return sorted((r for r in rows if r["passed"]), key=lambda r: r["particle_steps_ratio"])


# ------------------------------------------------------------------------------ tables
def run_table(rows: list[dict]) -> list[str]:
    out = ["| run | kind | verdict | worst quantity | distance (× T) | DEM particle-steps vs "
           "members | DEM seconds vs members | full-solve equivalents / step | peak σ_a (kPa) |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["kind"], r["particle_steps_ratio"])):
        eq = f"{r['equivalents']:.2f}" if r["equivalents"] else "–"
        out.append(f"| {r['label']} | {r['kind']} | {'PASS' if r['passed'] else '**FAIL**'} | "
                   f"{r['worst']} | {r['distance']:.2f} | {r['particle_steps_ratio']:.2f} | "
                   f"{r['seconds_ratio']:.2f} | {eq} | {r['peak_kpa']:.1f} |")
    return out


def size_table(table: list[dict]) -> list[str]:
    out = ["| particles per RVE | packings | peak σ_a (kPa), mean ± std | post-peak mean σ_a "
           "(kPa), mean ± std | difference of the means (standard errors): peak, post-peak |",
           "|---|---|---|---|---|"]
    for s in table:
        u = ("–" if not np.isfinite(s["units"]).all()
             else f"{s['units'][0]:+.1f}, {s['units'][1]:+.1f}")
        out.append(f"| {s['particles']} | {s['packings']} | {s['mean'][0]:.1f} ± "
                   f"{s['std'][0]:.1f} | {s['mean'][1]:.1f} ± {s['std'][1]:.1f} | {u} |")
    return out


def pareto_figure(rows: list[dict], members: dict, path: Path) -> None:
    from coupled.figures import figure, save
    fig, (ax,) = figure(1, width=7.5, height=5.0)
    for kind, colour in (("numerical", "C0"), ("realization", "C1")):
        rs = [r for r in rows if r["kind"] == kind and np.isfinite(r["distance"])]
        ax.scatter([r["particle_steps_ratio"] for r in rs], [r["distance"] for r in rs],
                   c=colour, s=36, label=f"{kind} knob", zorder=3)
        for r in rs:
            ax.annotate(r["short"], (r["particle_steps_ratio"], r["distance"]), fontsize=6.5,
                        xytext=(3, 2), textcoords="offset points")
    ax.errorbar([1.0], [members["median"]], xerr=[[1 - members["low"]], [members["high"] - 1]],
                yerr=[[0], [members["max"] - members["median"]]], fmt="*", ms=12, c="k",
                label="members (left out): median, max; cost range", zorder=4)
    front, best = [], np.inf
    for r in sorted((r for r in rows if np.isfinite(r["distance"])),
                    key=lambda r: r["particle_steps_ratio"]):
        if r["distance"] < best:
            front.append(r)
            best = r["distance"]
    ax.plot([r["particle_steps_ratio"] for r in front], [r["distance"] for r in front], "k--",
            lw=0.8, label="Pareto front")
    ax.axhline(1.0, color="grey", lw=1.0, ls=":", label="the ensemble's tolerance")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("DEM particle-steps, / the members' median")
    ax.set_ylabel("worst quantity's distance to the ensemble (× its tolerance T)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="lower left")   # cheap and close: where no run lands
    save(fig, path)


# -------------------------------------------------------------------------------- main
def sweep(ensemble_dir: Path, full: bool = False, log=print,
          todo: list[Knob] | None = None) -> tuple[list[dict], dict]:
    """Run (resumably) and judge every knob of ``todo`` (:func:`knobs`) on the ensemble's
    scene; the rows and the members' own point."""
    from coupled.scene import load_scene
    ens = E.Ensemble.load(ensemble_dir)
    base = load_scene(ens.scene, ens.overrides)
    ref = {**ens.overrides, "rve.update": "restore"}
    todo = knobs(full) if todo is None else todo
    rows = []
    for i, k in enumerate(todo):
        change = k.change(base)
        log(f"[{i + 1}/{len(todo)}] {k.folder}: {label(change)}")
        folder = E.run_one(ens.scene, ensemble_dir / k.folder, {**ref, **change}, log=log,
                           label=k.folder)
        rows.append(dict(label=label(change), short=k.folder.split("/")[-1], kind=k.kind,
                         folder=k.folder, **measure(folder, ens, base.rve.particles)))
    return rows, members_row(ens)


def write(rows: list[dict], members: dict, ens_dir: Path, doc: Path | None, cmd: str) -> str:
    from coupled.scene import load_scene
    ens = E.Ensemble.load(ens_dir)
    out = Path(ens_dir) / "accuracy_vs_time.png"
    pareto_figure(rows, members, out)
    ok = cheapest(rows)
    numerical = [r for r in ok if r["kind"] == "numerical"]
    best = (f"**The cheapest numerical setting within the ensemble: {numerical[0]['label']}** "
            f"({numerical[0]['particle_steps_ratio']:.2f}× the members' DEM particle-steps, "
            f"distance {numerical[0]['distance']:.2f} × T)" if numerical else
            "**No numerical setting is within the ensemble**")
    cheaper = [r for r in numerical if r["particle_steps_ratio"] < members["low"]]
    text = [
        "# Accuracy versus time, judged by the perturbed ensemble", "",
        f"`{cmd}` — every run is the ensemble's scene ({ens.scene}, "
        + ", ".join(f"{k} = {v}" for k, v in ens.overrides.items()
                    if not k.startswith(("outputs.", "loading.strain_targets")))
        + ") with one change, judged by the ensemble's verdict (docs/ensemble.md): its "
        "distance to the members in units of each quantity's tolerance T, the worst quantity "
        "named. A numerical knob keeps the members' packing, so its distance is numerical "
        "error; a realization knob changes the packing (seed, size), so its distance holds the "
        "physics scatter too. Cost as ratios to the members' median: DEM particle-steps (DEM "
        "steps × particles per RVE; the machine-independent one) and DEM worker seconds (the "
        "machine is shared: read them as indicative).", "",
        f"![Pareto plot](figures/accuracy_vs_time_pareto.png)", "",
        "Each row is one run: one draw of the path's chaos, so a PASS or a FAIL within "
        "about one T of the bound is a finding to repeat (docs/results.md has repeats of the "
        "cheap candidates), not a setting to adopt.", "",
        f"Members (each left out, judged by the others): distance median {members['median']:.2f}, "
        f"max {members['max']:.2f} × T; their DEM steps range {members['low']:.2f}–"
        f"{members['high']:.2f}× their median.", "",
        best + ("; cheaper than every member: " + ", ".join(
            f"{r['label']} ({r['particle_steps_ratio']:.2f}×)" for r in cheaper)
            if cheaper else "; none is cheaper than the cheapest member") + ".", "",
        *run_table(rows), "",
        "Sizes and realizations: each RVE size over its packings (the members' size includes "
        "member 0's packing). The difference of the means is in units of its standard error, "
        "so a size effect is separated from the scatter of the packings.", "",
        *size_table(sizes(rows, ens, load_scene(ens.scene, ens.overrides).rve.particles)), ""]
    md = "\n".join(text)
    (Path(ens_dir) / "accuracy_vs_time.md").write_text(md)
    (Path(ens_dir) / "accuracy_vs_time.json").write_text(json.dumps(
        {"rows": rows, "members": members}, indent=1, default=E.to_json))
    if doc:
        import shutil
        fig = doc.parent / "figures" / "accuracy_vs_time_pareto.png"
        fig.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(out, fig)
        doc.write_text(md)
    return md


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ensemble", required=True, type=Path,
                    help="the reference: a folder made by femxdem ensemble")
    ap.add_argument("--full", action="store_true",
                    help="also 1000-particle RVEs (three packings) and 1e6 DEM steps per strain")
    ap.add_argument("--doc", type=Path, help="write the Markdown report here (figure beside it)")
    a = ap.parse_args(argv)
    rows, members = sweep(a.ensemble, a.full, log=lambda m: print(m, flush=True))
    cmd = ("python -m studies.oneoff.accuracy_vs_time --ensemble " + str(a.ensemble)
           + (" --full" if a.full else "") + (f" --doc {a.doc}" if a.doc else ""))
    print(write(rows, members, a.ensemble, a.doc, cmd))
    return 0


if __name__ == "__main__":
    sys.exit(main())
