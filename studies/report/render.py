"""The report's text: Markdown tables and sections from the analysed runs, the HTML page
(markdown-it-py, figures embedded) and the report block of ``docs/results.md``.

Nothing here computes a number: every value comes from a
:class:`~studies.report.analysis.RunReport`.
"""
from __future__ import annotations

import base64
import html
import os
import re
from pathlib import Path

import numpy as np

from .analysis import BAND_PERCENTILE, DIFFUSE_RATIO

MARK_BEGIN, MARK_END = "<!-- report:begin -->", "<!-- report:end -->"
TITLE = "Section 4 report: strain localization (Guo & Zhao 2016, Figs. 6–14)"


# --------------------------------------------------------------------------- numbers as text

def md_table(head, rows) -> list[str]:
    """A Markdown table (pipes in cells escaped)."""
    def cell(c):
        return str(c).replace("|", "\\|")
    out = ["| " + " | ".join(map(cell, head)) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(map(cell, r)) + " |" for r in rows]
    return out


def kpa(v) -> str:
    return "–" if v is None else f"{v / 1e3:.0f} kPa"


def pct(v, nd=2) -> str:
    return "–" if v is None else f"{100 * v:.{nd}f} %"


def angle(band, key) -> str:
    """An angle of the band fit for a table: '–' without a fit, '(…)' for a diffuse field."""
    if band is None or not np.isfinite(band[key]):
        return "–"
    return f"({band[key]:.0f}°)" if band["diffuse"] else f"{band[key]:.0f}°"


def xyz(x) -> str:
    return f"({x[0]:.4f}, {x[1]:.4f}, {x[2]:.4f}) m"


def void_ratio(achieved: float | None, target: float) -> str:
    """e0 as the packing reached it, the scene's target beside it (the two differ by up
    to rve.void_ratio_tol)."""
    if achieved is None:
        return f"e0 target {target} (achieved value unknown: packing not in this cache)"
    return f"e0 = {achieved:.4f} (target {target})"


# --------------------------------------------------------------------------- one run

def _run_header(rr) -> list[str]:
    r = rr.run
    sc = r.scene
    weak = (f"; weak rows {sc.weak_zone.rows} "
            f"{void_ratio(rr.weak_void_ratio, sc.weak_zone.void_ratio)}" if r.weak else "")
    return [f"### {r.label}", "",
            f"`{r.dir}`: {r.test.upper()}, {r.shape} {list(sc.specimen.elements)} elements "
            f"({r.spec.n_elements * 8} Gauss points), RVEs of {sc.rve.particles} particles "
            f"({void_ratio(rr.void_ratio, sc.rve.void_ratio)}{weak}), {sc.load_steps} steps "
            f"to |ε_a| = {pct(sc.loading.axial_strain, 1)}, rve.update = {sc.rve.update}; "
            + ("completed" if r.completed else "**not completed**")
            + (f" in {r.summary['wall_seconds']:.0f} s." if r.summary else " (no summary.json)."),
            ""]


def _curve_lines(c: dict) -> list[str]:
    return [f"Curve: peak σ_a {kpa(c['peak'])} at ε_a {pct(c['peak_strain'])}, minimum "
            f"{kpa(c['min'])} at {pct(c['min_strain'])}, final {kpa(c['final'])} at "
            f"{pct(c['final_strain'])} (residual, mean of the last quarter: {kpa(c['residual'])}).",
            ""]


def _band_lines(rr) -> list[str]:
    """ε_q statistics of the last output step and the band fit with its verdict."""
    r, s, b = rr.run, rr.stats, rr.band
    md = [f"ε_q at the last output step ({int(r.out_steps[-1])}, ε_a = "
          f"{pct(r.output_strain()[-1])}), {len(r.field('eps_q'))} Gauss points:", ""]
    md += md_table(("min", "20 %", "median", "mean", "80 %", "max", "max/median", "max at"),
                   [(f"{s['min']:.4f}", f"{s['p20']:.4f}", f"{s['median']:.4f}",
                     f"{s['mean']:.4f}", f"{s['p80']:.4f}", f"{s['max']:.4f}",
                     f"{s['max_over_median']:.2f}", f"gp {s['max_gp']} {xyz(s['max_at'])}")])
    n = b["normal"]
    minor = {"ctc": "lateral, in the dip plane", "pbc": "x", "cte": "vertical"}[r.test]
    if np.isfinite(b["dip"]):
        fit = (f"plane normal ({n[0]:.2f}, {n[1]:.2f}, {n[2]:.2f}) through "
               f"{xyz(b['centre'])}; **dip {b['dip']:.1f}° from the horizontal, "
               f"{b['angle_to_minor']:.1f}° to the minor principal stress direction** "
               f"({minor}); planarity λ_min/λ_mid = {b['planarity']:.2f}")
    else:
        fit = "too few points for a plane"
    verdict = (f"**Verdict: diffuse, no band** (max/median ε_q {b['max_over_median']:.2f} "
               f"< {DIFFUSE_RATIO}; the fit above is then no band's)" if b["diffuse"] else
               f"Verdict: localized (max/median ε_q {b['max_over_median']:.2f} ≥ "
               f"{DIFFUSE_RATIO})")
    return md + ["", f"Shear band: {b['n_points']} points above ε_q = {b['threshold']:.4f}; "
                 f"{fit}. {verdict}.", ""]


def _stress_and_rotation_lines(rr) -> list[str]:
    md = []
    if rr.principal is not None:
        w, v = rr.principal
        md += [f"Principal stresses of the mean Gauss-point stress at that step: "
               f"{w[2] / 1e3:.0f} / {w[1] / 1e3:.0f} / {w[0] / 1e3:.0f} kPa (major / "
               f"intermediate / minor), minor direction ({v[0]:.2f}, {v[1]:.2f}, {v[2]:.2f}).", ""]
    if rr.rotation:
        ro = rr.rotation
        md += [f"Mean particle rotation |θ| (eq. 16) at the last output step: "
               f"{ro['inside']:.4f} rad at the top-20 % ε_q points, {ro['rest']:.4f} rad "
               f"elsewhere (×{ro['ratio']:.2f}); max {ro['max']:.4f} rad.", ""]
    return md


def _points_lines(rr) -> list[str]:
    pts, hist = rr.points, rr.hist

    def one(w):
        h = hist[w]
        return (f"{w} = gp {pts[w]} at {xyz(pts['xyz'][pts[w]])} (reference), "
                f"ε_q {h['eps_q'][-1]:.4f}"
                + (f", ε_v {pct(h['eps_v'][-1])}" if "eps_v" in h else "")
                + (f", F_a {h['F_a'][-1]:.3f}" if "F_a" in h else ""))
    return ["Tracked Gauss points, picked from the last ε_q field among the points "
            + ("away from the platens (not in the element layers touching them): "
               if pts["away_from_platens"] else
               "(the mesh has fewer than 3 element layers: all points): ")
            + "; ".join(one(w) for w in ("inside", "outside")) + ".", ""]


def _micro_lines(rr) -> list[str]:
    if not rr.micro:
        return [f"Force chains and contact normals: {rr.micro_note or 'no RVE states.'}", ""]
    final = int(rr.run.out_steps[-1])
    note = "" if rr.micro_step == final else (
        f" — the last checkpoint; the run keeps RVE states only at checkpoints "
        f"(outputs.checkpoint_every) and not at its final step {final}")
    return [f"Force chains and contact normals: RVE states of step {rr.micro_step}{note}. "
            + "; ".join(f"{w}: {m['n_contacts']} contacts, mean |f_n| {m['fn'].mean():.1f} N, "
                        f"max {m['fn'].max():.1f} N, F_a (from the contacts) {m['F_a']:.3f}"
                        for w, m in rr.micro.items())
            + (f". {rr.micro_note}" if rr.micro_note else "."), ""]


def run_section(rr) -> list[str]:
    """The Markdown section of one analysed run: setup, curve, ε_q, band, points, figures."""
    md = _run_header(rr) + _curve_lines(rr.curve)
    if rr.stats:
        md += _band_lines(rr) + _stress_and_rotation_lines(rr) + _points_lines(rr)
        md += _micro_lines(rr)
    else:
        md += ["No Gauss-point fields stored (outputs.fields lacks eps_q): no band, points or "
               "microstructure.", ""]
    if not any("rendered by the run" in cap for cap, _ in rr.figures):
        md += ["The run rendered no contour figures (outputs.figures = false, or none yet).", ""]
    for cap, rel in rr.figures:
        md += [f"![{cap}]({rel.as_posix()})", ""]
    return md


def runs_table(reports) -> list[str]:
    """One row per run: loading, specimen, peak and final σ_a, max ε_q, band angles."""
    return md_table(("run", "loading", "specimen", "weak", "peak σ_a", "ε_a at peak",
                     "final σ_a", "max ε_q", "max/median", "band dip", "to minor", "completed"),
                    [(rr.run.label, rr.run.test.upper(), rr.run.shape,
                      "yes" if rr.run.weak else "no",
                      kpa(rr.curve["peak"]), pct(rr.curve["peak_strain"]),
                      kpa(rr.curve["final"]),
                      f"{rr.stats['max']:.3f}" if rr.stats else "–",
                      f"{rr.stats['max_over_median']:.2f}" if rr.stats else "–",
                      angle(rr.band, "dip"), angle(rr.band, "angle_to_minor"),
                      "yes" if rr.run.completed else "no") for rr in reports])


# --------------------------------------------------------------------------- the document

def curves_lines(curves, refs, rve_ref: bool, out: Path) -> list[str]:
    """The σ_a–ε_a section: ``curves`` = [(path, runs, references, figure file)]."""
    md = ["## Nominal axial stress against axial strain (Figs. 6–7)", ""]
    for path, group, path_refs, fig in curves:
        md += [f"![{path.upper()}: nominal axial stress of "
               + ", ".join(r.label for r in group)
               + (", pure-RVE reference as open circles" if path_refs else "")
               + f"]({fig.relative_to(out).as_posix()})", ""]
    if refs:
        md += ["Open circles: the pure-DEM element test (`studies/report/rve_test.py`) of the "
               "runs' [rve] packing under the same loading and confining pressure, at the runs' DEM "
               "steps per unit strain, to their final |ε_a| (σ_a = −σ_zz of the cell); cached in "
               "the report folder's "
               + ", ".join(f"`{(r['folder']).relative_to(out).as_posix()}/`" for r in refs)
               + ".", ""]
    elif not rve_ref:
        md += ["Pure-RVE reference skipped (--no-rve-reference).", ""]
    return md


def report_markdown(runs, reports, curves, refs, rve_ref: bool, out: Path,
                    paper_rows: list[str], finding_lines: list[str], extra=()) -> str:
    """The whole report.md: curves, the paper's numbers (``paper_rows``), its findings
    (``finding_lines``), the ``extra`` sections' lines (the localization section), the runs
    table and one section per run."""
    md = [f"# {TITLE}", "",
          "Runs: " + ", ".join(f"`{r.dir}`" for r in runs) + ". Compression positive "
          "(σ_a nominal = top force / initial top area; p = −tr σ/3; ε_v = −tr ε).", ""]
    md += curves_lines(curves, refs, rve_ref, out)
    md += ["## The paper's numbers and this project's", "",
           "Uniform cube runs (CTC, CTE, PBC) and the weak cube runs for the drop; the paper's "
           "runs: 1024 elements, 8192 RVEs of 1000 particles, |ε_a| = 10 %. Paper values from "
           "the text of section 4 (figure values the text does not quote are marked so).", ""]
    md += paper_rows
    md += ["", "Band angles: the Gauss points with ε_q above the "
           f"{BAND_PERCENTILE:.0f}th percentile of the last output step (deformed coordinates), "
           "a plane fitted by ε_q-weighted PCA (normal = least-variance direction); the angle "
           "between that plane and the minor principal stress direction (CTC: the lateral "
           "direction in the band's dip plane; PBC: x, y being the plane-strain direction; CTE: "
           "vertical, as the paper's Fig. 12) and the dip from the horizontal. One plane: "
           "conjugate bands (an X) fit as their mean plane; λ_min/λ_mid tells how planar the "
           f"points are. A field with max/median ε_q < {DIFFUSE_RATIO} is called diffuse (no band).", ""]
    md += ["## Qualitative findings of the paper, checked", ""]
    md += finding_lines
    md += ["", *extra] if extra else []
    md += ["", "## Runs", ""]
    md += runs_table(reports)
    md += [""]
    for rr in reports:
        md += run_section(rr)
    return "\n".join(md).rstrip("\n") + "\n"


# --------------------------------------------------------------------------- HTML, results.md

CSS = ("body{font-family:sans-serif;max-width:1150px;margin:2em auto;line-height:1.4}"
       "table{border-collapse:collapse;margin:0.6em 0}td,th{border:1px solid #bbb;"
       "padding:3px 7px;font-size:90%}th{background:#eee}img{max-width:100%}"
       "figure{margin:1em 0}figcaption{font-size:85%;color:#555}code{background:#f4f4f4}")


def _figure_image(self, tokens, idx, options, env):
    """An image alone in its paragraph: the <img> and its alt text as the figure caption."""
    from markdown_it.renderer import RendererHTML
    img = RendererHTML.image(self, tokens, idx, options, env)
    if not tokens[idx].meta.get("figure"):
        return img
    return img + "<figcaption>" + self.renderInline(tokens[idx].children, options, env) + \
        "</figcaption>"


def _embed_figures(tokens, base: Path) -> None:
    """PNGs referenced relative to ``base`` become data URIs; a paragraph holding only an
    image becomes a <figure> (the page is one file to send)."""
    for i, tok in enumerate(tokens):
        kids = tok.children or []
        if tok.type != "inline" or not any(k.type == "image" for k in kids):
            continue
        for k in kids:
            if k.type != "image":
                continue
            f = base / k.attrGet("src")
            if f.is_file():
                data = base64.b64encode(f.read_bytes()).decode()
                k.attrSet("src", f"data:image/png;base64,{data}")
        if len(kids) == 1 and tokens[i - 1].type == "paragraph_open":
            kids[0].meta["figure"] = True
            tokens[i - 1].tag = tokens[i + 1].tag = "figure"


def markdown_to_html(md: str, base: Path, title: str = "report") -> str:
    """The Markdown (CommonMark and tables, raw HTML off) as one HTML page, PNGs embedded."""
    from markdown_it import MarkdownIt
    parser = MarkdownIt("commonmark", {"html": False}).enable("table")
    parser.add_render_rule("image", _figure_image)
    tokens = parser.parse(md)
    _embed_figures(tokens, Path(base))
    body = parser.renderer.render(tokens, parser.options, {})
    return (f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{html.escape(title)}"
            f"</title><style>{CSS}</style></head><body>\n{body}</body></html>\n")


def update_results_md(results_md, report_md: str, report_dir: Path) -> Path:
    """Put ``report_md`` (headings one level down, image paths relative to ``results_md``)
    between the report markers of ``results_md``; the markers are appended when absent."""
    target = Path(results_md)
    rel = Path(os.path.relpath(Path(report_dir).resolve(), target.parent.resolve()))

    def fix(m):
        return f"![{m.group(1)}]({(rel / m.group(2)).as_posix()})"
    body = re.sub(r"!\[([^\]]*)\]\(([^)]+)\)", fix, report_md)
    body = re.sub(r"^(#+) ", r"#\1 ", body, flags=re.M).strip("\n")
    block = f"{MARK_BEGIN}\n{body}\n{MARK_END}"
    text = target.read_text() if target.exists() else ""
    a, b = text.find(MARK_BEGIN), text.find(MARK_END)
    if a >= 0 and b > a:
        text = text[:a] + block + text[b + len(MARK_END):]
    else:
        text = text.rstrip("\n") + ("\n\n" if text.strip() else "") + block + "\n"
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(text)
    return target
