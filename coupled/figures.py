"""Run figures: the nominal stress–strain curve and contours rendered off-screen (Figs. 6–11).

Contours use the last field snapshot averaged to the nodes (element means around each
vertex: the L2 projection overshoots, e.g. to ε_q < 0): ε_q on the outer faces and on the vertical diagonal slices (cube) or
horizontal slices (cylinder); the mean particle rotation θ_x on the y–z mid-plane and θ_y
on the x–z mid-plane (eq. 16), as the paper draws them.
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
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _grid(spec, x, point_data):
    import pyvista as pv
    from .fem.output import to_meshio
    return pv.from_meshio(to_meshio(spec, x, point_data))


def contour_figure(spec, x, nodal: np.ndarray, name: str, label: str, path: Path,
                   views: list[tuple[str, dict]], cmap="viridis", symmetric=False):
    """One row of off-screen renderings of a nodal scalar: outer faces and slices."""
    import pyvista as pv
    grid = _grid(spec, x, {name: nodal})
    lim = float(np.nanmax(np.abs(nodal))) if symmetric else None
    clim = (-lim, lim) if symmetric and lim > 0 else (float(np.nanmin(nodal)), float(np.nanmax(nodal)))
    if clim[0] == clim[1]:
        clim = (clim[0] - 1e-12, clim[1] + 1e-12)
    pl = pv.Plotter(off_screen=True, shape=(1, len(views)), window_size=(360 * len(views), 520),
                    border=False)
    centre = np.asarray(grid.center)
    for k, (title, view) in enumerate(views):
        pl.subplot(0, k)
        if view.get("slice") is None:
            # quadratic faces subdivided: a cylinder looks round, not octagonal
            mesh = grid.extract_surface(nonlinear_subdivision=3, algorithm="dataset_surface")
        else:
            normal, origin = view["slice"]
            mesh = grid.slice(normal=normal, origin=centre if origin is None else origin)
        pl.add_mesh(mesh, scalars=name, cmap=cmap, clim=clim, show_edges=False,
                    scalar_bar_args={"title": label, "n_labels": 4, "fmt": "%.3g",
                                     "title_font_size": 14, "label_font_size": 12})
        pl.add_mesh(grid.extract_feature_edges(), color="black", line_width=1)
        pl.add_text(title, font_size=10)
        # look along the slice normal (a slice seen edge-on shows nothing)
        pl.view_vector(view.get("look", (1, 1, 0.8)), viewup=(0, 0, 1))
        pl.reset_camera()
    pl.screenshot(str(path))
    pl.close()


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
    lo, hi = x.min(axis=0), x.max(axis=0)
    c = 0.5 * (lo + hi)
    if spec.kind == "cube":
        face_views = [("outer faces", {"look": (1, -1, 0.8)}),
                      ("diagonal slice x = y", {"slice": ((1, -1, 0), c), "look": (1, -1, 0.4)}),
                      ("diagonal slice x = -y", {"slice": ((1, 1, 0), c), "look": (1, 1, 0.4)})]
    else:
        quarter = (c[0], c[1], lo[2] + 0.25 * (hi - lo)[2])
        face_views = [("outer faces", {"look": (1, -1, 0.8)}),
                      ("slice z = h/4", {"slice": ((0, 0, 1), quarter), "look": (1, -1, 1.5)}),
                      ("slice z = h/2", {"slice": ((0, 0, 1), c), "look": (1, -1, 1.5)}),
                      ("vertical mid-plane y = 0", {"slice": ((0, 1, 0), c), "look": (0, -1, 0.1)})]
    if "eps_q" in fields:
        p = folder / f"eps_q_step{step:05d}.png"
        nodal = project_to_nodes(spec, fields["eps_q"], x, method="mean")
        contour_figure(spec, x, nodal, "eps_q", "eps_q (-)", p, face_views, cmap="jet")
        made.append(p)
    if "mean_rotation" in fields:
        rot = fields["mean_rotation"]
        # seen from +x (+y) towards -x (-y), as Fig. 11
        views = [("theta_x on the y-z mid-plane, seen from +x", {"slice": ((1, 0, 0), c), "look": (1, 0, 0)}),
                 ("theta_y on the x-z mid-plane, seen from +y", {"slice": ((0, 1, 0), c), "look": (0, 1, 0)})]
        for comp, (title, view) in zip((0, 1), views):
            nodal = project_to_nodes(spec, rot[:, comp], x, method="mean")
            p = folder / f"rotation_{'xy'[comp]}_step{step:05d}.png"
            contour_figure(spec, x, nodal, f"theta_{'xy'[comp]}", f"theta_{'xy'[comp]} (rad)", p,
                           [(title, view)], cmap="coolwarm", symmetric=True)
            made.append(p)
    return made


if __name__ == "__main__":
    import sys
    for f in run_figures(Path(sys.argv[1])):
        print(f)
