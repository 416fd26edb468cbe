"""Run figures: the nominal stress–strain curve and contours rendered off-screen (Figs. 6–11).

Contours use the last field snapshot averaged to the nodes (element means around each
vertex: the L2 projection overshoots, e.g. to ε_q < 0): ε_q (eq. 8) on the outer faces and
on the vertical diagonal slices (cube) or horizontal slices (cylinder); the mean particle
rotation θ_x on the y–z mid-plane and θ_y on the x–z mid-plane (eq. 16), as the paper draws
them. VTK renders the meshes only; titles and the colour bar are matplotlib's (VTK's fonts
have no Greek letters, and its scalar-bar title overlaps the tick labels). The studies draw
with the same helpers (:func:`figure`, :func:`save`, :func:`colorbar`): one tick rule for all.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")


def _mpl():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def pyplot():
    """matplotlib's pyplot, off-screen (the Agg backend)."""
    return _mpl()


def figure(ncols: int = 1, width: float = 5.0, height: float = 4.0):
    """A figure with one row of ``ncols`` axes, each ``width`` × ``height`` inches: (fig, axes)."""
    fig, axes = _mpl().subplots(1, ncols, figsize=(width * ncols, height), squeeze=False)
    return fig, axes[0]


def save(fig, path) -> None:
    """``fig`` laid out tight and saved (:func:`save_figure`, 120 dpi)."""
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def save_figure(fig, path, dpi: int = 120) -> None:
    """``fig`` as a PNG at ``path`` (named in any OSError, e.g. a full disk), then closed."""
    from data_schema import writing
    with writing(path):
        fig.savefig(path, dpi=dpi)
    _mpl().close(fig)


def colour_ticks(lo: float, hi: float, n: int = 5) -> tuple[np.ndarray, list[str]]:
    """About ``n`` round ticks in [lo, hi] and labels that tell them apart.

    Each label has the fewest significant digits that give its tick to 1 % of the tick
    spacing: a field spanning 0.01255–0.01264 reads 0.01256, 0.01258, …, not 0.0126 five
    times. A constant field gets one tick."""
    from matplotlib.ticker import MaxNLocator
    lo, hi = float(lo), float(hi)
    if not hi - lo > 1e-9 * max(abs(lo), abs(hi), 1e-300):
        v = 0.5 * (lo + hi)
        return np.array([v]), [f"{v:.4g}"]
    tol = 1e-9 * (hi - lo)
    for nbins in range(max(n - 1, 1), 3 * n):
        # round ticks fall inside [lo, hi] or not: more bins until n − 1 of them do
        t = MaxNLocator(nbins=nbins, steps=[1, 2, 2.5, 5, 10]).tick_values(lo, hi)
        t = t[(t >= lo - tol) & (t <= hi + tol)]
        if len(t) >= n - 1:
            break
    if len(t) < 2:
        t = np.array([lo, hi])
    step = float(np.min(np.diff(t)))
    t = np.where(np.abs(t) < 1e-6 * step, 0.0, t)   # 1e-18 from rounding is 0
    for digits in range(1, 17):
        labels = [f"{v:.{digits}g}" for v in t]
        if all(abs(float(s) - v) <= 0.01 * step for s, v in zip(labels, t)):
            break
    return t, labels


def colorbar(fig, mappable, ax, label: str, n: int = 5, **kw):
    """A colour bar with :func:`colour_ticks`, its label beside the ticks (not over them)."""
    lo, hi = mappable.get_clim()
    ticks, labels = colour_ticks(lo, hi, n)
    cb = fig.colorbar(mappable, ax=ax, ticks=ticks, **kw)
    cb.set_ticklabels(labels)
    cb.set_label(label)
    return cb


def stress_strain_figure(ds, path: Path, title: str = ""):
    """σ_a (nominal) and ε_v of the specimen against ε_a, compression positive."""
    plt = _mpl()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    ea = 100 * np.asarray(ds.axial_strain)
    a1.plot(ea, np.asarray(ds.axial_stress) / 1e3, "-", lw=1.5, label="FEM×DEM (nominal)")
    a2.plot(ea, 100 * np.asarray(ds.volumetric_strain), "-", lw=1.5, label="FEM×DEM specimen")
    a1.set_xlabel("axial strain ε_a (%)")
    a1.set_ylabel("nominal axial stress σ_a (kPa, compression +)")
    a2.set_xlabel("axial strain ε_a (%)")
    a2.set_ylabel("volumetric strain ε_v (%, compression +)")
    a2.axhline(0, color="k", lw=0.5)
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    a1.set_title(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def _grid(spec, x, point_data):
    import pyvista as pv
    from .fem.output import to_meshio
    return pv.from_meshio(to_meshio(spec, x, point_data))


def colour_limits(nodal: np.ndarray, symmetric: bool = False) -> tuple[float, float]:
    """The colour range of a nodal field: its min–max, or ±max|v| (``symmetric``)."""
    lim = float(np.nanmax(np.abs(nodal)))
    clim = (-lim, lim) if symmetric and lim > 0 else (float(np.nanmin(nodal)), float(np.nanmax(nodal)))
    if clim[0] == clim[1]:
        clim = (clim[0] - 1e-12, clim[1] + 1e-12)
    return clim


def _render_views(spec, x, nodal, name, views, cmap, clim) -> list[np.ndarray]:
    """One off-screen VTK image (H, W, 3) per view: outer faces or a slice, no text."""
    import pyvista as pv
    grid = _grid(spec, x, {name: nodal})
    w = 360
    pl = pv.Plotter(off_screen=True, shape=(1, len(views)), window_size=(w * len(views), 520),
                    border=False)
    pl.set_background("white")
    centre = np.asarray(grid.center)
    for k, (_, view) in enumerate(views):
        pl.subplot(0, k)
        if view.get("slice") is None:
            # quadratic faces subdivided: a cylinder looks round, not octagonal
            mesh = grid.extract_surface(nonlinear_subdivision=3, algorithm="dataset_surface")
        else:
            normal, origin = view["slice"]
            mesh = grid.slice(normal=normal, origin=centre if origin is None else origin)
        pl.add_mesh(mesh, scalars=name, cmap=cmap, clim=clim, show_edges=False,
                    show_scalar_bar=False)
        pl.add_mesh(grid.extract_feature_edges(), color="black", line_width=1)
        # look along the slice normal (a slice seen edge-on shows nothing)
        pl.view_vector(view.get("look", (1, 1, 0.8)), viewup=(0, 0, 1))
        pl.reset_camera()
    img = pl.screenshot(return_img=True)
    pl.close()
    return [img[:, k * w:(k + 1) * w] for k in range(len(views))]


def contour_figure(spec, x, nodal: np.ndarray, name: str, label: str, path: Path,
                   views: list[tuple[str, dict]], cmap="viridis", symmetric=False, title=""):
    """One row of off-screen renderings of a nodal scalar (outer faces and slices), one
    colour bar ``label``, the figure titled ``title`` (say which field, step and ε_a)."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    plt = _mpl()
    clim = colour_limits(nodal, symmetric)
    images = _render_views(spec, x, nodal, name, views, cmap, clim)
    fig, axes = plt.subplots(1, len(views), figsize=(3.6 * len(views) + 1.4, 5.8),
                             squeeze=False, layout="constrained")
    for ax, img, (view_title, _) in zip(axes[0], images, views):
        ax.imshow(img)
        ax.set_axis_off()
        ax.set_title(view_title, fontsize=9)
    colorbar(fig, ScalarMappable(Normalize(*clim), cmap), list(axes[0]), label, shrink=0.7)
    if title:
        fig.suptitle(title, fontsize=10)
    save_figure(fig, path, dpi=100)


def _strain_at(ds, step: int) -> float:
    """ε_a at the end of committed step ``step`` (its last, whole-step row)."""
    return float(ds.axial_strain.values[np.flatnonzero(ds.step.values == step)[-1]])


def run_figures(out: Path) -> list[Path]:
    """figures/stress_strain.png and, from the last field output, ε_q and rotation contours
    of the run in ``out`` (read back from results.nc and scene.toml)."""
    import xarray as xr
    from .fem import project_to_nodes
    from .run import build_specimen
    from .scene import load_scene
    out = Path(out)
    spec = build_specimen(load_scene(out / "scene.toml"))
    with xr.open_dataset(out / "results.nc", engine="h5netcdf") as ds:
        ds = ds.load()
    snapshots = []
    if "output_step" in ds.dims:
        k = ds.sizes["output_step"] - 1
        fields = {n[len("field_"):]: ds[n].values[k] for n in ds.data_vars if n.startswith("field_")}
        snapshots = [(int(ds.output_step_number[k]), fields, ds.node_xyz.values[k], None)]
    folder = out / "figures"
    folder.mkdir(exist_ok=True)
    made = []
    p = folder / "stress_strain.png"
    stress_strain_figure(ds, p, title=f"{spec.kind}, {spec.n_elements} elements")
    made.append(p)
    if not snapshots:
        return made
    step, fields, x, _ = snapshots[-1]
    when = f"step {step}, ε_a = {100 * _strain_at(ds, step):.2f} %"
    lo, hi = x.min(axis=0), x.max(axis=0)
    c = 0.5 * (lo + hi)
    if spec.kind == "cube":
        face_views = [("outer faces", {"look": (1, -1, 0.8)}),
                      ("diagonal slice x = y", {"slice": ((1, -1, 0), c), "look": (1, -1, 0.4)}),
                      ("diagonal slice x = −y", {"slice": ((1, 1, 0), c), "look": (1, 1, 0.4)})]
    else:
        quarter = (c[0], c[1], lo[2] + 0.25 * (hi - lo)[2])
        face_views = [("outer faces", {"look": (1, -1, 0.8)}),
                      ("slice z = h/4", {"slice": ((0, 0, 1), quarter), "look": (1, -1, 1.5)}),
                      ("slice z = h/2", {"slice": ((0, 0, 1), c), "look": (1, -1, 1.5)}),
                      ("vertical mid-plane y = 0", {"slice": ((0, 1, 0), c), "look": (0, -1, 0.1)})]
    if "eps_q" in fields:
        p = folder / f"eps_q_step{step:05d}.png"
        nodal = project_to_nodes(spec, fields["eps_q"], x, method="mean")
        contour_figure(spec, x, nodal, "eps_q", "ε_q (-)", p, face_views, cmap="jet",
                       title=f"deviatoric strain ε_q (eq. 8) at {when}")
        made.append(p)
    if "mean_rotation" in fields:
        rot = fields["mean_rotation"]
        # seen from +x (+y) towards -x (-y), as Fig. 11
        views = [("on the y–z mid-plane, seen from +x", {"slice": ((1, 0, 0), c), "look": (1, 0, 0)}),
                 ("on the x–z mid-plane, seen from +y", {"slice": ((0, 1, 0), c), "look": (0, 1, 0)})]
        for comp, (where, view) in zip((0, 1), views):
            axis = "xy"[comp]
            nodal = project_to_nodes(spec, rot[:, comp], x, method="mean")
            p = folder / f"rotation_{axis}_step{step:05d}.png"
            contour_figure(spec, x, nodal, f"theta_{axis}", f"θ_{axis} (rad)", p,
                           [(f"θ_{axis} {where}", view)], cmap="coolwarm", symmetric=True,
                           title=f"mean particle rotation θ_{axis} (eq. 16)\nat {when}")
            made.append(p)
    return made


if __name__ == "__main__":
    import sys
    for f in run_figures(Path(sys.argv[1])):
        print(f)
