"""What a coupled run leaves in its folder: results.nc, vtk/step_*.vtu + vtk/steps.pvd,
figures/*.png.

``results.nc`` is the schema kind ``coupled_run_results`` (docs/data_schema.md: every
variable, its dims, CF ``units`` and ``long_name``), compression positive like the paper:

* per committed (sub)step, dim ``step_index`` with coordinates ``step`` and
  ``axial_strain``: ``axial_stress`` (nominal: top force / initial top area, Pa),
  ``axial_stress_current`` (top force / current area), ``volumetric_strain`` (−ΔV/V₀ of the
  specimen), ``confining``, ``newton_iterations``, ``top_force`` (N), ``substep``;
* tracked Gauss points (dim ``tracked``): ``tracked_gauss_point``, histories ``gp_stress``
  (tension positive, as stored everywhere), ``gp_p``, ``gp_q``, ``gp_eps_v``, ``gp_eps_q``
  and the diagnostics ``gp_<name>`` the material provides;
* Gauss-point fields at output steps (dim ``output_step``, ``gauss_point``):
  ``field_<name>`` for the scene's ``outputs.fields``, ``output_step_number``, ``node_xyz``,
  ``node_displacement``.

``vtk/steps.pvd`` is the ParaView time series of the ``.vtu`` files (time = load step).
"""
from __future__ import annotations

import os
import pickle
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from data_schema import results_dataset, writing
from data_schema.invariants import (deviatoric_strain, deviatoric_stress, mean_stress,
                                    volumetric_strain)

from .fem import project_to_nodes
from .fem.output import write_vtk
from .scene import DIAGNOSTIC_FIELDS


def gauss_fields(solver, model, names) -> dict:
    """The Gauss-point fields asked for, from the committed state."""
    eps = solver.strain
    sig = model.stress
    diag = getattr(model, "diagnostics", {}) or {}
    make = {
        "eps_q": lambda: deviatoric_strain(eps),
        "eps_v": lambda: volumetric_strain(eps),
        "stress": lambda: sig,
        "p": lambda: mean_stress(sig),
        "q": lambda: deviatoric_stress(sig),
    }
    out = {}
    for n in names:
        if n in make:
            out[n] = np.asarray(make[n]())
        elif n in DIAGNOSTIC_FIELDS and n in diag:
            out[n] = np.asarray(diag[n])
    return out


def vtu_name(step: int) -> str:
    """The VTK file of the fields of load step ``step``."""
    return f"step_{step:05d}.vtu"


PVD_NAME = "steps.pvd"


def write_pvd(path: Path, files: list[tuple[float, str]]) -> None:
    """A ParaView collection (``.pvd``): each (time, file relative to it) a time step.

    Written beside and renamed into place, so a run killed at any moment leaves the previous
    complete collection, never half a file."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <!-- femxdem: one step_*.vtu per field output; time = load step -->",
             "  <Collection>"]
    lines += [f'    <DataSet timestep="{t:g}" group="" part="0" file={quoteattr(f)}/>'
              for t, f in files]
    lines += ["  </Collection>", "</VTKFile>", ""]
    tmp = path.with_name(path.name + ".tmp")
    with writing(tmp):
        tmp.write_text("\n".join(lines))
    os.replace(tmp, path)


def auto_tracked(solver) -> list[int]:
    """The Gauss point nearest the specimen centre and the one nearest a bottom corner."""
    xyz = solver.gauss_points(solver.x0)
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    centre = 0.5 * (lo + hi)
    a = int(np.argmin(np.linalg.norm(xyz - centre, axis=1)))
    b = int(np.argmin(np.linalg.norm(xyz - lo, axis=1)))
    return [a, b] if a != b else [a]


class RunOutputs:
    def __init__(self, scene, spec, out: Path):
        self.scene, self.spec, self.out = scene, spec, Path(out)
        self.fields = [f for f in scene.outputs.fields if f != "displacement"]
        self.every = scene.outputs.every
        self.steps: dict[str, list] = {k: [] for k in (
            "step", "substep", "axial_strain", "axial_stress", "axial_stress_current",
            "volumetric_strain", "confining", "newton_iterations", "top_force")}
        self.tracked_hist: dict[str, list] = {}
        self.snapshots: list[tuple[int, dict, np.ndarray, np.ndarray]] = []
        self.tracked = None
        self.volume0 = None

    # -- state for restarts
    def save_state(self, folder: Path):
        path = folder / "outputs.pkl"
        with writing(path), open(path, "wb") as f:
            pickle.dump((self.steps, self.tracked_hist, self.snapshots, self.tracked,
                         self.volume0), f)

    def load_state(self, folder: Path):
        with open(folder / "outputs.pkl", "rb") as f:
            self.steps, self.tracked_hist, self.snapshots, self.tracked, self.volume0 = pickle.load(f)

    # -- per step
    def initial(self, solver, model):
        t = self.scene.outputs.track
        self.tracked = auto_tracked(solver) if t == "auto" else [g for g in t]
        bad = [g for g in self.tracked if g >= solver.n_gauss]
        if bad:
            raise ValueError(f"scene: [outputs].track ids {bad} exceed the {solver.n_gauss} "
                             f"Gauss points of this mesh")
        self.volume0 = self.spec.volume(solver.x0)
        self._append(None, solver, model)
        self._snapshot(0, solver, model)

    def step(self, rec, solver, model, final=False):
        self._append(rec, solver, model)
        if rec.completes_step and (rec.step % self.every == 0 or final):
            self._snapshot(rec.step, solver, model)
            self.write_results()

    def _append(self, rec, solver, model):
        s = self.steps
        vol = self.spec.volume(solver.x)
        s["step"].append(0 if rec is None else rec.step)
        s["substep"].append(0 if rec is None else rec.substep)
        s["axial_strain"].append(0.0 if rec is None else rec.axial_strain)
        s["axial_stress"].append(self.scene.loading.confining if rec is None else rec.nominal_axial_stress)
        s["axial_stress_current"].append(s["axial_stress"][-1] if rec is None else rec.axial_stress)
        s["volumetric_strain"].append(-(vol - self.volume0) / self.volume0)
        s["confining"].append(self.scene.loading.confining if rec is None else rec.pressure)
        s["newton_iterations"].append(0 if rec is None else rec.iterations)
        s["top_force"].append(0.0 if rec is None else rec.axial_force)
        f = gauss_fields(solver, model, ["stress", "p", "q", "eps_v", "eps_q",
                                         *[d for d in DIAGNOSTIC_FIELDS]])
        for name, v in f.items():
            self.tracked_hist.setdefault(name, []).append(v[self.tracked])

    def _snapshot(self, step, solver, model):
        f = gauss_fields(solver, model, self.fields)
        self.snapshots.append((step, f, solver.x.copy(), solver.u.copy()))
        if self.scene.outputs.vtk:
            self._write_vtk(step, f, solver)

    def _write_vtk(self, step, fields, solver):
        folder = self.out / "vtk"
        folder.mkdir(exist_ok=True)
        pd, cd = {}, {}
        if "displacement" in self.scene.outputs.fields:
            pd["displacement"] = solver.u
        for name, v in fields.items():
            flat = v.reshape(v.shape[0], -1)
            nodal = project_to_nodes(self.spec, flat, solver.x)
            pd[name] = nodal[:, 0] if flat.shape[1] == 1 else nodal
            mean = flat.reshape(self.spec.n_elements, 8, -1).mean(axis=1)
            cd[name] = mean[:, 0] if flat.shape[1] == 1 else mean
        with writing(folder / vtu_name(step)):
            write_vtk(folder / vtu_name(step), self.spec, solver.x, pd, cd)
        # every step written so far (after a resume: those of the checkpoint, then the new)
        write_pvd(folder / PVD_NAME, [(sn[0], vtu_name(sn[0])) for sn in self.snapshots])

    # -- files
    def dataset(self):
        """results.nc as a schema Dataset (kind coupled_run_results): the arrays as kept."""
        data = {k: np.asarray(v) for k, v in self.steps.items()}
        for name, hist in self.tracked_hist.items():
            data[f"gp_{name}"] = np.asarray(hist)
        if self.snapshots:
            for name in self.snapshots[0][1]:
                data[f"field_{name}"] = np.asarray([sn[1][name] for sn in self.snapshots])
            data["output_step_number"] = np.asarray([sn[0] for sn in self.snapshots])
            data["node_xyz"] = np.asarray([sn[2] for sn in self.snapshots])
            data["node_displacement"] = np.asarray([sn[3] for sn in self.snapshots])
        data["tracked_gauss_point"] = np.asarray(self.tracked)
        return results_dataset(data, {"scene": self.scene.to_toml(), "convention":
                                      "axial/volumetric quantities compression positive; "
                                      "stress tensors tension positive"})

    def write_results(self):
        tmp = self.out / "results.nc.tmp"
        with writing(tmp):
            self.dataset().to_netcdf(tmp, engine="h5netcdf")
        tmp.replace(self.out / "results.nc")

    def finish(self, solver, model):
        if not self.snapshots or self.snapshots[-1][0] != solver.step_count:
            self._snapshot(solver.step_count, solver, model)
        self.write_results()
        if self.scene.outputs.figures:
            render_figures(self.out)


def render_figures(run_dir: Path) -> bool:
    """figures/*.png of a run folder, rendered in a fresh process: VTK's off-screen
    rendering segfaults in a process that has YADE loaded (serial backend)."""
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "coupled.figures", str(run_dir)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        print(f"warning: figures of {run_dir} failed:\n{r.stderr[-2000:]}")
    return r.returncode == 0
