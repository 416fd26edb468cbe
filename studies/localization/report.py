"""The localization section of ``femxdem report`` and of a localization run's own
``localization.md``: the band against the three theories, its width and ε_q contrast, the
paper's numbers per run, and the paper's qualitative findings on localization, each checked.

A run is a localization run when its scene is one of studies/scenes/localization (its name
starts with ``localization``) or its folder holds the study's ``localization.json`` (a record
of :mod:`studies.localization.study`); other runs get no section, and the rest of the report
is as it was.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .measure import ARMS_LABEL, PLANE_LABEL, PLANES, arms
from .theory import THEORIES

SECTION = "## Strain localization: shear-band orientation, width and contrast (issue 35)"
PLANE_SHORT = {"xz": "x–z surface (y = 0)", "yz": "y–z surface (x = 0)",
               "diagonal": "vertical diagonal", "3d": "3D plane fit"}


# ------------------------------------------------------------------------------ choosing
def is_localization_run(run) -> bool:
    return (run.scene.scene.name.startswith("localization")
            or (Path(run.dir) / "localization.json").exists())


def theory_for(run, search) -> dict | None:
    """φ, ψ and the orientations from the element test of the run's packing and path found
    in ``search`` (folders of element tests), else the run's own ``localization.json``'s."""
    from .theory import angles_from_element_test, element_test_for
    folder = element_test_for(run, search)
    if folder is not None:
        return angles_from_element_test(folder)
    stored = Path(run.dir) / "localization.json"
    if stored.exists():
        return json.loads(stored.read_text()).get("theory")
    return None


# ------------------------------------------------------------------------------ text bits
def deg(v, step=None) -> str:
    if v is None or not np.isfinite(v):
        return "–"
    if step is None:
        return f"{v:.1f}°"
    return f"{v:.1f}° ± {step:.1f}°" if np.isfinite(step) else f"{v:.1f}° ± –"


def num(v, step=None, nd=3) -> str:
    if v is None or not np.isfinite(v):
        return "–"
    if step is None:
        return f"{v:.{nd}f}"
    return f"{v:.{nd}f} ± {step:.{nd}f}" if np.isfinite(step) else f"{v:.{nd}f} ± –"


def pct(v, step=None) -> str:
    if v is None or not np.isfinite(v):
        return "–"
    return num(100 * v, None if step is None else 100 * step, 2) + " %"


def kpa(v) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v / 1e3:.0f} kPa"


def _md_table(head, rows):
    from studies.report.render import md_table
    return md_table(head, rows)


def _measures(m: dict):
    """(plane key, its measurement) for the three planes and the 3D fit."""
    for name in PLANES:
        if m["planes"].get(name) is not None:
            yield name, m["planes"][name]
    yield "3d", m["band"]


# ------------------------------------------------------------------------------ tables
def angle_table(items) -> list[str]:
    """One row per run and plane: measured θ ± resolution, the three theories, width, ε_q
    inside and outside; ``items`` = [(label, measurement, theory or None)]."""
    rows = []
    for label, m, th in items:
        for name, b in _measures(m):
            th_cells = [deg(th[k]) if th else "not measured" for k, _ in THEORIES]
            c = m["conjugate"] if name == "3d" else b.get("conjugate") or {}
            measured = deg(b["angle"], b["angle_step"])
            width = (f"{num(b.get('fwhm_el'), None, 2)} (selection "
                     f"{num(b['width_el'], b['width_el_step'], 2)})")
            # an X: each plane's angle, one plane fits their mean; a face cut across an X's
            # arms (parallel traces, on a plane only): each trace's
            kind, two = arms(c, parallel=name != "3d")
            if kind == "conjugate":
                p1, p2 = two
                measured = (f"{p1['angle']:.1f}° and {p2['angle']:.1f}° (conjugate pair; "
                            f"one plane: {measured})")
                width = (f"{num(p1.get('fwhm_el'), None, 2)} and "
                         f"{num(p2.get('fwhm_el'), None, 2)} (each band; selection "
                         f"{p1['width_el']:.2f} and {p2['width_el']:.2f}; one plane: {width})")
            elif kind == "parallel":
                p1, p2 = two
                measured = (f"{p1['angle']:.1f}° and {p2['angle']:.1f}° (two parallel "
                            f"traces; one line: {measured})")
                width = (f"{num(p1.get('fwhm_el'), None, 2)} and "
                         f"{num(p2.get('fwhm_el'), None, 2)} (each trace; one line: {width})")
            verdict = "diffuse" if b["diffuse"] else ARMS_LABEL.get(kind, "band")
            rows.append((label, PLANE_SHORT[name], measured,
                         *th_cells, width,
                         num(b["eps_q_in"], b["eps_q_in_step"]),
                         num(b["eps_q_out"], b["eps_q_out_step"]), verdict))
    return _md_table(("run", "plane", "measured θ ± resolution", *[t for _, t in THEORIES],
                      "width (h): FWHM (selection ± resolution)", "ε_q in band",
                      "ε_q outside", "verdict"), rows)


def theory_lines(items) -> list[str]:
    out = []
    for label, m, th in items:
        if th is None:
            out.append(f"- {label}: no element test of its packing and path found (report "
                       "without --no-rve-reference, or run the study): theories not measured.")
            continue
        out.append(f"- {label}: {th['path'].upper()} element test of {th['particles']} "
                   f"particles to |ε_a| = {100 * th['strain']:.1f} %: φ = {th['phi']:.1f}° "
                   f"(peak stress ratio {th['stress_ratio_peak']:.3f} at ε_a = "
                   f"{100 * th['phi_strain']:.2f} %), ψ = {th['psi']:.1f}° (peak dilatancy "
                   f"rate at ε_a = {100 * th['psi_strain']:.2f} %); element test "
                   f"`{th['element_test']}`.")
    return out


def paper_rows(m: dict) -> list[tuple]:
    """The paper's numbers for the run's path beside the run's (Figs. 6, 8, 13)."""
    from studies.report.paper import PAPER

    def paper(key):
        return PAPER[key]["text"] + f" ({PAPER[key]['source']})" if key in PAPER else "–"
    t, c, b, pts = m["test"], m["curve"], m["band"], m["points"]
    if t == "cte":
        rows = [("minimum σ_a (CTE)", paper("cte_min"), f"{kpa(c['min'])} at "
                 f"{pct(c['min_strain'])}"),
                ("residual σ_a", paper("cte_residual"), kpa(c["residual"]))]
    else:
        rows = [("peak σ_a", paper(f"{t}_peak"), kpa(c["peak"])),
                ("strain at which softening sets in (the peak)", paper(f"{t}_peak_strain"),
                 pct(c["peak_strain"]))]
    rows.append(("max ε_q, last output step", paper(f"{t}_max_eps_q"),
                 f"{m['eps_q']['max']:.3f} at |ε_a| = {100 * abs(m['axial_strain']):.1f} %"))
    if "eps_v_in" in b:
        rows.append(("ε_v in / out of the band (means, 3D band points)", "–",
                     f"{pct(b['eps_v_in'], b['eps_v_in_step'])} / "
                     f"{pct(b['eps_v_out'], b['eps_v_out_step'])}"))
    if pts["inside"]["eps_v"] is not None:
        rows.append(("ε_v at point A (max ε_q) / point B (min ε_q), final",
                     paper(f"{t}_inside_eps_v") if t != "cte" else "–",
                     f"{pct(pts['inside']['eps_v'])} / {pct(pts['outside']['eps_v'])}"))
    if t == "pbc" and pts["inside"]["q_peak"] is not None:
        rows.append(("q at point A: peak, final", paper("pbc_inside_q"),
                     f"{kpa(pts['inside']['q_peak'])}, {kpa(pts['inside']['q_final'])}"))
    return rows


def estimator_lines(items) -> list[str]:
    """The fit's own error on each mesh among ``items``: measured − known angle over
    synthetic planes (:func:`studies.localization.synthetic.estimator_error`)."""
    from .synthetic import estimator_error
    meshes = sorted({(tuple(m["elements"]), tuple(m.get("size", (0.05, 0.05, 0.1))))
                     for _, m, _ in items}, key=lambda e: (int(np.prod(e[0])), e[1]))
    rows = []
    for el, size in meshes:
        err = estimator_error(el, size=size)
        rows.append(("×".join(map(str, el)) + f" ({' × '.join(f'{1e3 * s:g}' for s in size)} mm)",
                     *[f"{err[k]['mean']:+.1f}° / {err[k]['rms']:.1f}° / "
                       f"{err[k]['resolution_median']:.1f}°" if err[k]["n"] else "–"
                       for k in (*PLANES, "3d")]))
    return ["The fit's own error on the mesh, beside which the one-point resolution is small: "
            "measured − known angle over 60 synthetic planes (dips 20–70°, any azimuth, widths "
            "0.8–1.8 h, centres ± 4 mm; `python -m studies.localization.synthetic`), "
            "mean / RMS / the median one-point resolution:", "",
            *_md_table(("mesh", *[PLANE_SHORT[k] for k in (*PLANES, "3d")]), rows), ""]


def _band_size(m: dict) -> str:
    """The 3D band's angle and width, in mm and element sizes h: of a conjugate pair each
    band's (its one-plane fit is the X's spread)."""
    c, b = m["conjugate"], m["band"]
    if c.get("conjugate"):
        h = m["element_size"]
        return ("conjugate bands at 3D θ " + " and ".join(f"{p['angle']:.1f}°" for p in c["planes"])
                + ", widths (FWHM) " + " and ".join(
                    f"{num(1e3 * p.get('fwhm', math.nan), None, 1)} mm "
                    f"({num(p.get('fwhm_el'), None, 2)} h)" for p in c["planes"])
                + f" (h = {1e3 * h:.1f} mm)")
    return (f"3D θ {deg(b['angle'], b['angle_step'])}, width (FWHM) "
            f"{num(1e3 * b.get('fwhm', math.nan), None, 1)} mm ({num(b.get('fwhm_el'), None, 2)} h)")


def mesh_lines(items) -> list[str]:
    """The same loading at several meshes (the 2 × 2 × 4 twins): the band side by side."""
    groups: dict = {}
    for label, m, _ in items:
        groups.setdefault((m["test"], m["weak"]), []).append((label, m))
    out = []
    for (test, weak), g in groups.items():
        if len({tuple(m["elements"]) for _, m in g}) < 2:
            continue
        g.sort(key=lambda x: int(np.prod(x[1]["elements"])))
        out.append(f"- {test.upper()}{', weak row' if weak else ''}: " + "; ".join(
            f"{'×'.join(map(str, m['elements']))} ({label}, at ε_a = "
            f"{100 * abs(m['axial_strain']):.2f} %): {_band_size(m)}, max ε_q "
            f"{m['eps_q']['max']:.3f}, peak σ_a {kpa(m['curve']['peak'])}"
            for label, m in g) + ".")
    if not out:
        return []
    return ["Mesh dependence (a band whose width follows the element size, not a length, "
            "is the mesh's):", "", *out, ""]


# ------------------------------------------------------------------------------ findings
def _pick(items, path):
    """The uniform (no weak row) run of ``path`` with the most elements, or None."""
    cands = [(label, m, th) for label, m, th in items if m["test"] == path and not m["weak"]]
    return max(cands, key=lambda x: int(np.prod(x[1]["elements"]))) if cands else None


def _angle(item, plane=None) -> tuple[float, float, bool]:
    """(angle, resolution, conjugate) of a run in 3D or on ``plane`` (measure.band_angle)."""
    from .measure import band_angle
    return band_angle(item[1], plane)


def _rss(*steps) -> float:
    """The combined resolution of measured angles (root sum of squares, NaN taken as 0)."""
    return math.sqrt(sum((s if np.isfinite(s) else 0.0) ** 2 for s in steps))


def _said(a) -> str:
    return deg(a[0], a[1]) + (" (conjugate pair's mean)" if a[2] else "")


def finding_ordering(items) -> str:
    name = ("**Band angle CTC > PBC ≳ CTE** (§4.2, Fig. 12; the 3D band, a conjugate "
            "pair's mean angle)")
    ctc, pbc, cte = (_pick(items, p) for p in ("ctc", "pbc", "cte"))
    missing = [p.upper() for p, r in (("ctc", ctc), ("pbc", pbc), ("cte", cte)) if r is None]
    if missing:
        return f"- {name}: not run (no uniform {' or '.join(missing)} localization run)."
    a, b, c = (_angle(x) for x in (ctc, pbc, cte))
    if not all(np.isfinite(x[0]) for x in (a, b, c)):
        return f"- {name}: not run (no band plane fitted in every run)."
    res = _rss(b[1], c[1])
    ok = a[0] > b[0] and b[0] >= c[0] - res
    verdict = "holds" if ok else "does not hold"
    diffuse = " (diffuse)" if cte[1]["band"]["diffuse"] else ""
    return (f"- {name}: {verdict}: CTC {_said(a)} ({ctc[0]}), PBC {_said(b)} ({pbc[0]}), "
            f"CTE {_said(c)}{diffuse} ({cte[0]}); ≳: PBC at least CTE less their combined "
            f"resolution {res:.1f}°.")


def finding_diagonal(items) -> str:
    name = ("**CTC: the band angle on the diagonal plane below that on the surface** "
            "(§4.2, Fig. 12; the surface plane where the band's trace is steepest)")
    ctc = _pick(items, "ctc")
    if ctc is None:
        return f"- {name}: not run (no uniform CTC localization run)."
    d = _angle(ctc, "diagonal")
    surf = {p: _angle(ctc, p) for p in ("xz", "yz")}
    surf = {p: a for p, a in surf.items() if np.isfinite(a[0])}
    if not np.isfinite(d[0]) or not surf:
        return f"- {name}: not run (no band trace on the diagonal or surface planes)."
    top = max(surf, key=lambda p: surf[p][0])
    s = surf[top]
    ok = d[0] < s[0]
    close = abs(d[0] - s[0]) <= _rss(d[1], s[1])
    return (f"- {name}: {'holds' if ok else 'does not hold'}: diagonal {_said(d)} against "
            + ", ".join(f"{PLANE_SHORT[p]} {_said(a)}" for p, a in surf.items())
            + f" ({ctc[0]})" + ("; a difference within the fits' resolution" if close else "")
            + ".")


def finding_conjugate(items) -> str:
    name = "**PBC: conjugate planar bands** (§4.2, Figs. 8(c), 9)"
    pbc = _pick(items, "pbc")
    if pbc is None:
        return f"- {name}: not run (no uniform PBC localization run)."
    c = pbc[1]["conjugate"]
    if not c.get("planes"):
        return f"- {name}: not run ({c.get('why', 'no band points')}) ({pbc[0]})."
    p1, p2 = c["planes"]
    return (f"- {name}: {'holds' if c['conjugate'] else 'does not hold'}: two planes fitted "
            f"to the top-20 % ε_q points dip {p1['dip']:.0f}° and {p2['dip']:.0f}° (shares "
            f"{100 * p1['share']:.0f} / {100 * p2['share']:.0f} % of the band's ε_q, "
            f"planarity {p1['planarity']:.2f} / {p2['planarity']:.2f}, widths (FWHM) "
            f"{num(p1.get('fwhm_el'), None, 2)} / {num(p2.get('fwhm_el'), None, 2)} h), "
            f"residual "
            f"{c['residual_two']:.3g} m² against one plane's {c['residual_one']:.3g} m²"
            + ("" if c["conjugate"] else f"; fails: {c['why']}") + f" ({pbc[0]}).")


def finding_diffuse(items) -> str:
    from studies.report.analysis import DIFFUSE_RATIO
    name = "**CTE: diffuse failure, no band** (§4.2, Fig. 8(b))"
    cte = _pick(items, "cte")
    if cte is None:
        return f"- {name}: not run (no uniform CTE localization run)."
    b = cte[1]["band"]
    return (f"- {name}: {'holds' if b['diffuse'] else 'does not hold'}: max/median ε_q "
            f"{b['max_over_median']:.2f} ({'<' if b['diffuse'] else '≥'} {DIFFUSE_RATIO}) "
            f"({cte[0]}).")


def findings(items) -> list[str]:
    return [finding_ordering(items), finding_diagonal(items), finding_conjugate(items),
            finding_diffuse(items)]


# ------------------------------------------------------------------------------ the section
METHOD = (
    "Measured at the last output step from the ε_q field at the Gauss points (deformed "
    "positions). 3D: the plane through the top-20 % ε_q points (ε_q-weighted PCA, "
    "studies.report.analysis.fit_band); on a plane: the Gauss points within half an element "
    "layer of it (the x–z plane: the y = 0 face's Gauss layer; y–z: the x = 0 face's; the "
    "vertical diagonal plane through (0, 0) and (l_x, l_y): ±h/2), a line fitted in-plane the "
    "same way. θ is the angle to the minor principal stress direction (horizontal in CTC and "
    "PBC, vertical in CTE); the width, in element sizes h, is the full width at half maximum "
    "of the ε_q profile across the band (the mean ε_q in bins of h/4 of the distance to the "
    "plane, from the peak to the profile's floor; of an X each arm's, from the points nearer "
    "its plane), beside the selection's √(12 λ) (λ the ε_q-weighted variance of the band "
    "points' distance to the plane: bounded by the top-20 % selection itself, so near one "
    "element whatever the band); ε_q in band / outside: the mean at the band "
    "points / the rest. ± is the fit's resolution: half the change of each quantity when the "
    "band has one Gauss point more and one fewer (studies.ensemble.band_geometry); the "
    "estimator's own error on the mesh is larger (below: the PCA of a band clipped by the "
    "specimen's sides reads it steeper). Theories "
    "from the run's packing's own peak friction angle φ and dilatancy angle ψ (the pure-RVE "
    "element test of the same path: docs/localization.md).")


def section_lines(items, figures=()) -> list[str]:
    """The whole section: ``items`` = [(label, measurement, theory)], ``figures`` =
    [(caption, relative path)]."""
    if not items:
        return []
    md = [SECTION, "", METHOD, "", *angle_table(items), "", *estimator_lines(items),
          *theory_lines(items), "", *mesh_lines(items)]
    for label, m, _ in items:
        md += [f"The paper's numbers beside {label} ({m['test'].upper()}"
               f"{', weak row' if m['weak'] else ''}, {'×'.join(map(str, m['elements']))} "
               f"elements, step {m['step']}, ε_a = {100 * m['axial_strain']:.2f} %"
               f"{'' if m['completed'] else ', not completed'}):", ""]
        md += _md_table(("quantity", "paper (Guo & Zhao 2016)", "this run"), paper_rows(m))
        md += [""]
    md += ["Qualitative findings on localization, checked:", "", *findings(items), ""]
    for cap, rel in figures:
        md += [f"![{cap}]({Path(rel).as_posix()})", ""]
    return md[:-1]   # no blank line after the last: the report puts its own


def localization_section(reports, out, figdir, log=print) -> list[str]:
    """The report's section for the localization runs among ``reports`` ([] when none):
    each run measured (:func:`studies.localization.measure.measure_run`), its plane contours
    drawn into ``figdir``, the theories from the element tests in ``out/rve_reference`` or
    the run's own folder."""
    from .figures import history_figure, plane_figures
    from .measure import band_history, measure_run
    out, figdir = Path(out), Path(figdir)
    items, figures = [], []
    for rr in reports:
        run = rr.run
        if not is_localization_run(run):
            continue
        m = measure_run(run)
        if m is None:
            continue
        th = theory_for(run, [out / "rve_reference", Path(run.dir) / "rve_reference"])
        items.append((run.label, m, th))
        for p in plane_figures(run, m, figdir, prefix=f"{run.slug}_"):
            plane = p.stem.rsplit("_", 1)[-1]
            figures.append((f"{run.label}: ε_q, void ratio and mean particle rotation on the "
                            f"{PLANE_LABEL[plane]} (Figs. 8–11)", p.relative_to(out)))
        hist = history_figure(run.label, band_history(run), th,
                              figdir / f"{run.slug}_localization_history.png")
        if hist is not None:
            figures.append((f"{run.label}: the band's angle, width and ε_q contrast at every "
                            "output step", hist.relative_to(out)))
    return section_lines(items, figures)
