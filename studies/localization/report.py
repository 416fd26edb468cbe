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

from .measure import PLANE_LABEL, PLANES
from .theory import THEORIES

SECTION = "## Strain localization: shear-band orientation, width and contrast (issue 35)"
PLANE_SHORT = {"xz": "x–z surface (y = 0)", "yz": "y–z surface (x = 0)",
               "diagonal": "vertical diagonal", "3d": "3D plane fit"}
FIG12_PLANE = "xz"   # the plane the orientation findings compare runs on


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
def _deg(v, step=None) -> str:
    if v is None or not np.isfinite(v):
        return "–"
    if step is None:
        return f"{v:.1f}°"
    return f"{v:.1f}° ± {step:.1f}°" if np.isfinite(step) else f"{v:.1f}° ± –"


def _num(v, step=None, nd=3) -> str:
    if v is None or not np.isfinite(v):
        return "–"
    if step is None:
        return f"{v:.{nd}f}"
    return f"{v:.{nd}f} ± {step:.{nd}f}" if np.isfinite(step) else f"{v:.{nd}f} ± –"


def _pct(v, step=None) -> str:
    if v is None or not np.isfinite(v):
        return "–"
    return _num(100 * v, None if step is None else 100 * step, 2) + " %"


def _kpa(v) -> str:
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
            th_cells = [_deg(th[k]) if th else "not measured" for k, _ in THEORIES]
            rows.append((label, PLANE_SHORT[name], _deg(b["angle"], b["angle_step"]),
                         *th_cells, _num(b["width_el"], b["width_el_step"], 2),
                         _num(b["eps_q_in"], b["eps_q_in_step"]),
                         _num(b["eps_q_out"], b["eps_q_out_step"]),
                         "diffuse" if b["diffuse"] else "band"))
    return _md_table(("run", "plane", "measured θ ± resolution", *[t for _, t in THEORIES],
                      "width (h) ± resolution", "ε_q in band", "ε_q outside", "verdict"), rows)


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
        rows = [("minimum σ_a (CTE)", paper("cte_min"), f"{_kpa(c['min'])} at "
                 f"{_pct(c['min_strain'])}"),
                ("residual σ_a", paper("cte_residual"), _kpa(c["residual"]))]
    else:
        rows = [("peak σ_a", paper(f"{t}_peak"), _kpa(c["peak"])),
                ("strain at which softening sets in (the peak)", paper(f"{t}_peak_strain"),
                 _pct(c["peak_strain"]))]
    rows.append(("max ε_q, last output step", paper(f"{t}_max_eps_q"),
                 f"{m['eps_q']['max']:.3f} at |ε_a| = {100 * abs(m['axial_strain']):.1f} %"))
    if "eps_v_in" in b:
        rows.append(("ε_v in / out of the band (means, 3D band points)", "–",
                     f"{_pct(b['eps_v_in'], b['eps_v_in_step'])} / "
                     f"{_pct(b['eps_v_out'], b['eps_v_out_step'])}"))
    if pts["inside"]["eps_v"] is not None:
        rows.append(("ε_v at point A (max ε_q) / point B (min ε_q), final",
                     paper(f"{t}_inside_eps_v") if t != "cte" else "–",
                     f"{_pct(pts['inside']['eps_v'])} / {_pct(pts['outside']['eps_v'])}"))
    if t == "pbc" and pts["inside"]["q_peak"] is not None:
        rows.append(("q at point A: peak, final", paper("pbc_inside_q"),
                     f"{_kpa(pts['inside']['q_peak'])}, {_kpa(pts['inside']['q_final'])}"))
    return rows


# ------------------------------------------------------------------------------ findings
def _pick(items, path):
    """The uniform (no weak row) run of ``path`` with the most elements, or None."""
    cands = [(label, m, th) for label, m, th in items if m["test"] == path and not m["weak"]]
    return max(cands, key=lambda x: int(np.prod(x[1]["elements"]))) if cands else None


def _plane(item, name=FIG12_PLANE):
    return None if item is None or item[1]["planes"].get(name) is None \
        else item[1]["planes"][name]


def _finite(*bs):
    return all(b is not None and np.isfinite(b["angle"]) for b in bs)


def _res(*bs) -> float:
    """The combined resolution of measured angles (root sum of squares, NaN taken as 0)."""
    return math.sqrt(sum((b["angle_step"] if np.isfinite(b["angle_step"]) else 0.0) ** 2
                         for b in bs))


def finding_ordering(items) -> str:
    name = ("**Band angle CTC > PBC ≳ CTE** (§4.2, Fig. 12; on the "
            f"{PLANE_SHORT[FIG12_PLANE]} plane)")
    ctc, pbc, cte = (_pick(items, p) for p in ("ctc", "pbc", "cte"))
    missing = [p.upper() for p, r in (("ctc", ctc), ("pbc", pbc), ("cte", cte)) if r is None]
    if missing:
        return f"- {name}: not run (no uniform {' or '.join(missing)} localization run)."
    a, b, c = (_plane(x) for x in (ctc, pbc, cte))
    if not _finite(a, b, c):
        return f"- {name}: not run (no band trace fitted on that plane in every run)."
    ok = a["angle"] > b["angle"] and b["angle"] >= c["angle"] - _res(b, c)
    return (f"- {name}: {'holds' if ok else 'does not hold'}: CTC {_deg(a['angle'], a['angle_step'])} "
            f"({ctc[0]}), PBC {_deg(b['angle'], b['angle_step'])} ({pbc[0]}), CTE "
            f"{_deg(c['angle'], c['angle_step'])}{' (diffuse)' if c['diffuse'] else ''} "
            f"({cte[0]}); ≳: PBC at least CTE less their combined resolution "
            f"{_res(b, c):.1f}°.")


def finding_diagonal(items) -> str:
    name = "**CTC: the band angle on the diagonal plane below that on the surface** (§4.2, Fig. 12)"
    ctc = _pick(items, "ctc")
    if ctc is None:
        return f"- {name}: not run (no uniform CTC localization run)."
    d, xz, yz = (_plane(ctc, p) for p in ("diagonal", "xz", "yz"))
    surf = [b for b in (xz, yz) if b is not None and np.isfinite(b["angle"])]
    if d is None or not np.isfinite(d["angle"]) or not surf:
        return f"- {name}: not run (no band trace on the diagonal or surface planes)."
    ok = all(d["angle"] < b["angle"] for b in surf)
    close = any(abs(d["angle"] - b["angle"]) <= _res(d, b) for b in surf)
    return (f"- {name}: {'holds' if ok else 'does not hold'}: diagonal "
            f"{_deg(d['angle'], d['angle_step'])}, surface x–z {_deg(xz['angle'] if xz else None)}"
            f", y–z {_deg(yz['angle'] if yz else None)} ({ctc[0]})"
            + ("; a difference within the fits' resolution" if close else "") + ".")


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
            f"planarity {p1['planarity']:.2f} / {p2['planarity']:.2f}), residual "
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
    "PBC, vertical in CTE); the width √(12 λ), λ the ε_q-weighted variance of the band points' "
    "distance to the plane, in element sizes h; ε_q in band / outside: the mean at the band "
    "points / the rest. ± is the fit's resolution: half the change of each quantity when the "
    "band has one Gauss point more and one fewer (studies.ensemble.band_geometry); the "
    "estimator's own error on a 4×4×8 mesh is larger: on synthetic planes the PCA of a band "
    "clipped by the specimen's sides reads +1 to +3° steep (docs/localization.md). Theories "
    "from the run's packing's own peak friction angle φ and dilatancy angle ψ (the pure-RVE "
    "element test of the same path: docs/localization.md).")


def section_lines(items, figures=()) -> list[str]:
    """The whole section: ``items`` = [(label, measurement, theory)], ``figures`` =
    [(caption, relative path)]."""
    if not items:
        return []
    md = [SECTION, "", METHOD, "", *angle_table(items), "", *theory_lines(items), ""]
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
    from .figures import plane_figures
    from .measure import measure_run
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
    return section_lines(items, figures)
