"""Run folders read back: ``results.nc``, ``scene.toml``, ``summary.json``, ``checkpoint/``.

Nothing here runs DEM or draws: a :class:`RunData` is the arrays and the scene of one
``femxdem run`` folder, as the analysis and the renderer read them.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PATHS = ("ctc", "cte", "pbc")


@dataclass
class RunData:
    """One run folder read back: the scene, the mesh, results.nc arrays, summary.json."""

    dir: Path
    label: str
    scene: object
    spec: object
    res: dict
    summary: dict | None
    slug: str = ""

    @property
    def test(self) -> str:
        return self.scene.loading.test

    @property
    def shape(self) -> str:
        return self.scene.specimen.shape

    @property
    def weak(self) -> bool:
        return bool(self.scene.weak_zone.rows)

    @property
    def completed(self) -> bool:
        return bool(self.summary and self.summary.get("completed"))

    @property
    def has_fields(self) -> bool:
        return "output_step_number" in self.res

    @property
    def out_steps(self) -> np.ndarray:
        return self.res["output_step_number"]

    def field(self, name: str, k: int = -1):
        a = self.res.get(f"field_{name}")
        return None if a is None else a[k]

    def output_rows(self) -> np.ndarray:
        """Row of the per-step arrays holding each output step (its last, whole-step row)."""
        step = self.res["step"]
        return np.array([np.flatnonzero(step == s)[-1] for s in self.out_steps])

    def output_strain(self) -> np.ndarray:
        return self.res["axial_strain"][self.output_rows()]

    def strain_at_step(self, step: int) -> float | None:
        """ε_a at the end of committed step ``step`` (None if the run has no such step)."""
        rows = np.flatnonzero(self.res["step"] == step)
        return float(self.res["axial_strain"][rows[-1]]) if len(rows) else None

    def gauss_xyz(self, k: int = -1) -> np.ndarray:
        """Gauss-point coordinates (G, 3) on the deformed mesh of output step k."""
        return gauss_coordinates(self.spec, self.res["node_xyz"][k])


def load_run(path) -> RunData:
    """The run folder ``path`` read back; a folder without results.nc is refused by name
    (the CLI's one-line error)."""
    import xarray as xr
    from coupled.run import build_specimen
    from coupled.run_folder import require_run
    from coupled.scene import load_scene, stored_scene_from_text
    d = require_run(path)
    with xr.open_dataset(d / "results.nc", engine="h5netcdf") as ds:
        # every variable, coordinates included (step and axial_strain index the step rows)
        res = {k: v.values for k, v in ds.variables.items()}
        text = ds.attrs.get("scene")
    # read for its records: a run made with a key retired since still reads
    scene = load_scene(d / "scene.toml", reading=True) if (d / "scene.toml").exists() \
        else stored_scene_from_text(text, reading=True)
    summary = json.loads((d / "summary.json").read_text()) if (d / "summary.json").exists() else None
    return RunData(d, scene.scene.name, scene, build_specimen(scene), res, summary)


def gauss_coordinates(spec, x: np.ndarray) -> np.ndarray:
    """(G, 3) Gauss points, element-major, of the 2×2×2 rule the solver uses, on nodes x."""
    from coupled.fem import HexS2Rule
    return np.einsum("qa,eai->eqi", HexS2Rule().N, x[spec.conn]).reshape(-1, 3)


def checkpoint_step(run: RunData) -> int | None:
    """The committed step of the run's last checkpoint (the RVE states on disk)."""
    f = run.dir / "checkpoint" / "state.npz"
    if not f.exists():
        return None
    with np.load(f) as z:
        return int(z["step_count"])


def packing_spec(scene, void_ratio: float | None = None):
    """The PackingSpec of the scene's [rve] packing (at ``void_ratio``, default rve.void_ratio),
    as the run's packing provider builds it (contact-level effects included)."""
    from rve_sampling.packing import spec_from_section
    r = scene.rve
    return spec_from_section(r, r.void_ratio if void_ratio is None else void_ratio, r.seed,
                             scene.effects)


def achieved_void_ratio(scene, void_ratio: float | None = None) -> float | None:
    """The e₀ the consolidation of that packing reached (its cache metadata; the packing id
    is the spec's key, as in the run's rve ids), or None when the packing is not cached here.

    The scene holds only the target (rve.void_ratio); the packing is accepted within
    rve.void_ratio_tol of it, so the target is not the value to quote."""
    from rve_sampling.packing import cached_packing
    packing = cached_packing(packing_spec(scene, void_ratio))   # friction control or densified
    return None if packing is None else float(packing.void_ratio)


def assign_slugs(runs: list[RunData]) -> None:
    """A file-name prefix per run, unique among ``runs`` (label, then label-2, …)."""
    seen: dict[str, int] = {}
    for run in runs:
        base = re.sub(r"[^A-Za-z0-9_.-]+", "_", run.label) or run.dir.name
        n = seen.get(base, 0)
        seen[base] = n + 1
        run.slug = base if n == 0 else f"{base}-{n + 1}"
