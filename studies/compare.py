"""``femxdem compare REF_DIR CANDIDATE_DIR --band BAND_DIR --out DIR``: a candidate run (a
faster scheme, a warm start) against a pure reference run, judged with a measured band.

Writes ``report.md`` and ``report.html`` (self-contained, figures inlined) with DEM solves,
DEM steps and worker seconds, Newton rounds, the nominal stress–strain curves overlaid with
their difference, the ε_q field difference at the last common output step, and a verdict:
PASS when the candidate is as close to every run of the band (``femxdem band``) as those
reference runs are to each other (studies/band.py), FAIL otherwise. Without a band there is
no verdict: a fixed percentage is not a measure of what two reference runs agree to.
"""
from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np
import xarray as xr

from coupled.errors import UserError
from coupled.run_folder import AtomicFolder, check_new_output, require_run
from data_schema import read_records

from .plotting import figure, save


RUN_NEEDS = ("results.nc", "summary.json")
REPORT_FILES = ("report.md", "report.html", "curves.png")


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


def compare(pure_dir, surr_dir, out, overwrite: bool = False, band=None) -> dict:
    """Write the report into ``out`` (through a folder beside it, renamed at the end: a
    failure leaves no half-written report); refused before anything is written when the
    inputs are not finished runs of one mesh, or ``out`` exists and not ``overwrite``.
    ``band``: a band folder (``femxdem band``) or a loaded :class:`studies.band.Band`."""
    from .band import Band
    check_inputs(pure_dir, surr_dir)
    check_new_output(out, overwrite, "a comparison report", own_names=REPORT_FILES)
    if band is not None and not isinstance(band, Band):
        if not (Path(band) / "band.json").exists():
            raise UserError(f"--band {band}: no band.json there",
                            f"make it with: femxdem band SCENE --out {band}")
        band = Band.load(band)
    pure, surr = _load(Path(pure_dir)), _load(Path(surr_dir))
    with AtomicFolder(out) as tmp:
        return _write_report(pure, surr, tmp, band)


def _write_report(pure: dict, surr: dict, out: Path, band=None) -> dict:
    pe, ps = pure["results"]["axial_strain"], pure["results"]["axial_stress"]
    se, ss = surr["results"]["axial_strain"], surr["results"]["axial_stress"]
    peak = float(np.max(ps))
    diff = np.interp(pe, se, ss) - ps
    max_diff = float(np.max(np.abs(diff)) / peak)
    fig, (a1, a2) = figure(2)
    a1.plot(100 * pe, ps / 1e3, "-", label="reference")
    a1.plot(100 * se, ss / 1e3, "--", label="candidate")
    a1.set_xlabel("axial strain ε_a (%)")
    a1.set_ylabel("nominal axial stress σ_a (kPa)")
    a1.legend()
    a2.plot(100 * pe, 100 * diff / peak, "-")
    if band is not None:
        for sign in (1, -1):
            a2.axhline(sign * 100 * band.band.max_of_peak, color="r", lw=0.5)
    a2.set_xlabel("axial strain ε_a (%)")
    a2.set_ylabel("σ_a difference (% of reference peak; red: band)")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    save(fig, out / "curves.png")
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
    fewer = 1 - solves[1] / solves[0]
    faster = 1 - wall[1] / wall[0]
    steps = (sp["dem_steps"], ss_["dem_steps"])
    worker = (sp["time_breakdown"]["dem"], ss_["time_breakdown"]["dem"])
    cost = (f"{100 * (1 - steps[1] / steps[0]):.1f} % fewer DEM steps, "
            f"{100 * (1 - worker[1] / worker[0]):.1f} % less worker time, "
            f"{100 * fewer:.1f} % fewer DEM solves")
    if band is None:
        ok, verdict = None, (f"NO VERDICT (no band given: femxdem band SCENE --out DIR): max "
                             f"|Δσ_a| = {100 * max_diff:.2f} % of the reference peak; {cost}")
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
    md = ["# A candidate run against the pure coupled reference", "",
          f"reference: `{pure['dir']}`  candidate: `{surr['dir']}`", "", f"**{verdict}**", "",
          "| | reference | candidate |", "|---|---|---|"]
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
    md += ["", "![curves](curves.png)", ""]
    (out / "report.md").write_text("\n".join(md))
    png = base64.b64encode((out / "curves.png").read_bytes()).decode()
    html = "\n".join(md).replace("![curves](curves.png)", f'<img src="data:image/png;base64,{png}">')
    (out / "report.html").write_text("<html><meta charset='utf-8'><body><pre style='font-family:sans-serif'>"
                                     + html + "</pre></body></html>")
    if band is not None:
        from .band import band_table
        md_band = ["", "## The band", ""] + band_table(band)
        (out / "report.md").write_text((out / "report.md").read_text() + "\n".join(md_band) + "\n")
    return {"verdict": verdict, "fewer_solves": fewer, "less_wall": faster,
            "fewer_dem_steps": 1 - steps[1] / steps[0], "max_diff_of_peak": max_diff,
            "eps_q": eq, "ok": ok}
