"""``femxdem compare REF_DIR CANDIDATE_DIR --ensemble ENSEMBLE_DIR --out DIR``: a candidate
run (a faster scheme, a warm start) against the perturbed ensemble of the reference scheme.

Writes ``report.md`` and ``report.html`` (self-contained, figures inlined) with DEM solves,
DEM steps and worker seconds, Newton rounds, the nominal stress–strain curves of the
reference run (REF_DIR, a member of the ensemble) and the candidate overlaid with their
difference, the ε_q field difference at the last common output step, and a verdict:
``studies.ensemble.judge`` — PASS when every quantity of interest deviates from the
ensemble's mean by no more than its tolerance (a prediction bound measured from the members,
docs/ensemble.md), FAIL otherwise (the command exits 1). With the ensemble the report also
has every quantity's deviation, tolerance and distance, the cost ratios to the members'
median with their spread, and the candidate drawn over the ensemble's envelope: the σ_a and
ε_v curves (``ensemble_curves.png``) and the last step's ε_q field as a profile
(``ensemble_eps_q.png``).

``--band BAND_DIR`` (a folder of the retired ``femxdem band``, studies/ensemble/band.py) still
judges with the old band when no ensemble is given. Without either there is no verdict: a fixed
percentage is not a measure of what two reference runs agree to.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from coupled.errors import UserError
from coupled.run_folder import AtomicFolder, check_new_output, require_run
from data_schema import read_records

from coupled.figures import figure, save

from .tables import ratio_text


RUN_NEEDS = ("results.nc", "summary.json")
CURVES, ENSEMBLE_CURVES, ENSEMBLE_EPS_Q = "curves.png", "ensemble_curves.png", "ensemble_eps_q.png"
REPORT_FILES = ("report.md", "report.html", CURVES, ENSEMBLE_CURVES, ENSEMBLE_EPS_Q)


def check_inputs(pure_dir, surr_dir) -> None:
    """Both folders are finished runs of the same mesh; UserError naming what is not."""
    runs = [require_run(d, RUN_NEEDS) for d in (pure_dir, surr_dir)]
    (a, ga), (b, gb) = ((r, _gauss_points(r)) for r in runs)
    if ga != gb:
        raise UserError(f"runs {a} and {b} have different meshes: {ga} vs {gb} Gauss points",
                        "compare runs of the same [specimen]")


def _gauss_points(run: Path) -> int | None:
    """Gauss points of a run's mesh, from the scene its results.nc records (else from its
    Gauss-point fields; None when it has neither)."""
    import tomllib
    from coupled.resources import GAUSS_POINTS_PER_ELEMENT, element_count
    with _open_results(run) as ds:
        text, fields = ds.attrs.get("scene"), ds.sizes.get("gauss_point")
    if text is None:
        return fields
    spec = tomllib.loads(text)["specimen"]
    return element_count(spec["shape"], spec["elements"]) * GAUSS_POINTS_PER_ELEMENT


def _open_results(run: Path):
    try:
        return xr.open_dataset(run / "results.nc", engine="h5netcdf")
    except (OSError, ValueError) as exc:
        raise UserError(f"{run / 'results.nc'} cannot be read ({type(exc).__name__})",
                        "is the run finished? compare finished runs") from None


def _load(run: Path) -> dict:
    with _open_results(run) as ds:
        res = {k: v.values for k, v in ds.variables.items()}  # coordinates too
    summary = json.loads((run / "summary.json").read_text())
    log = read_records(run / "rve_log.h5", ["step", "dem_steps", "used_predictor"]) \
        if (run / "rve_log.h5").exists() else None
    return {"results": res, "summary": summary, "log": log, "dir": run}


def _per_step(log, key=None):
    steps = np.unique(log["step"])
    if key is None:
        return steps, np.array([(log["step"] == s).sum() for s in steps])
    return steps, np.array([log[key][log["step"] == s].sum() for s in steps])


def compare(pure_dir, surr_dir, out, overwrite: bool = False, band=None, ensemble=None) -> dict:
    """Write the report into ``out`` (through a folder beside it, renamed at the end: a
    failure leaves no half-written report); refused before anything is written when the
    inputs are not finished runs of one mesh, or ``out`` exists and not ``overwrite``.
    ``ensemble``: an ensemble folder (``femxdem ensemble``); it takes precedence over
    ``band``: a band folder of the retired ``femxdem band`` or a loaded
    :class:`studies.ensemble.band.Band`. The result's ``ok`` is True (PASS), False (FAIL) or None
    (no verdict); ``verdict`` its line, ``notes`` more lines for the terminal."""
    check_inputs(pure_dir, surr_dir)
    check_new_output(out, overwrite, "a comparison report", own_names=REPORT_FILES)
    judged = None
    if ensemble is not None:
        judged = judge_against(surr_dir, ensemble)   # before anything is written
        band = None
    elif band is not None:
        from .band import Band
        if not isinstance(band, Band):
            if not (Path(band) / "band.json").exists():
                raise UserError(f"--band {band}: no band.json there",
                                "judge with an ensemble instead: femxdem ensemble SCENE "
                                "--out DIR, then compare --ensemble DIR")
            band = Band.load(band)
    pure, surr = _load(Path(pure_dir)), _load(Path(surr_dir))
    with AtomicFolder(out) as tmp:
        return _write_report(pure, surr, tmp, band, judged)


# ------------------------------------------------------------------------- the ensemble
def load_ensemble(folder):
    """The ensemble of ``folder`` (``femxdem ensemble``), its members inside ``folder`` by
    name; UserError naming the folder when it is no ensemble or a member is missing."""
    from .tolerance import Ensemble
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"--ensemble {folder}: " + ("a file, not a folder" if folder.exists()
                                                     else "folder not found"),
                        "give a folder made by femxdem ensemble")
    try:
        ens = Ensemble.load(folder)
    except UserError:
        raise UserError(f"--ensemble {folder}: no ensemble.json there",
                        f"make it with: femxdem ensemble SCENE --out {folder}") from None
    except (ValueError, TypeError) as exc:   # not JSON, or not an ensemble's keys
        raise UserError(f"--ensemble {folder}: {folder / 'ensemble.json'} cannot be read "
                        f"({type(exc).__name__}: {exc})",
                        f"make it again with: femxdem ensemble SCENE --out {folder}") from None
    for name, member in ens.members.items():   # Ensemble.load finds them in folder
        if not (Path(member) / "results.nc").exists():
            raise UserError(f"--ensemble {folder}: its member {name} ({member}) is not "
                            "found", "keep the members' folders beside ensemble.json")
    return ens


@dataclass
class Judged:
    """A candidate judged against an ensemble: what the report draws and tabulates."""

    folder: Path               # the ensemble's
    ensemble: object           # studies.ensemble.Ensemble
    verdict: object            # studies.ensemble.Verdict
    runs: list                 # the members' RunQuantities
    candidate: object          # the candidate's RunQuantities
    cost: dict                 # the candidate's run_cost


def judge_against(candidate, folder) -> Judged:
    """The candidate run judged against the ensemble in ``folder``; UserError (naming the
    folder) for a folder that is no ensemble or a candidate of another mesh."""
    from .quantities import read_quantities, run_cost
    from .verdict import judge
    ens = load_ensemble(folder)
    first = Path(next(iter(ens.members.values())))
    mine, theirs = _gauss_points(Path(candidate)), _gauss_points(first)
    if mine != theirs:
        raise UserError(f"--ensemble {folder}: its members ({first}) have {theirs} Gauss "
                        f"points, the candidate {candidate} has {mine}",
                        f"judge a run of the ensemble's scene ({ens.scene})")
    verdict = judge(candidate, ens)
    quantities = read_quantities(candidate)
    return Judged(Path(folder), ens, verdict, ens.runs(), quantities,
                  run_cost(candidate, quantities))


COSTS = {"rounds_per_step": "Newton rounds per load step", "dem_steps": "DEM steps",
         "cut_steps": "cut steps", "solve_equivalents_per_step": "full-solve equivalents per step",
         "solve_equivalents": "DEM steps per committed solve's"}


def cost_line(cost: dict) -> str:
    """One line: the candidate's cost ratios to the members' median, with their spread."""
    # a cost whose members' median is 0 (cut steps, often) has no ratio to give
    parts = [f"{COSTS[k]} {ratio_text(cost, k)}" for k in COSTS
             if k in cost and cost[k]["ratio"] is not None]
    return ("cost / members' median (spread over the members): " + ", ".join(parts)
            if parts else "cost: no member median to compare with")


def _distance_text(d: float) -> str:
    return "∞" if math.isinf(d) else f"{d:.2f}"


def ensemble_section(j: Judged, figures: list[str]) -> list[str]:
    """Markdown: every quantity's deviation and tolerance, the cost against the members,
    and the two figures over the ensemble's envelope."""
    from ..report.render import md_table
    v = j.verdict
    rows = []
    for r in v.rows:
        mark = "**" if r["name"] == v.worst else ""
        rows.append((f"{mark}{r['label']}{mark}", f"{r['deviation']:+.3g} {r['unit']}",
                     f"{r['bound']:.3g} {r['unit']}", f"{mark}{_distance_text(r['distance'])}{mark}",
                     "within" if r["distance"] <= 1 else "**outside**"))
    md = ["## The verdict: every quantity against its tolerance", "",
          f"Deviation of the candidate from the mean of the {len(j.runs)} members of "
          f"`{j.folder}`, the tolerance T (the prediction bound of a run exchangeable with "
          "them, docs/ensemble.md) and the distance |deviation| / T (the worst in bold):", "",
          *md_table(("quantity", "deviation", "tolerance T", "distance (× T)", ""), rows)]
    summary = j.ensemble.cost_summary()
    crow = []
    for key, label in COSTS.items():
        m = summary.get(key)
        if m is None or j.cost.get(key) is None:
            continue
        crow.append((label, f"{j.cost[key]:.4g}",
                     f"{m['median']:.4g} ({m['min']:.4g}–{m['max']:.4g})", ratio_text(v.cost, key)))
    md += ["", "## Cost against the members", "",
           *md_table(("measure", "candidate", "members' median (min–max)",
                      "ratio to the median (to the members' max and min)"), crow)]
    md += ["", f"![The candidate's curves over the ensemble's envelope]({ENSEMBLE_CURVES})", ""]
    if ENSEMBLE_EPS_Q in figures:
        md += [f"![The candidate's ε_q field at the last step over the ensemble's envelope, "
               f"Gauss points sorted by the members' mean]({ENSEMBLE_EPS_Q})", ""]
    return md


def _row(v, name):
    return next((r for r in v.rows if r["name"] == name), None)


def _against(v, names, unit) -> str:
    """'pre-peak RMS 0.03 (T 0.17), post-peak ... % of peak' for a figure's title."""
    parts = []
    for name, what in names:
        r = _row(v, name)
        if r is not None:
            parts.append(f"{what} {abs(r['deviation']):.2g} (T {r['bound']:.2g})")
    return f"RMS deviation {', '.join(parts)} {unit}" if parts else ""


def ensemble_figures(j: Judged, out: Path) -> list[str]:
    """ENSEMBLE_CURVES: σ_a and ε_v of the members (each thin, their min–max shaded, their
    mean) and the candidate; ENSEMBLE_EPS_Q: the last step's ε_q at the Gauss points sorted
    by the members' mean, their min–max and the candidate's points (when it has that step)."""
    from .tolerance import reference_of
    ref, runs, cand, v = reference_of(j.runs), j.runs, j.candidate, j.verdict
    x = 100 * ref.strain
    fig, axes = figure(2, width=5.6, height=4.4)
    panels = ((axes[0], "sigma_a", 1e-3, "nominal axial stress σ_a (kPa)",
               _against(v, (("sigma_a_pre", "pre-peak"), ("sigma_a_post", "post-peak")),
                        "% of peak")),
              (axes[1], "eps_v", 100, "volumetric strain ε_v (%, compression +)",
               _against(v, (("eps_v_pre", "pre-peak"), ("eps_v_post", "post-peak")),
                        "% strain")))
    for ax, key, scale, ylabel, title in panels:
        ys = np.array([getattr(r, key) for r in runs]) * scale
        ax.fill_between(x, ys.min(0), ys.max(0), color="C0", alpha=0.25, lw=0,
                        label="members' min–max")
        for i, y in enumerate(ys):
            ax.plot(x, y, color="C0", lw=0.6, alpha=0.8,
                    label=f"each member ({len(runs)})" if i == 0 else None)
        ax.plot(x, ys.mean(0), color="k", lw=1.4, label="members' mean")
        ax.plot(100 * cand.strain, getattr(cand, key) * scale, "o-", color="C3", ms=3, lw=1.1,
                label="candidate")
        ax.axvline(x[ref.peak_index], color="grey", ls=":", lw=1.0,
                   label="peak of the mean (pre | post)")
        ax.set_xlabel("axial strain ε_a (%)")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=8.5)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8, loc="lower left")   # ε_v falls from top left: room there
    save(fig, out / ENSEMBLE_CURVES)
    if ref.eps_q is None:
        return [ENSEMBLE_CURVES]
    eqs = 100 * np.array([r.eps_q for r in runs])
    order = np.argsort(ref.eps_q)
    g = np.arange(1, len(order) + 1)
    fig, (ax,) = figure(1, width=7.0, height=4.4)
    ax.fill_between(g, eqs[:, order].min(0), eqs[:, order].max(0), step="mid", color="C0",
                    alpha=0.3, lw=0, label=f"members' min–max ({len(runs)})")
    ax.plot(g, 100 * ref.eps_q[order], color="k", lw=1.2, label="members' mean")
    complete = v.rows[0]["name"] != "completed"
    if complete and cand.eps_q is not None and cand.eps_q.shape == ref.eps_q.shape:
        ax.plot(g, 100 * cand.eps_q[order], "o", color="C3", ms=2.5, label="candidate")
    ax.set_xlabel("Gauss points, sorted by the members' mean ε_q")
    ax.set_ylabel("deviatoric strain ε_q (%)")
    field = _against(v, (("eps_q_field", "pointwise"),), "% of max ε_q")
    ax.set_title(f"ε_q at the last load step ({len(ref.strain)})"
                 + (f": {field}" if field else ""), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    save(fig, out / ENSEMBLE_EPS_Q)
    return [ENSEMBLE_CURVES, ENSEMBLE_EPS_Q]


# --------------------------------------------------------------------------- the report
def _write_report(pure: dict, surr: dict, out: Path, band=None, judged: Judged | None = None) -> dict:
    pe, ps = pure["results"]["axial_strain"], pure["results"]["axial_stress"]
    se, ss = surr["results"]["axial_strain"], surr["results"]["axial_stress"]
    peak = float(np.max(ps))
    diff = np.interp(pe, se, ss) - ps
    max_diff = float(np.max(np.abs(diff)) / peak)
    member = _member_name(pure["dir"], judged)
    fig, (a1, a2) = figure(2)
    a1.plot(100 * pe, ps / 1e3, "-", label="reference" + (f" ({member})" if member else ""))
    a1.plot(100 * se, ss / 1e3, "--", label="candidate")
    a1.set_xlabel("axial strain ε_a (%)")
    a1.set_ylabel("nominal axial stress σ_a (kPa)")
    a1.legend()
    a2.plot(100 * pe, 100 * diff / peak, "-")
    if band is not None:
        for sign in (1, -1):
            a2.axhline(sign * 100 * band.band.max_of_peak, color="r", lw=0.5)
    a2.set_xlabel("axial strain ε_a (%)")
    a2.set_ylabel("σ_a difference (% of reference peak" + ("; red: band)" if band else ")"))
    for a in (a1, a2):
        a.grid(alpha=0.3)
    save(fig, out / CURVES)
    eq = None
    pr, sr = pure["results"], surr["results"]
    if "field_eps_q" in pr and "field_eps_q" in sr:
        common = sorted(set(pr["output_step_number"]) & set(sr["output_step_number"]))
        if common:
            k = common[-1]
            a = pr["field_eps_q"][list(pr["output_step_number"]).index(k)]
            b = sr["field_eps_q"][list(sr["output_step_number"]).index(k)]
            eq = {"step": int(k), "max_abs": float(np.max(np.abs(a - b))),
                  "relative_l2": float(np.linalg.norm(a - b) / max(np.linalg.norm(a), 1e-300))}
    sp, ss_ = pure["summary"], surr["summary"]
    solves = (sp["dem_solves"], ss_["dem_solves"])
    wall = (sp.get("loop_seconds", sp["wall_seconds"]), ss_.get("loop_seconds", ss_["wall_seconds"]))
    fewer, faster = _less(solves), _less(wall)
    steps = (sp["dem_steps"], ss_["dem_steps"])
    worker = (sp["time_breakdown"]["dem"], ss_["time_breakdown"]["dem"])
    cost = (f"{_percent(_less(steps))} fewer DEM steps, {_percent(_less(worker))} less worker "
            f"time, {_percent(fewer)} fewer DEM solves")
    notes = []
    if judged is not None:
        ok, verdict = judged.verdict.passed, judged.verdict.line()
        notes = [cost_line(judged.verdict.cost)]
        drawn = ensemble_figures(judged, out)
    elif band is None:
        ok, verdict = None, (f"NO VERDICT (no ensemble given: femxdem ensemble SCENE --out DIR, "
                             f"then --ensemble DIR): max |Δσ_a| = {100 * max_diff:.2f} % of "
                             f"the reference peak; {cost}")
    else:
        from .band import judge
        ok, line, _ = judge(surr["dir"], band)
        verdict = f"{line}; {cost}"
    rows = [("DEM solves", *solves), ("DEM steps", *steps),
            ("worker seconds", f"{worker[0]:.1f}", f"{worker[1]:.1f}"),
            ("Newton rounds (all attempts)", sp["trials_total"], ss_["trials_total"]),
            ("wall seconds of the load steps", f"{wall[0]:.1f}", f"{wall[1]:.1f}"),
            ("committed (sub)steps", sp["committed_substeps"], ss_["committed_substeps"]),
            ("peak σ_a (kPa)", f"{sp['peak_axial_stress'] / 1e3:.2f}", f"{ss_['peak_axial_stress'] / 1e3:.2f}")]
    title = ("# A candidate run against the ensemble of the reference" if judged is not None
             else "# A candidate run against the pure coupled reference")
    md = [title, "",
          f"reference: `{pure['dir']}`" + (f" ({member} of the ensemble)" if member else "")
          + f"  candidate: `{surr['dir']}`"
          + (f"  ensemble: `{judged.folder}` ({len(judged.runs)} members of "
             f"{judged.ensemble.scene})" if judged is not None else ""),
          "", f"**{verdict}**", ""]
    if judged is not None:
        md += [*notes, "", *ensemble_section(judged, drawn), "", "## The candidate and the reference run", ""]
    md += ["| | reference | candidate |", "|---|---|---|"]
    md += [f"| {r[0]} | {r[1]} | {r[2]} |" for r in rows]
    if pure["log"] is not None and surr["log"] is not None:
        st, n_p = _per_step(pure["log"])
        st2, n_s = _per_step(surr["log"])
        _, used = _per_step(surr["log"], "used_predictor")
        md += ["", "DEM solves per committed (sub)step:", "", "| step | pure | candidate | of which shaped by the learned matrix |",
               "|---|---|---|---|"]
        for i in range(max(len(st), len(st2))):
            md.append(f"| {i} | {n_p[i] if i < len(n_p) else ''} | {n_s[i] if i < len(n_s) else ''} | "
                      f"{used[i] if i < len(used) else ''} |")
    if eq:
        md += ["", f"ε_q field at output step {eq['step']}: max |Δε_q| = {eq['max_abs']:.3g}, "
               f"relative L2 difference {eq['relative_l2']:.3g}"]
    md += ["", f"![The reference and the candidate: σ_a and its difference]({CURVES})", ""]
    if judged is not None:
        from .tables import cost_lines, divergence_line, tolerance_table
        md += ["## The ensemble", "", divergence_line(judged.ensemble), "",
               *tolerance_table(judged.ensemble), "", *cost_lines(judged.ensemble), ""]
    from ..report.render import markdown_to_html
    (out / "report.md").write_text("\n".join(md))
    (out / "report.html").write_text(markdown_to_html("\n".join(md), out, title=title[2:]))
    if band is not None:
        from .band import band_table
        md_band = ["", "## The band", ""] + band_table(band)
        (out / "report.md").write_text((out / "report.md").read_text() + "\n".join(md_band) + "\n")
    return {"verdict": verdict, "notes": notes, "fewer_solves": fewer, "less_wall": faster,
            "fewer_dem_steps": _less(steps), "max_diff_of_peak": max_diff,
            "eps_q": eq, "ok": ok,
            "figures": sorted(f.name for f in out.glob("*.png"))}


def _less(pair) -> float | None:
    """1 − candidate / reference (None when the reference has none: a run without DEM)."""
    return 1 - pair[1] / pair[0] if pair[0] else None


def _percent(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def _member_name(run: Path, judged: Judged | None) -> str | None:
    """The member of the ensemble that ``run`` is (None: not one, or no ensemble)."""
    if judged is None:
        return None
    here = Path(run).resolve()
    return next((n for n, f in judged.ensemble.members.items() if Path(f).resolve() == here),
                None)
