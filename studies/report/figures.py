"""The report's matplotlib figures: σ_a–ε_a per loading (Figs. 6–7), the band fit (Fig. 12),
two Gauss points' histories (Fig. 13) and their RVEs' force chains and fabric (Fig. 14).

Each function draws one PNG from numbers the analysis computed; none reads files.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from coupled.figures import colorbar, figure, pyplot, save

from .runs import RunData

COLORS = {"cube": "C0", "cylinder": "C2"}


def stress_strain_figure(path: str, runs: list[RunData], refs: list[dict], out: Path):
    """σ_a (nominal, kPa) against ε_a (%) of every ``path`` run, the pure-RVE references
    (``refs``, :mod:`studies.report.rve_reference`) as open circles (Figs. 6–7)."""
    fig, (ax,) = figure(1, width=6.0, height=4.5)
    for k, run in enumerate(runs):
        ea, sa = run.res["axial_strain"], run.res["axial_stress"]
        color = COLORS.get(run.shape, f"C{k}") if not run.weak else ("C3" if run.shape == "cube" else "C1")
        ax.plot(100 * ea, sa / 1e3, "--" if run.weak else "-", color=color, lw=1.6,
                label=f"{run.label} ({run.shape}{', weak elements' if run.weak else ''})")
    for ref in refs:
        ea, sa = ref["axial_strain"], ref["axial_stress"]
        step = max(1, len(ea) // 50)
        ax.plot(100 * ea[::step], sa[::step] / 1e3, "o", mfc="none", color="k", ms=4,
                label=f"pure RVE ({ref['particles']} particles, e0={ref['void_ratio']:.3f})")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("axial strain ε_a (%)" + ("  (extension < 0)" if path == "cte" else ""))
    ax.set_ylabel("nominal axial stress σ_a (kPa, compression +)")
    ax.set_title(f"{path.upper()}: nominal axial stress", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    save(fig, out)


def points_figure(run: RunData, pts: dict, hist: dict, out: Path):
    """ε_v, the q–p path (eq. 7) and F_a (eq. 15) of the two tracked points (Fig. 13)."""
    fig, axes = figure(3, width=4.6, height=4.0)
    style = {"inside": ("C3", "o"), "outside": ("C0", "s")}
    for which in ("inside", "outside"):
        h, (color, m) = hist[which], style[which]
        x = pts["xyz"][pts[which]]
        lab = f"{which}: gp {pts[which]} at ({x[0]:.3f}, {x[1]:.3f}, {x[2]:.3f}) m"
        ea = 100 * h["axial_strain"]
        if "eps_v" in h:
            axes[0].plot(ea, 100 * h["eps_v"], "-" + m, color=color, ms=3, label=lab)
        if "q" in h:
            axes[1].plot(h["p"] / 1e3, h["q"] / 1e3, "-" + m, color=color, ms=3, label=lab)
            axes[1].plot(h["p"][-1] / 1e3, h["q"][-1] / 1e3, m, color=color, ms=9, mfc="none")
            axes[1].annotate(f"end ({100 * h['axial_strain'][-1]:.1f} %)",
                             (h["p"][-1] / 1e3, h["q"][-1] / 1e3), fontsize=7, color=color,
                             xytext=(6, -10), textcoords="offset points")
        if "F_a" in h:
            axes[2].plot(ea, h["F_a"], "-" + m, color=color, ms=3, label=lab)
    labels = [("axial strain ε_a (%)", "volumetric strain ε_v (%, compression +)", "eps_v"),
              ("mean stress p (kPa)", "deviatoric stress q (kPa)", "q"),
              ("axial strain ε_a (%)", "fabric anisotropy F_a (-)", "F_a")]
    for ax, (xl, yl, key), title in zip(axes, labels, ("(a) dilatancy", "(b) loading path q–p",
                                                       "(c) fabric anisotropy")):
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        if key not in hist["inside"]:
            ax.text(0.5, 0.5, f"not stored\n(outputs.fields lacks {key})", ha="center",
                    va="center", transform=ax.transAxes)
        else:
            ax.legend(fontsize=6)
    axes[0].axhline(0, color="k", lw=0.5)
    fig.suptitle(f"{run.label}: two Gauss points at the output steps", fontsize=10)
    save(fig, out)


def _cell_edges(h):
    """The 12 edges of the periodic cell of matrix h (columns: the cell vectors)."""
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float) @ h.T
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8)
             if bin(a ^ b).count("1") == 1]
    return [(corners[a], corners[b]) for a, b in edges]


def _E(a, n):
    """Eq. 15: the density of contact normals E(n) = (1 + a_ij n_i n_j) / 4π."""
    return (1.0 + np.einsum("ij,...i,...j->...", a, n, n)) / (4 * np.pi)


def microstructure_figure(run: RunData, snaps: dict, pts: dict, step: int, out: Path):
    """Per point: strong force chains, the eq. 15 surface and an x–z rose (Fig. 14)."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection
    plt = pyplot()
    rows = [w for w in ("inside", "outside") if w in snaps]
    fig = plt.figure(figsize=(14, 4.6 * len(rows)))
    for r, which in enumerate(rows):
        s = snaps[which]
        # (a) force chains: contacts with |f_n| above the mean, width ∝ |f_n|
        ax = fig.add_subplot(len(rows), 3, 3 * r + 1, projection="3d")
        strong = s["fn"] > s["fn"].mean()
        p1 = s["pos"][s["ids"][strong, 0]]
        p2 = p1 - s["branch"][strong]
        fn = s["fn"][strong]
        lc = Line3DCollection(np.stack([p1, p2], axis=1) * 1e3, linewidths=4.0 * fn / fn.max(),
                              colors=plt.cm.inferno_r(0.25 + 0.75 * fn / fn.max()))
        ax.add_collection3d(lc)
        for a_, b_ in _cell_edges(s["cell"]):
            ax.plot(*np.c_[a_, b_] * 1e3, color="0.5", lw=0.8)
        pts3 = np.r_[p1, p2, np.array(_cell_edges(s["cell"])).reshape(-1, 3)] * 1e3
        lo, hi = pts3.min(0), pts3.max(0)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(tuple(hi - lo))
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        x = pts["xyz"][pts[which]]
        ax.set_title(f"{which}: gp {pts[which]} at ({x[0]:.3f}, {x[1]:.3f}, {x[2]:.3f}) m\n"
                     f"force chains |f_n| > mean ({strong.sum()} of {s['n_contacts']} contacts, "
                     f"max {fn.max():.0f} N;\nwidth and colour ∝ |f_n|; grey: periodic cell)",
                     fontsize=8)
        # (b) eq. 15 surface E(n) = (1 + a_ij n_i n_j)/4π
        ax = fig.add_subplot(len(rows), 3, 3 * r + 2, projection="3d")
        u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 61), np.linspace(0, np.pi, 31))
        n = np.stack([np.sin(v) * np.cos(u), np.sin(v) * np.sin(u), np.cos(v)], axis=-1)
        E = _E(s["a"], n)
        xyz = n * E[..., None]
        ax.plot_surface(*np.moveaxis(xyz, -1, 0), facecolors=plt.cm.viridis(
            (E - E.min()) / max(np.ptp(E), 1e-12)), linewidth=0, antialiased=True, shade=False)
        m = float(np.abs(xyz).max())
        ax.set_xlim(-m, m)
        ax.set_ylim(-m, m)
        ax.set_zlim(-m, m)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
        ax.set_title(f"contact normals, eq. 15: E(n) = (1 + a_ij n_i n_j)/4π\n"
                     f"F_a = {s['F_a']:.3f} (radius = E, 1/sr)", fontsize=8)
        # (c) rose of the normals projected on the x–z plane, with the eq. 15 section
        ax = fig.add_subplot(len(rows), 3, 3 * r + 3, projection="polar")
        nn = np.r_[s["normal"], -s["normal"]]
        ang = np.arctan2(nn[:, 2], nn[:, 0])
        bins = np.linspace(-np.pi, np.pi, 37)
        cnt, _ = np.histogram(ang, bins=bins)
        dens = cnt / cnt.sum() / np.diff(bins)
        ax.bar(0.5 * (bins[1:] + bins[:-1]), dens, width=np.diff(bins), color="C0", alpha=0.6,
               edgecolor="C0", label="normals (x–z projection)")
        t = np.linspace(-np.pi, np.pi, 181)
        sec = _E(s["a"], np.stack([np.cos(t), np.zeros_like(t), np.sin(t)], axis=-1))
        ax.plot(t, sec * dens.mean() / sec.mean(), "k-", lw=1.2, label="eq. 15 on y = 0 (scaled)")
        ax.set_xticks(np.radians([0, 90, 180, 270]))
        ax.set_xticklabels(["+x", "+z", "−x", "−z"])
        ax.set_yticklabels([])
        ax.set_title("rose of contact normals on the x–z plane\n(angle from +x towards +z)",
                     fontsize=8)
        ax.legend(fontsize=6, loc="lower left", bbox_to_anchor=(-0.15, -0.15))
    fig.suptitle(f"{run.label}: RVE states at step {step}", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def band_title(band: dict) -> str:
    """What the band fit found, for a title: "no band" when no plane was fitted (NaN
    angles) or the field is diffuse."""
    if not np.isfinite(band["dip"]):
        return "no band (too few points for a plane)"
    fit = f"dip {band['dip']:.0f}°, {band['angle_to_minor']:.0f}° to the minor stress direction"
    return f"diffuse, no band (plane fit: {fit})" if band["diffuse"] else f"band fit: {fit}"


def band_figure(run: RunData, xyz: np.ndarray, e: np.ndarray, band: dict, out: Path):
    """ε_q at the Gauss points of the last output step, x–z and y–z views, band points
    ringed, fitted plane traced (the band of Fig. 12)."""
    fig, axes = figure(2, width=4.2, height=5.0)
    sel = e > band["threshold"]
    c, n = band["centre"], band["normal"]
    planar = np.isfinite(band["dip"])
    for ax, (i, name) in zip(axes, ((0, "x"), (1, "y"))):
        sc = ax.scatter(xyz[:, i] * 1e3, xyz[:, 2] * 1e3, c=e, cmap="jet", s=18)
        ax.scatter(xyz[sel, i] * 1e3, xyz[sel, 2] * 1e3, s=60, facecolors="none",
                   edgecolors="k", lw=0.8, label=f"ε_q > {band['threshold']:.3g} (top 20 %)")
        # trace of the plane n·(x − c) = 0 in this view (through the centre)
        t = np.array([n[2], -n[i]])
        if planar and np.linalg.norm(t) > 1e-9:
            t /= np.linalg.norm(t)
            span = np.ptp(xyz[:, [i, 2]], axis=0).max()
            line = np.array([[c[i], c[2]]]) + np.outer(np.linspace(-span, span, 2), t)
            ax.plot(line[:, 0] * 1e3, line[:, 1] * 1e3, "k--", lw=1, label="fitted band plane")
        ax.set_xlim(xyz[:, i].min() * 1e3 - 2, xyz[:, i].max() * 1e3 + 2)
        ax.set_ylim(xyz[:, 2].min() * 1e3 - 2, xyz[:, 2].max() * 1e3 + 2)
        ax.set_aspect("equal")
        ax.set_xlabel(f"{name} (mm)")
        ax.set_ylabel("z (mm)")
        ax.set_title(f"Gauss points projected along {'yx'[i]}", fontsize=9)
        ax.legend(fontsize=6, loc="lower right")
    colorbar(fig, sc, axes[1], "ε_q (-)")
    fig.suptitle(f"{run.label}: ε_q at step {int(run.out_steps[-1])}, ε_a = "
                 f"{100 * run.output_strain()[-1]:.2f} %; {band_title(band)}", fontsize=9)
    save(fig, out)
