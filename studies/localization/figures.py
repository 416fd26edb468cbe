"""Contours on the three planes, as the paper's Figs. 8–11: ε_q, the void ratio and the mean
particle rotation about the plane's normal (eq. 16), on the x–z and y–z surface planes and the
vertical diagonal plane, from the Gauss points of each plane's slab (matplotlib tricontourf at
their deformed in-plane positions; the band's fitted trace dashed, its points ringed).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from coupled.figures import colorbar, figure, save
from .measure import (ARMS_LABEL, PLANE_LABEL, arms, element_edges, reference_gauss_xyz,
                      slab)

PANELS = (("eps_q", "ε_q (-)", "jet"), ("void_ratio", "void ratio e (-)", "viridis"),
          ("mean_rotation", "θ·n (rad)", "coolwarm"))


def _contour(ax, s, z, v, cmap, symmetric=False):
    import matplotlib.tri as mtri
    lo, hi = float(np.nanmin(v)), float(np.nanmax(v))
    if symmetric:
        m = max(abs(lo), abs(hi), 1e-12)
        lo, hi = -m, m
    if hi - lo < 1e-12 * max(1.0, abs(hi)):
        hi = lo + 1e-12 * max(1.0, abs(lo)) + 1e-15
    levels = np.linspace(lo, hi, 15)
    try:
        tri = mtri.Triangulation(s, z)
        return ax.tricontourf(tri, v, levels=levels, cmap=cmap, extend="neither")
    except (ValueError, RuntimeError):   # too few or collinear points: the points alone
        return ax.scatter(s, z, c=v, cmap=cmap, vmin=lo, vmax=hi, s=40)


def plane_figure(run, name: str, measured: dict | None, out: Path) -> Path | None:
    """One PNG of the three fields on plane ``name`` at the last output step (None when the
    slab has fewer than 3 points)."""
    xyz, xyz0 = run.gauss_xyz(), reference_gauss_xyz(run)
    nodes = run.spec.nodes
    sl = slab(name, xyz0, xyz, nodes.min(0), nodes.max(0), element_edges(run))
    if len(sl["ids"]) < 3:
        return None
    s, z = 1e3 * sl["s"], 1e3 * sl["z"]
    fields = {}
    for key, _, _ in PANELS:
        f = run.field(key)
        if f is None:
            continue
        f = np.asarray(f, float)
        fields[key] = f[sl["ids"]] @ sl["normal"] if key == "mean_rotation" else f[sl["ids"]]
    if not fields:
        return None
    fig, axes = figure(len(fields), width=3.4, height=5.2)
    for ax, (key, label, cmap) in zip(axes, [p for p in PANELS if p[0] in fields]):
        m = _contour(ax, s, z, fields[key], cmap, symmetric=key == "mean_rotation")
        ax.plot(s, z, ".", color="k", ms=2)
        if key == "eps_q" and measured is not None:
            band = np.isin(sl["ids"], measured.get("selected_ids", []))
            ax.scatter(s[band], z[band], s=45, facecolors="none", edgecolors="k", lw=0.8)
            _trace(ax, measured, s, z)
        ax.set_aspect("equal")
        ax.set_xlabel({"xz": "x (mm)", "yz": "y (mm)"}.get(name, "s along the diagonal (mm)"))
        ax.set_ylabel("z (mm)")
        title = label.split(" (")[0]
        if key == "mean_rotation":
            n = sl["normal"]
            title = "mean particle rotation about n"
            label = f"θ·n (rad), n = ({n[0]:.2f}, {n[1]:.2f}, {n[2]:.2f})"
        ax.set_title(title, fontsize=9)
        colorbar(fig, m, ax, label)
    what = ""
    kind, two = arms((measured or {}).get("conjugate") or {})
    if kind is not None:
        p1, p2 = two
        what = (f"; {ARMS_LABEL[kind]} {p1['angle']:.0f}° and {p2['angle']:.0f}° to the minor "
                f"stress direction, widths (FWHM) {p1['fwhm_el']:.1f} and {p2['fwhm_el']:.1f} h")
    elif measured is not None and np.isfinite(measured.get("angle", np.nan)):
        what = (f"; band {measured['angle']:.0f}° to the minor stress direction, width (FWHM) "
                f"{measured['fwhm_el']:.1f} h" + (" (diffuse)" if measured["diffuse"] else ""))
    fig.suptitle(f"{run.label}: {PLANE_LABEL[name]}\nstep {int(run.out_steps[-1])}, ε_a = "
                 f"{100 * run.output_strain()[-1]:.2f} %{what}", fontsize=9)
    save(fig, out)
    return Path(out)


def _trace(ax, m: dict, s, z):
    """The fitted band trace through its centre along the line; of a conjugate pair (an X,
    whose one-line fit is no band's) both bands' traces."""
    _, two = arms(m.get("conjugate") or {})
    if two:
        lines = [(p["normal"], p["centre"]) for p in two]
    elif np.isfinite(m.get("dip", np.nan)):
        lines = [(m["normal_sz"], m["centre_sz"])]
    else:
        return
    span = max(np.ptp(s), np.ptp(z))
    for (ns, nz), centre in lines:
        cs, cz = (1e3 * v for v in centre)
        line = np.array([cs, cz]) + np.outer(np.linspace(-span, span, 2), np.array([nz, -ns]))
        ax.plot(line[:, 0], line[:, 1], "k--", lw=1.2)
    ax.set_xlim(s.min() - 1, s.max() + 1)
    ax.set_ylim(z.min() - 1, z.max() + 1)


def plane_figures(run, measured: dict, folder: Path, prefix: str = "") -> list[Path]:
    """The contour figure of each plane into ``folder`` (``{prefix}localization_{plane}.png``)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    made = []
    for name in measured["planes"]:
        p = plane_figure(run, name, measured["planes"][name],
                         folder / f"{prefix}localization_{name}.png")
        if p is not None:
            made.append(p)
    return made


def history_figure(label: str, history: list[dict], theory: dict | None, out: Path) -> Path | None:
    """The band at every output step: its angle (each arm of an X) against the theories, its
    width (FWHM, element sizes) and ε_q in and out of it, against ε_a."""
    if len(history) < 2:
        return None
    ea = np.array([100 * abs(r["axial_strain"]) for r in history])
    fig, (a1, a2, a3) = figure(3, width=3.6, height=3.4)
    # a diffuse field has no band: its fitted plane is drawn as nothing
    one = np.array([np.nan if r["conjugate"] or r["diffuse"] else r["angle"] for r in history])
    a1.plot(ea, one, "ko-", ms=3, label="one band")
    for i, style in enumerate(("s-", "^-")):
        arm = np.array([r["conjugate"][i]["angle"] if r["conjugate"] else np.nan
                        for r in history])
        a1.plot(ea, arm, style, ms=3, label=f"conjugate arm {i + 1}")
    if theory:
        from .theory import THEORIES
        for (key, name), ls in zip(THEORIES, (":", "--", "-.")):
            a1.axhline(theory[key], color="grey", ls=ls, lw=1, label=name.split(" ")[0])
    a1.set_xlabel("ε_a (%)")
    a1.set_ylabel("θ to the minor stress direction (°)")
    a1.legend(fontsize=6)
    a2.plot(ea, [np.nan if r["conjugate"] or r["diffuse"] else r["fwhm_el"] for r in history],
             "ko-", ms=3, label="one band")
    for i, style in enumerate(("s-", "^-")):
        a2.plot(ea, [r["conjugate"][i]["fwhm_el"] if r["conjugate"] else np.nan
                     for r in history], style, ms=3, label=f"arm {i + 1}")
    a2.set_ylim(bottom=0)
    a2.set_xlabel("ε_a (%)")
    a2.set_ylabel("band width, FWHM (element sizes h)")
    a2.legend(fontsize=6)
    a3.plot(ea, [r["eps_q_in"] for r in history], "ro-", ms=3, label="in the band")
    a3.plot(ea, [r["eps_q_out"] for r in history], "bo-", ms=3, label="outside")
    a3.set_xlabel("ε_a (%)")
    a3.set_ylabel("mean ε_q (-)")
    a3.legend(fontsize=6)
    fig.suptitle(f"{label}: the band at every output step", fontsize=9)
    save(fig, out)
    return Path(out)
