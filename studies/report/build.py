"""The report put together: each run analysed and drawn, the references read, files written."""
from __future__ import annotations

import shutil
from pathlib import Path

from .analysis import (RunReport, curve_measures, eps_q_stats, fit_band, pick_points,
                       point_histories, principal_stresses, rotation_contrast)
from .figures import band_figure, microstructure_figure, points_figure, stress_strain_figure
from .paper import findings, paper_table
from .render import markdown_to_html, report_markdown, update_results_md
from .runs import PATHS, RunData, achieved_void_ratio, assign_slugs, checkpoint_step, load_run
from .states import point_snapshots

# the contours a run renders (coupled/figures.py), the last of each copied into the report
RUN_FIGURES = {"eps_q_step*.png": "ε_q on the outer faces and vertical slices",
               "rotation_x_step*.png": "mean particle rotation θ_x (eq. 16) on the mid-plane",
               "rotation_y_step*.png": "mean particle rotation θ_y (eq. 16) on the mid-plane"}


def _copy_run_figures(run: RunData, out: Path, figdir: Path) -> list[tuple[str, Path]]:
    """The last contour of each kind the run rendered, copied: [(caption, relative path)]."""
    src = run.dir / "figures"
    made = []
    for pat, what in RUN_FIGURES.items():
        for f in sorted(src.glob(pat))[-1:] if src.exists() else []:
            dst = figdir / f"{run.slug}_{f.name}"
            shutil.copyfile(f, dst)
            step = int(f.stem[-5:])
            ea = run.strain_at_step(step)
            when = f"step {step}" + ("" if ea is None else f", ε_a = {100 * ea:.2f} %")
            made.append((f"{run.label}: {what}, {when} (rendered by the run)",
                         dst.relative_to(out)))
    return made


def _analyse_fields(rr: RunReport, out: Path, figdir: Path) -> None:
    """ε_q statistics, band, rotation, principal stresses and the two points, drawn."""
    run = rr.run
    xyz, e = run.gauss_xyz(), run.field("eps_q")
    rr.stats = eps_q_stats(e, xyz)
    rr.band = fit_band(xyz, e, run.test)
    rr.rotation = rotation_contrast(run)
    if run.field("stress") is not None:
        rr.principal = principal_stresses(run.field("stress"))
    p = figdir / f"{run.slug}_band.png"
    band_figure(run, xyz, e, rr.band, p)
    rr.figures.append((f"{run.label}: ε_q at the Gauss points of the last output step and "
                       "the fitted band plane", p.relative_to(out)))
    rr.points = pick_points(run)
    rr.hist = {w: point_histories(run, rr.points[w]) for w in ("inside", "outside")}
    p = figdir / f"{run.slug}_points.png"
    points_figure(run, rr.points, rr.hist, p)
    rr.figures.append((f"{run.label}: the two tracked Gauss points (ε_v, q–p, F_a)",
                       p.relative_to(out)))


def _analyse_states(rr: RunReport, out: Path, figdir: Path) -> None:
    """Force chains and contact normals of the two points from the last checkpoint."""
    run = rr.run
    rr.micro_step = checkpoint_step(run)
    rr.micro, missing = point_snapshots(run, rr.points)
    if missing:
        rr.micro_note = "state file missing, skipped (" + "; ".join(missing) + ")."
    if rr.micro:
        p = figdir / f"{run.slug}_microstructure.png"
        microstructure_figure(run, rr.micro, rr.points, rr.micro_step, p)
        rr.figures.append((f"{run.label}: force chains and contact-normal distribution of "
                           f"the two points, step {rr.micro_step}", p.relative_to(out)))


def analyse(run: RunData, out: Path, figdir: Path, microstructure: bool = True,
            log=print) -> RunReport:
    """Everything the report says of one run, its figures drawn into ``figdir``."""
    rr = RunReport(run, curve_measures(run), void_ratio=achieved_void_ratio(run.scene))
    if run.weak:
        rr.weak_void_ratio = achieved_void_ratio(run.scene, run.scene.weak_zone.void_ratio)
    rr.figures += _copy_run_figures(run, out, figdir)
    if not run.has_fields or run.field("eps_q") is None:
        return rr
    _analyse_fields(rr, out, figdir)
    if microstructure:
        _analyse_states(rr, out, figdir)
    else:
        rr.micro_note = "skipped (--no-microstructure)."
    return rr


def _curves(runs, out: Path, figdir: Path, rve_ref: bool, log) -> tuple[list, list]:
    """One σ_a–ε_a figure per loading: [(path, runs, references, figure)], all references.
    References are the :mod:`studies.report.rve_reference` step's, made (or found cached) only
    when ``rve_ref``."""
    from .rve_reference import make_references, read_reference
    curves, refs_all = [], []
    for path in PATHS:
        group = [r for r in runs if r.test == path]
        if not group:
            continue
        refs = [read_reference(f, cached) for f, cached in
                make_references(group, out, log=log)] if rve_ref else []
        refs_all += refs
        p = figdir / f"stress_strain_{path}.png"
        stress_strain_figure(path, group, refs, p)
        curves.append((path, group, refs, p))
    return curves, refs_all


def report(run_dirs, out, rve_ref: bool = True, results_md=None,
           microstructure: bool = True, log=print) -> dict:
    """Write ``out/report.md``, ``out/report.html`` and ``out/figures/*.png`` for the runs.

    ``rve_ref``: run (or reuse, cached in ``out/rve_reference/``) the pure-RVE reference
    step and draw it; ``microstructure``: read the checkpointed RVE states (YADE);
    ``results_md``: also put the Markdown into that file's report block."""
    runs = [load_run(d) for d in run_dirs]
    if not runs:
        raise ValueError("report: give at least one run folder")
    assign_slugs(runs)
    out = Path(out)
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    for old in figdir.glob("*.png"):
        old.unlink()
    reports = [analyse(r, out, figdir, microstructure=microstructure, log=log) for r in runs]
    curves, refs = _curves(runs, out, figdir, rve_ref, log)
    from ..localization.report import localization_section   # [] without localization runs
    text = report_markdown(runs, reports, curves, refs, rve_ref, out,
                           paper_table(reports), findings(reports),
                           extra=localization_section(reports, out, figdir, log=log))
    (out / "report.md").write_text(text)
    (out / "report.html").write_text(markdown_to_html(text, out, title="Section 4 report"))
    if results_md:
        update_results_md(results_md, text, out)
    return {"report_md": out / "report.md", "report_html": out / "report.html",
            "figures": sorted(figdir.glob("*.png")), "reports": reports, "markdown": text,
            "references": refs}


REPORT_FILES = ("report.md", "report.html", "figures", "rve_reference")
"""What a report folder holds (rve_reference/ is the cache a later report reuses)."""


def write_report(run_dirs, out, overwrite: bool = False, **kw) -> dict:
    """:func:`report` into ``out``: refused when ``out`` holds anything but a report, or a
    report and not ``overwrite`` (its own files are replaced, the rve_reference/ cache kept);
    a report folder this call created is removed again when the report fails, so no
    half-written one is left behind. ``kw``: :func:`report`'s options."""
    from coupled.run_folder import check_new_output
    out = Path(out)
    check_new_output(out, overwrite, "a report", own_names=REPORT_FILES)
    created = not out.exists()
    try:
        return report(run_dirs, out, **kw)
    except BaseException:
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise
