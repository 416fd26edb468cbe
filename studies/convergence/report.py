"""A refinement study's report: per knob the levels with quantities ± member scatter, cost
and distance to the limit in units of the packing scatter; the limits; the setting that is
converged enough; figures (each knob's sequences; error against cost, with the frontier)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .analysis import CURVES, SCALARS, Level, Sequence, Study

HEADLINE = ("peak", "pre_mean", "post_mean", "peak_strain", "eps_v_last", "sigma_a_pre", "eps_v")


def _fmt(x, nd=1):
    return "—" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def level_cost(lv: Level) -> str:
    d = lv.cost("dem_steps")
    w = lv.cost("wall_seconds")
    r = lv.cost("rounds")
    return (f"{d['median'] / 1e3:.0f}k ({d['min'] / 1e3:.0f}–{d['max'] / 1e3:.0f}k)"
            f" | {r['median']:.0f} | {w['median']:.0f}" if d and w and r else "—")


def distances(study: Study, seq: Sequence, lv: Level) -> dict[str, tuple[float, float]]:
    """Per quantity the level's distance to its knob's limit, in packing standard deviations
    (value, its standard deviation)."""
    sd = study.scatter
    out = {}
    for name in HEADLINE:
        if name not in sd or not sd[name] > 0:
            continue
        if name in SCALARS and name not in seq.limits:
            continue
        d, u = seq.distance(lv, name, study.split)
        out[name] = (d / sd[name], u / sd[name])
    return out


def summed_distance(study: Study, values: dict, name: str) -> tuple[float, float]:
    """A setting's summed distance to the limits of one quantity (the knobs' distances add:
    each was measured with the others held) and its standard deviation, in the quantity's
    unit; NaN where a knob's level at that setting has not been run or has no limit."""
    d, u2 = 0.0, 0.0
    for seq in study.sequences:
        lv = next((x for x in seq.levels if x.value == values.get(seq.knob.key)), None)
        if lv is None or (name in SCALARS and name not in seq.limits):
            return float("nan"), float("nan")
        dk, uk = seq.distance(lv, name, study.split)
        d, u2 = d + dk, u2 + uk ** 2
    return d, float(np.sqrt(u2))


def setting_error(study: Study, values: dict) -> dict[str, float]:
    """A setting's summed distance to the limits per quantity, in packing standard
    deviations; NaN where a knob's level has not been run or the packings give no σ."""
    sd = study.scatter
    return {n: (summed_distance(study, values, n)[0] / sd[n] if sd.get(n, 0) > 0
                else float("nan")) for n in HEADLINE}


def lines(study: Study) -> list[str]:
    sp, sd = study.spec, study.scatter
    out = [f"Study `{sp.path.name}`: scene `{sp.scene.name}` with {sp.set or {}}"
           + (f", its first {sp.steps} load steps" if sp.steps else "")
           + f"; {sp.members} members per level; held: "
           + ", ".join(f"`{k}` = {v:g}" if isinstance(v, float) else f"`{k}` = {v}"
                       for k, v in sp.held.items()) + ".", ""]
    npk = len(study.packings.get(study.spec.held_particles, []))
    out += [f"**Yardstick** — standard deviation over {npk} packings at the held setting "
            f"(member 0 of each; mean peak of the held point {study.peak:.1f} kPa):", "",
            "| quantity | packing σ |", "|---|---|"]
    for n in HEADLINE:
        lab, unit = {**SCALARS, **CURVES}[n]
        out.append(f"| {lab} | {_fmt(sd.get(n), 2)} {unit} |")
    out.append("")
    for seq in study.sequences:
        kn = seq.knob
        out += [f"### {kn.name} (`{kn.key}`)", "",
                "| level | runs | peak σ_a (kPa) | pre-peak mean (kPa) | post-peak mean (kPa) "
                "| ε_v last (%) | cut | DEM steps median (range) | rounds | wall s "
                "| distance to the limit (packing σ): peak / pre / post / σ_a curve / ε_v curve |",
                "|---|---|---|---|---|---|---|---|---|---|---|"]
        for lv in seq.levels:
            cells = []
            for n in ("peak", "pre_mean", "post_mean", "eps_v_last"):
                m, se, _ = lv.stat(n, study.split)
                cells.append(f"{m:.{2 if n == 'eps_v_last' else 1}f} ± "
                             f"{se:.{2 if n == 'eps_v_last' else 1}f}")
            d = distances(study, seq, lv)
            dist = " / ".join(_fmt(d.get(n, (None,))[0], 2)
                              for n in ("peak", "pre_mean", "post_mean", "sigma_a_pre", "eps_v"))
            runs = f"{len(lv.runs)}" + (f" ({lv.stopped} stopped)" if lv.stopped else "")
            out.append(f"| {lv.value:g} | {runs} | " + " | ".join(cells)
                       + f" | {'yes' if lv.cut else 'no'} | {level_cost(lv)} | {dist} |")
        out += ["", "| quantity | limit ± σ | order | kind |", "|---|---|---|---|"]
        for n, L in seq.limits.items():
            lab, unit = SCALARS[n]
            out.append(f"| {lab} | {L.value:.2f} ± {L.uncertainty:.2f} {unit} | "
                       f"{_fmt(L.order, 2) if L.order else '—'} | {L.kind}"
                       + (f" ({L.note})" if L.note else "") + " |")
        out.append("")
    if len(study.packings) > 1:
        out += _size_lines(study)
    if study.variants:
        out += _variant_lines(study)
    if study.scatter:
        out += ["### What accuracy costs", ""] + cheapest_lines(study)
    return out


def _size_lines(study: Study) -> list[str]:
    """The modelling choice beside the knobs: the held setting at each RVE size, over its
    packings (mean ± standard deviation), and each size's mean against the held size's in
    units of the difference's standard error (a size effect told apart from the packings)."""
    names = ("peak", "pre_mean", "post_mean", "eps_v_last")
    out = ["### RVE size (the held setting; a modelling choice, not a knob)", "",
           "| particles | packings | " + " | ".join(f"{SCALARS[n][0]} ({SCALARS[n][1]})"
                                                  for n in names)
           + " | difference to the held size (standard errors): peak / pre / post | "
           "DEM steps median |", "|---|---|" + "---|" * len(names) + "---|---|"]
    n0 = study.spec.held_particles
    base = {n: np.array([r.scalars(study.split)[n] for r in study.packings[n0]]) for n in names}
    for size in sorted(study.packings):
        runs = study.packings[size]
        vals = {n: np.array([r.scalars(study.split)[n] for r in runs]) for n in names}
        cells = [f"{v.mean():.{2 if n == 'eps_v_last' else 1}f} ± "
                 f"{(v.std(ddof=1) if len(v) > 1 else 0):.{2 if n == 'eps_v_last' else 1}f}"
                 for n, v in vals.items()]
        diff = []
        for n in ("peak", "pre_mean", "post_mean"):
            a, b = vals[n], base[n]
            se = np.sqrt((a.var(ddof=1) / len(a) if len(a) > 1 else 0)
                         + (b.var(ddof=1) / len(b) if len(b) > 1 else 0))
            diff.append("—" if size == n0 or not se else f"{(a.mean() - b.mean()) / se:+.1f}")
        dem = np.median([r.cost["dem_steps"] for r in runs])
        out.append(f"| {size} | {len(runs)} | " + " | ".join(cells) + f" | {' / '.join(diff)} "
                   f"| {dem / 1e3:.0f}k |")
    return out + [""]


def _variant_lines(study: Study) -> list[str]:
    """Each [variants] entry beside the held point: its quantities, cost and distance to the
    overall limit (every knob refined), in packing standard deviations."""
    sd = study.scatter
    names = ("peak", "pre_mean", "post_mean")
    out = ["### Variants of the held point", "",
           "| run | changes | runs | peak σ_a (kPa) | pre-peak mean | post-peak mean | cut "
           "| DEM steps median (range) | rounds | wall s | distance to the limit (packing σ): "
           "peak / pre / post |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for lv in [study.held] + study.variants:
        change = (", ".join(f"`{k}` = {v}" for k, v in study.spec.variants[lv.point.variant].items())
                  if lv.point.variant else "the held point")
        cells, dist = [], []
        for n in names:
            m, se, _ = lv.stat(n, study.split)
            cells.append(f"{m:.1f} ± {se:.1f}")
            v, _ = study.overall_limit(n)
            dist.append(_fmt(abs(m - v) / sd[n], 2) if sd.get(n) else "—")
        out.append(f"| {lv.point.variant or 'held'} | {change} | {len(lv.runs)} | "
                   + " | ".join(cells) + f" | {'yes' if lv.cut else 'no'} | {level_cost(lv)} | "
                   + " / ".join(dist) + " |")
    return out + [""]


def figures(study: Study, out) -> list[Path]:
    """The knob figures and the frontier figure (when there are points to draw)."""
    front = frontier_figure(study, out)
    return knob_figures(study, out) + ([front] if front else [])


def _pyplot(out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    Path(out).mkdir(parents=True, exist_ok=True)
    return plt


def knob_figures(study: Study, out) -> list[Path]:
    """Per knob the scalars against h (members, level means, the limit's band, the packing
    band): ``convergence_<study>_<knob>.png``."""
    plt = _pyplot(out)
    out = Path(out)
    made = []
    sd = study.scatter
    stem = study.spec.path.stem
    names = ("peak", "pre_mean", "post_mean", "eps_v_last")
    for seq in study.sequences:
        fig, axes = plt.subplots(1, len(names), figsize=(4.0 * len(names), 3.4))
        for ax, n in zip(axes, names):
            h = [lv.h for lv in seq.levels]
            for lv in seq.levels:
                _, _, v = lv.stat(n, study.split)
                ax.plot([lv.h] * len(v), v, "o", color="0.6", ms=3)
            m = [lv.stat(n, study.split)[0] for lv in seq.levels]
            se = [lv.stat(n, study.split)[1] for lv in seq.levels]
            ax.errorbar(h, m, yerr=se, fmt="s-", color="C0", capsize=3, label="level mean ± se")
            L = seq.limits.get(n)
            if L is not None:
                ax.axhspan(L.value - L.uncertainty, L.value + L.uncertainty, color="C1",
                           alpha=0.3, label=f"limit ({L.kind})")
                if n in sd:
                    ax.axhspan(L.value - sd[n], L.value + sd[n], color="C2", alpha=0.12,
                               label="± packing σ")
            ax.set_xscale("log")
            ax.set_xlabel(f"h ({seq.knob.key}{'' if seq.knob.h == 'value' else ' ⁻¹'})")
            ax.set_title(f"{SCALARS[n][0]} ({SCALARS[n][1]})", fontsize=9)
        axes[0].legend(fontsize=7)
        fig.suptitle(f"{stem}: {seq.knob.name}", fontsize=10)
        made.append(_save(fig, out / f"convergence_{stem}_{seq.knob.name}.png"))
    return made


def frontier_figure(study: Study, out) -> Path | None:
    """The error-cost plane of every level with its frontier and the packing scatter:
    ``convergence_<study>_frontier.png`` (None: no level to draw)."""
    pts = frontier_points(study)
    if not pts:
        return None
    plt = _pyplot(out)
    sd, stem = study.scatter, study.spec.path.stem
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for i, seq in enumerate(study.sequences):
        xs = [(c, e) for name, c, e, kn in pts if kn == seq.knob.name]
        if xs:
            ax.plot(*zip(*xs), "o-", color=f"C{i}", label=seq.knob.name)
    front = pareto([(c, e) for _, c, e, _ in pts])
    ax.step(*zip(*front), where="post", color="k", lw=1, label="frontier")
    if "peak" in sd:
        ax.axhline(100 * sd["peak"] / study.peak, color="C2", ls="--",
                   label="packing σ of the peak")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("DEM steps per run (median over members)")
    ax.set_ylabel("peak σ_a: distance to the limit (% of the peak)")
    ax.legend(fontsize=8)
    ax.set_title(f"{stem}: what accuracy costs", fontsize=10)
    return _save(fig, Path(out) / f"convergence_{stem}_frontier.png")


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


TARGETS = (10.0, 5.0, 2.0, 1.0)
"""Peak errors (% of the peak) the cheapest-setting table answers for."""


def _held_values(study: Study) -> dict:
    return {seq.knob.key: study.spec.held[seq.knob.key] for seq in study.sequences}


def settings(study: Study) -> list[dict]:
    """Every run setting (each knob's levels, the others held), once: its summed distance
    to the limits per quantity (packing σ), the peak's in % of the peak ± its standard
    deviation, and its level (the cost)."""
    rows, seen = [], set()
    for seq in study.sequences:
        for lv in seq.levels:
            if lv.point.name in seen:
                continue
            seen.add(lv.point.name)
            values = {**_held_values(study), seq.knob.key: lv.value}
            d, u = summed_distance(study, values, "peak")
            rows.append({"setting": values, "level": lv, "error": setting_error(study, values),
                         "peak_pct": 100 * d / study.peak, "peak_pct_u": 100 * u / study.peak})
    return rows


def cheapest_lines(study: Study) -> list[str]:
    """The cheapest run setting whose peak is within each target of the limit, and the
    settings converged enough (every quantity's summed distance ≤ 1 packing σ)."""
    rows = [r for r in settings(study) if r["level"].cost("dem_steps")]
    cost = lambda r: r["level"].cost("dem_steps")["median"]   # noqa: E731
    out = ["| peak within | cheapest setting | its peak error (% of the peak) | DEM steps "
           "(median) | wall s |", "|---|---|---|---|---|"]
    for t in TARGETS:
        ok = [r for r in rows if np.isfinite(r["peak_pct"]) and r["peak_pct"] <= t]
        if not ok:
            out.append(f"| {t:g} % | none run | | | |")
            continue
        r = min(ok, key=cost)
        out.append(f"| {t:g} % | {_setting_text(r['setting'])} | {r['peak_pct']:.2f} ± "
                   f"{r['peak_pct_u']:.2f} | {cost(r) / 1e3:.0f}k | "
                   f"{r['level'].cost('wall_seconds')['median']:.0f} |")
    out += ["", "Converged enough (every quantity's summed distance to the limits ≤ 1 "
            "packing σ):", ""]
    enough = [r for r in rows if all(np.isfinite(v) and v <= 1.0 for v in r["error"].values())]
    for r in sorted(enough, key=cost):
        worst = max(r["error"], key=r["error"].get)
        out.append(f"- {_setting_text(r['setting'])}: {cost(r) / 1e3:.0f}k DEM steps; worst "
                   f"{worst} at {r['error'][worst]:.2f} packing σ")
    if not enough:
        out.append("- none of the run settings")
    return out + [""]


def _setting_text(values: dict) -> str:
    return ", ".join(f"{k.split('.')[-1]} {v:g}" if isinstance(v, float) else
                     f"{k.split('.')[-1]} {v}" for k, v in values.items())


def frontier_points(study: Study) -> list[tuple[str, float, float, str]]:
    """(setting, DEM steps, peak error % of the peak, knob) of every level of every knob (the
    held point in each, so that each knob's line is whole): the error of a setting is its
    knobs' summed distance to their limits (the held knobs' included)."""
    pts = []
    for seq in study.sequences:
        for lv in seq.levels:
            err = summed_distance(study, {**_held_values(study), seq.knob.key: lv.value},
                                  "peak")[0]
            c = lv.cost("dem_steps")
            if c and np.isfinite(err):
                pts.append((lv.point.name, c["median"], max(100 * err / study.peak, 1e-3),
                            seq.knob.name))
    return pts


def pareto(points):
    """The lower-left frontier of (cost, error) points, by cost."""
    front, best = [], np.inf
    for c, e in sorted(points):
        if e < best:
            front.append((c, e))
            best = e
    return front


BLOCK = "<!-- convergence:{} -->", "<!-- /convergence:{} -->"
FRONTIER_BLOCK = "<!-- frontier:{} -->", "<!-- /frontier:{} -->"


def _replace_block(doc: Path, markers, stem: str, lines_: list[str]) -> None:
    start, end = (m.format(stem) for m in markers)
    block = "\n".join([start, *lines_, end])
    text = doc.read_text() if doc.exists() else ""
    if start in text and end in text:
        head, rest = text.split(start, 1)
        text = head + block + rest.split(end, 1)[1]
    else:
        text = text.rstrip("\n") + ("\n\n" if text else "") + block + "\n"
    doc.write_text(text)


def _figures_dir(doc: Path, figures_dir=None) -> Path:
    fdir = Path(figures_dir or doc.parent / "figures")
    fdir.mkdir(parents=True, exist_ok=True)
    return fdir


def _into(fdir: Path, made: Path) -> Path:
    """A figure already drawn, copied into ``fdir`` (drawn once, shown in two places)."""
    import shutil
    target = fdir / made.name
    if target.resolve() != made.resolve():
        shutil.copy2(made, target)
    return target


def write_frontier(study: Study, doc, figures_dir=None, made: Path | None = None) -> None:
    """The study's error-against-cost figure and cheapest-setting table into ``doc``'s block
    of this study (docs/accuracy_vs_time.md); ``made``: that figure if already drawn (by
    :func:`write_report`), copied instead of drawn again."""
    import os
    doc = Path(doc)
    fdir = _figures_dir(doc, figures_dir)
    fig = _into(fdir, made) if made and made.exists() else frontier_figure(study, fdir)
    sp = study.spec
    image = ([f"![{fig.stem}]({(Path(os.path.relpath(fdir, doc.parent)) / fig.name).as_posix()})",
              ""] if fig else [])
    _replace_block(doc, FRONTIER_BLOCK, sp.path.stem,
                   [f"`femxdem convergence {Path(os.path.relpath(sp.path)).as_posix()} --out "
                    f"runs/refine-{sp.path.stem} --frontier-doc {doc.as_posix()}`: every "
                    "level a setting; its error the summed distance of its knobs to their "
                    "limits.", "", *image, *cheapest_lines(study)])


def write_report(study: Study, out, doc=None, figures_dir=None) -> Path:
    """``out/convergence.md`` (tables, the figures beside it); with ``doc`` the same text
    also replaces that page's block of this study (between BLOCK's markers; appended when
    the page has none), its figures copied to ``figures_dir``."""
    import os
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    body = lines(study)
    figs = figures(study, out)
    md = out / "convergence.md"
    md.write_text("\n".join(body + [f"![{p.stem}]({p.name})" for p in figs]) + "\n")
    if doc:
        doc = Path(doc)
        fdir = _figures_dir(doc, figures_dir)
        prefix = Path(os.path.relpath(fdir, doc.parent))
        _replace_block(doc, BLOCK, study.spec.path.stem,
                       [*body, *(f"![{p.stem}]({prefix / _into(fdir, p).name})" for p in figs)])
    return md
