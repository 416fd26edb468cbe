"""``femxdem report RUN_DIR... --out DIR``: the section-4 report of coupled runs (Figs. 6–14).

Reads run folders made by ``femxdem run`` (``results.nc``, ``scene.toml``, ``summary.json``,
``figures/``, ``checkpoint/``) and writes ``DIR/report.md`` (figures referenced in
``DIR/figures/``), ``DIR/report.html`` (the same, figures embedded) and the PNGs:

1. nominal axial stress against axial strain, one set of axes per loading (CTC, CTE, PBC),
   uniform and weak runs together, the pure-RVE reference (``studies/rve_test.py``) as open
   circles, cached in ``DIR/rve_reference/<path>/``;
2. per run: the ε_q and rotation contours the run rendered, ε_q statistics of the last output;
3. two Gauss points per run ("inside" = max ε_q, "outside" = min ε_q, away from the platens)
   and their ε_v, q–p and F_a histories;
4. their force chains and contact-normal distribution (eq. 15) from the checkpointed RVE states;
5. the shear-band orientation from a weighted PCA of the top-20 % ε_q points;
6. the paper's numbers beside this project's (:data:`PAPER`);
7. the paper's qualitative findings, each checked with numbers.

Compression positive throughout (p = −tr σ/3, ε_v = −tr ε; σ_a nominal, top force / initial
top area). YADE is loaded in this process only to read RVE states (no VTK here).
"""
from __future__ import annotations

import base64
import hashlib
import html
import json
import os
import re
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .plotting import figure, plt, save

PATHS = ("ctc", "cte", "pbc")
BAND_PERCENTILE = 80.0     # band points: ε_q above this percentile of the last field
DIFFUSE_RATIO = 2.0        # max/median ε_q below this: no band (diffuse)
ROTATION_RATIO = 1.5       # "rotation concentrated in the bands": mean |θ| inside ≥ this × rest
MARK_BEGIN, MARK_END = "<!-- report:begin -->", "<!-- report:end -->"

# The paper's section-4 numbers: Guo & Zhao (2016), "3D multiscale modeling of strain
# localization in granular media", Elsevier 2016, section 4 (text of
# /work/shared/seed/000_f9433e785d794ce2.txt). value None: the text gives no number (only the
# figure or a trend); "text" is what the paper says, "source" where.
PAPER = {
    "ctc_peak": {"value": 311e3, "text": "311 kPa", "source": "§4.1, Fig. 6 (cube)"},
    "ctc_peak_strain": {"value": 0.025, "text": "2.5 % (softening sets in)",
                        "source": "§4.1, Fig. 6"},
    "pbc_peak": {"value": 411e3, "text": "411 kPa", "source": "§4.1, Fig. 6"},
    "pbc_peak_strain": {"value": 0.015, "text": "1.5 % (softening sets in)",
                        "source": "§4.1, Fig. 6"},
    "cte_min": {"value": None, "text": "minimum at ε_a = −0.3 % (value only in the figure)",
                "source": "§4.1, Fig. 6"},
    "cte_min_strain": {"value": -0.003, "text": "−0.3 %", "source": "§4.1, Fig. 6"},
    "cte_residual": {"value": 26e3, "text": "26 kPa (cube; the cylinder keeps rising)",
                     "source": "§4.1, Fig. 6"},
    "ctc_max_eps_q": {"value": 0.33, "text": "0.33 (inner centre; 0.21 on the surface)",
                      "source": "§4.2, Fig. 8(a)"},
    "cte_max_eps_q": {"value": 0.12, "text": "0.12 (at a corner, boundary effect)",
                      "source": "§4.2, Fig. 8(b)"},
    "pbc_max_eps_q": {"value": 0.51, "text": "0.51", "source": "§4.2, Fig. 8(c)"},
    "ctc_weak_drop": {"value": None, "text": "lower peak; the drop is intermediate "
                      "(values only in the figure)", "source": "§4.1, Fig. 7"},
    "pbc_weak_drop": {"value": None, "text": "lower peak; the largest drop of the three",
                      "source": "§4.1, Fig. 7"},
    "cte_weak_drop": {"value": None, "text": "lower valley; negligibly small difference",
                      "source": "§4.1, Fig. 7"},
    # Fig. 12 measures the angle to the minor stress direction: horizontal in CTC and PBC,
    # vertical in CTE; the text gives the trend only
    "ctc_band_angle": {"value": None, "text": "largest of the three (values only in the "
                       "figure; diagonal plane below the surface)", "source": "§4.2, Fig. 12"},
    "pbc_band_angle": {"value": None, "text": "below CTC, marginally above CTE",
                       "source": "§4.2, Fig. 12"},
    "cte_band_angle": {"value": None, "text": "smallest (weak cube; the uniform cube has no band)",
                       "source": "§4.2, Fig. 12"},
    "ctc_inside_eps_v": {"value": -0.0633, "text": "−6.33 % (point A); outside (B): −2.55 %",
                         "source": "§4.3, Fig. 13(a)"},
    "ctc_outside_eps_v": {"value": -0.0255, "text": "−2.55 %", "source": "§4.3, Fig. 13(a)"},
    "pbc_inside_eps_v": {"value": -0.087, "text": "−8.7 % (point A)", "source": "§4.3, Fig. 13(a)"},
    "pbc_inside_q": {"value": (255e3, 118e3), "text": "peak q 255 kPa, residual 118 kPa (point A)",
                     "source": "§4.3, Fig. 13(b)"},
    "pbc_rotation": {"value": 0.3, "text": "|θ| ≈ 0.3 rad inside the bands",
                     "source": "§4.2, Fig. 11(c)"},
    "cte_rotation": {"value": 0.04, "text": "max |θ| ≈ 0.04 rad (near the platens)",
                     "source": "§4.2, Fig. 11(b)"},
}


# --------------------------------------------------------------------------- reading runs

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

    def gauss_xyz(self, k: int = -1) -> np.ndarray:
        """Gauss-point coordinates (G, 3) on the deformed mesh of output step k."""
        return gauss_coordinates(self.spec, self.res["node_xyz"][k])


def load_run(path) -> RunData:
    import xarray as xr
    from coupled.run import build_specimen
    from coupled.scene import load_scene, scene_from_text
    d = Path(path)
    if not d.is_dir():
        raise FileNotFoundError(f"{d}: no such run folder")
    nc = d / "results.nc"
    if not nc.exists():
        raise FileNotFoundError(f"{d}: no results.nc here (not a run folder made by "
                                f"`femxdem run SCENE.toml --out {d}`)")
    with xr.open_dataset(nc, engine="h5netcdf") as ds:
        res = {k: ds[k].values for k in ds.data_vars}
        text = ds.attrs.get("scene")
    scene = load_scene(d / "scene.toml") if (d / "scene.toml").exists() else scene_from_text(text)
    summary = json.loads((d / "summary.json").read_text()) if (d / "summary.json").exists() else None
    return RunData(d, scene.scene.name, scene, build_specimen(scene), res, summary)


def gauss_coordinates(spec, x: np.ndarray) -> np.ndarray:
    """(G, 3) Gauss points, element-major, of the 2×2×2 rule the solver uses, on nodes x."""
    from coupled.fem import HexS2Rule
    return np.einsum("qa,eai->eqi", HexS2Rule().N, x[spec.conn]).reshape(-1, 3)


# --------------------------------------------------------------------------- analysis

def curve_measures(run: RunData) -> dict:
    """Peak, minimum and residual of the nominal σ_a curve (compression positive)."""
    ea, sa = run.res["axial_strain"], run.res["axial_stress"]
    i = int(np.argmax(sa))
    j = int(np.argmin(sa[1:]) + 1) if len(sa) > 1 else 0  # row 0 is the isotropic start
    span = np.abs(ea).max() if len(ea) else 0.0
    late = np.abs(ea) >= 0.75 * span
    return {"peak": float(sa[i]), "peak_strain": float(ea[i]), "min": float(sa[j]),
            "min_strain": float(ea[j]), "final": float(sa[-1]), "final_strain": float(ea[-1]),
            "residual": float(sa[late].mean()) if late.any() else float(sa[-1]),
            "softening": float((sa[i] - sa[-1]) / sa[i]) if sa[i] > 0 else 0.0}


def fit_band(xyz: np.ndarray, eps_q: np.ndarray, test: str, percentile: float = BAND_PERCENTILE,
             diffuse_ratio: float = DIFFUSE_RATIO) -> dict:
    """Shear-band plane from the points with ε_q above ``percentile``: weighted PCA.

    The band's centre is the ε_q-weighted mean of those points, its normal the direction of
    least weighted variance. Angles (degrees): ``dip`` between the plane and the horizontal;
    ``angle_to_minor`` between the plane and the minor principal (compressive) stress
    direction: the lateral direction in the band's dip plane for CTC, x for PBC (y is the
    plane-strain direction), vertical for CTE (σ_a is the minor stress in extension, as the
    paper's Fig. 12 measures it). ``planarity`` = λ_min/λ_mid (0: a plane; 1: no plane).
    ``diffuse``: max/median ε_q below ``diffuse_ratio`` (no band). Fewer than 4 points above
    the percentile define no plane: the angles are then NaN.
    """
    xyz, e = np.asarray(xyz, float), np.asarray(eps_q, float)
    thr = np.percentile(e, percentile)
    sel = e > thr
    if sel.sum() < 3:
        sel = e >= thr
    w, X = e[sel], xyz[sel]
    w = w if w.sum() > 0 else np.ones_like(w)
    c = (w[:, None] * X).sum(0) / w.sum()
    d = X - c
    C = np.einsum("n,ni,nj->ij", w, d, d) / w.sum()
    lam, V = np.linalg.eigh(C)
    n = V[:, 0] * (1 if V[2, 0] >= 0 else -1)
    dip = float(np.degrees(np.arccos(np.clip(abs(n[2]), 0, 1))))
    if test == "pbc":
        minor = np.array([1.0, 0.0, 0.0])
    elif test == "cte":
        minor = np.array([0.0, 0.0, 1.0])
    else:
        h = np.array([n[0], n[1], 0.0])
        minor = h / np.linalg.norm(h) if np.linalg.norm(h) > 1e-12 else np.array([1.0, 0.0, 0.0])
    to_minor = float(np.degrees(np.arcsin(np.clip(abs(n @ minor), 0, 1))))
    med = float(np.median(e))
    ratio = float(e.max() / med) if med > 0 else float("inf")
    lam = np.clip(lam, 0.0, None)
    planarity = float(lam[0] / lam[1]) if lam[1] > 0 else 1.0
    if sel.sum() < 4:
        dip = to_minor = planarity = float("nan")
    return {"normal": n, "centre": c, "dip": dip, "angle_to_minor": to_minor,
            "minor_direction": minor, "planarity": planarity,
            "n_points": int(sel.sum()), "threshold": float(thr), "max_over_median": ratio,
            "diffuse": bool(ratio < diffuse_ratio)}


def eps_q_stats(e: np.ndarray, xyz: np.ndarray) -> dict:
    q = np.percentile(e, [20, 50, 80])
    i = int(np.argmax(e))
    return {"min": float(e.min()), "p20": float(q[0]), "median": float(q[1]),
            "mean": float(e.mean()), "p80": float(q[2]), "max": float(e.max()),
            "max_at": xyz[i], "max_gp": i,
            "max_over_median": float(e.max() / q[1]) if q[1] > 0 else float("inf")}


def rotation_contrast(run: RunData) -> dict | None:
    """Mean |θ| (eq. 16) at the top-20 % ε_q points against the rest, last output step."""
    rot, e = run.field("mean_rotation"), run.field("eps_q")
    if rot is None or e is None:
        return None
    mag = np.linalg.norm(rot, axis=1)
    band = e > np.percentile(e, BAND_PERCENTILE)
    if band.all() or not band.any():
        return None
    a, b = float(mag[band].mean()), float(mag[~band].mean())
    return {"inside": a, "rest": b, "ratio": a / b if b > 0 else float("inf"),
            "max": float(mag.max())}


def pick_points(run: RunData) -> dict:
    """"inside" = max ε_q and "outside" = min ε_q at the last output step, both among the
    Gauss points away from the platens (not in the element layers touching them)."""
    from coupled.run import element_layers
    e = run.field("eps_q")
    nz = run.scene.specimen.elements[2]
    layers = np.repeat(element_layers(run.spec, nz), 8)
    away = ~np.isin(layers, [0, nz - 1]) if nz >= 3 else np.ones(len(e), bool)
    ids = np.flatnonzero(away)
    inside = int(ids[np.argmax(e[ids])])
    outside = int(ids[np.argmin(e[ids])])
    return {"inside": inside, "outside": outside, "away_from_platens": nz >= 3,
            "xyz": run.gauss_xyz(0)}


def point_histories(run: RunData, gp: int) -> dict:
    """ε_v, p, q (compression positive) and F_a of Gauss point gp at the output steps."""
    from coupled.invariants import deviatoric_stress, mean_stress
    out = {"axial_strain": run.output_strain()}
    r = run.res
    if "field_eps_v" in r:
        out["eps_v"] = r["field_eps_v"][:, gp]
    if "field_eps_q" in r:
        out["eps_q"] = r["field_eps_q"][:, gp]
    if "field_stress" in r:
        s = r["field_stress"][:, gp]
        out["p"], out["q"] = mean_stress(s), deviatoric_stress(s)
    if "field_fabric_anisotropy" in r:
        out["F_a"] = r["field_fabric_anisotropy"][:, gp]
    return out


# --------------------------------------------------------------------------- RVE reference

def _packing_spec(scene):
    """The PackingSpec of the scene's uniform [rve] packing, as the run's packing provider
    builds it (contact-level effects included)."""
    from rve_sampling.packing import spec_from_section
    r = scene.rve
    return spec_from_section(r, r.void_ratio, r.seed, scene.effects)


def _reference_key(run: RunData, strain: float) -> dict:
    spec = _packing_spec(run.scene)
    return {"path": run.test, "strain": round(float(strain), 6),
            "confining": float(run.scene.loading.confining),
            "steps_per_strain": float(run.scene.rve.steps_per_strain),
            "spec": json.loads(json.dumps(asdict(spec), default=list))}


def rve_reference(runs: list[RunData], out: Path, log=print) -> list[dict]:
    """The pure-RVE element test of each distinct [rve] packing and loading among ``runs``,
    to the runs' largest final |ε_a|; cached in ``out/rve_reference/<path>/``."""
    import xarray as xr
    from coupled.dem.element_tests import ElementTest
    from .rve_test import run_rve_test
    wanted: dict[str, tuple[dict, RunData]] = {}
    for run in runs:
        strain = float(np.abs(run.res["axial_strain"]).max())
        if strain <= 0:
            continue
        key = _reference_key(run, strain)
        ident = json.dumps({k: v for k, v in key.items() if k != "strain"}, sort_keys=True)
        if ident not in wanted or wanted[ident][0]["strain"] < key["strain"]:
            wanted[ident] = (key, run)
    refs, used = [], set()
    for key, run in wanted.values():
        name = key["path"]
        if name in used:
            digest = hashlib.sha256(json.dumps(key["spec"], sort_keys=True).encode()).hexdigest()
            name = f"{key['path']}-{digest[:8]}"
        used.add(name)
        folder = out / "rve_reference" / name
        meta = folder / "reference.json"
        cached = (folder / "rve_test.nc").exists() and meta.exists() \
            and json.loads(meta.read_text()) == key
        if not cached:
            log(f"pure-RVE reference {key['path'].upper()} to |eps_a| = {key['strain']:.4g} "
                f"({run.scene.rve.particles} particles) -> {folder}")
            shutil.rmtree(folder, ignore_errors=True)
            spec = _packing_spec(run.scene)
            test = ElementTest(path=key["path"], axial_strain=min(key["strain"], 0.49),
                               confining=key["confining"], steps_per_strain=key["steps_per_strain"])
            run_rve_test(spec, test, folder, log=lambda m: None)
            meta.write_text(json.dumps(key, indent=1))
        else:
            log(f"pure-RVE reference {key['path'].upper()}: cached in {folder}")
        with xr.open_dataset(folder / "rve_test.nc", engine="h5netcdf") as ds:
            refs.append({"path": key["path"], "folder": folder, "cached": cached,
                         "axial_strain": ds.axial_strain.values,
                         "axial_stress": -ds.stress.values[:, 2, 2],
                         "particles": key["spec"]["n_particles"],
                         "void_ratio": float(ds.attrs.get("packing_void_ratio", np.nan))})
    return refs


# --------------------------------------------------------------------------- RVE states

def checkpoint_step(run: RunData) -> int | None:
    f = run.dir / "checkpoint" / "state.npz"
    if not f.exists():
        return None
    with np.load(f) as z:
        return int(z["step_count"])


def contact_snapshot(state_file: Path) -> dict:
    """Contacts, wrapped particle centres and the cell of one saved RVE state (YADE)."""
    from coupled.dem.engine import RVE
    from coupled.dem.homogenization import deviatoric_fabric, fabric_anisotropy, fabric_tensor
    rve = RVE(state_file)
    try:
        c = rve.contacts()
        h = rve.cell
        pos = rve.positions()
    finally:
        rve.close()
    frac = np.linalg.solve(h, pos.T).T
    pos = (frac - np.floor(frac)) @ h.T
    phi = fabric_tensor(c.normal)
    return {"branch": c.branch, "normal": c.normal, "fn": np.linalg.norm(c.normal_force, axis=1),
            "ids": c.ids, "pos": pos, "cell": h, "fabric": phi, "a": deviatoric_fabric(phi),
            "F_a": float(fabric_anisotropy(phi)), "n_contacts": len(c)}


# --------------------------------------------------------------------------- figures

COLORS = {"cube": "C0", "cylinder": "C2"}


def stress_strain_figure(path: str, runs: list[RunData], refs: list[dict], out: Path):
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
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float) @ h.T
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8)
             if bin(a ^ b).count("1") == 1]
    return [(corners[a], corners[b]) for a, b in edges]


def _E(a, n):
    return (1.0 + np.einsum("ij,...i,...j->...", a, n, n)) / (4 * np.pi)


def microstructure_figure(run: RunData, snaps: dict, pts: dict, step: int, out: Path):
    from mpl_toolkits.mplot3d.art3d import Line3DCollection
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


def band_figure(run: RunData, xyz: np.ndarray, e: np.ndarray, band: dict, out: Path):
    """ε_q at the Gauss points, x–z and y–z views, band points ringed, fitted plane traced."""
    fig, axes = figure(2, width=4.2, height=5.0)
    sel = e > band["threshold"]
    c, n = band["centre"], band["normal"]
    for ax, (i, name) in zip(axes, ((0, "x"), (1, "y"))):
        sc = ax.scatter(xyz[:, i] * 1e3, xyz[:, 2] * 1e3, c=e, cmap="jet", s=18)
        ax.scatter(xyz[sel, i] * 1e3, xyz[sel, 2] * 1e3, s=60, facecolors="none",
                   edgecolors="k", lw=0.8, label=f"ε_q > {band['threshold']:.3g} (top 20 %)")
        # trace of the plane n·(x − c) = 0 in this view (through the centre)
        t = np.array([n[2], -n[i]])
        if np.linalg.norm(t) > 1e-9:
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
    fig.colorbar(sc, ax=axes[1], label="ε_q (-)")
    fig.suptitle(f"{run.label}: band fit, dip {band['dip']:.0f}°, "
                 f"{band['angle_to_minor']:.0f}° to the minor stress direction", fontsize=9)
    save(fig, out)


# --------------------------------------------------------------------------- text helpers

def _md_table(head, rows) -> list[str]:
    def cell(c):
        return str(c).replace("|", "\\|")
    out = ["| " + " | ".join(map(cell, head)) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(map(cell, r)) + " |" for r in rows]
    return out


def _kpa(v):
    return "–" if v is None else f"{v / 1e3:.0f} kPa"


def _pct(v, nd=2):
    return "–" if v is None else f"{100 * v:.{nd}f} %"


def _angle(band, key):
    """An angle of the band fit for a table: '–' without a fit, '(…)' for a diffuse field."""
    if band is None or not np.isfinite(band[key]):
        return "–"
    return f"({band[key]:.0f}°)" if band["diffuse"] else f"{band[key]:.0f}°"


def _xyz(x):
    return f"({x[0]:.4f}, {x[1]:.4f}, {x[2]:.4f}) m"


def _inline(text: str) -> str:
    t = html.escape(text, quote=False)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", t)


def markdown_to_html(md: str, base: Path, title: str = "report") -> str:
    """The report's Markdown subset as one HTML page, PNGs embedded (self-contained)."""
    out, para, lines, i = [], [], md.split("\n"), 0

    def flush():
        if para:
            out.append("<p>" + _inline(" ".join(para)) + "</p>")
            para.clear()
    while i < len(lines):
        line = lines[i]
        m_img = re.fullmatch(r"!\[([^\]]*)\]\(([^)]+)\)", line.strip())
        if not line.strip():
            flush()
        elif line.startswith("#"):
            flush()
            k = len(line) - len(line.lstrip("#"))
            out.append(f"<h{k}>{_inline(line[k:].strip())}</h{k}>")
        elif m_img:
            flush()
            f = base / m_img.group(2)
            src = ("data:image/png;base64," + base64.b64encode(f.read_bytes()).decode()) \
                if f.exists() else html.escape(m_img.group(2))
            out.append(f'<figure><img src="{src}" alt="{html.escape(m_img.group(1))}">'
                       f"<figcaption>{_inline(m_img.group(1))}</figcaption></figure>")
        elif line.startswith("|"):
            flush()
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                cells = re.split(r"(?<!\\)\|", lines[i].strip()[1:-1])
                rows.append([c.strip().replace("\\|", "|") for c in cells])
                i += 1
            i -= 1
            body = [r for r in rows[1:] if not all(set(c) <= set("-:") for c in r)]
            out.append("<table><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in rows[0]) + "</tr>"
                       + "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>"
                                 for r in body) + "</table>")
        elif line.startswith("- "):
            flush()
            items = []
            while i < len(lines) and (lines[i].startswith("- ") or lines[i].startswith("  ")):
                if lines[i].startswith("- "):
                    items.append(lines[i][2:])
                else:
                    items[-1] += " " + lines[i].strip()
                i += 1
            i -= 1
            out.append("<ul>" + "".join(f"<li>{_inline(t)}</li>" for t in items) + "</ul>")
        elif line.startswith("> "):
            flush()
            out.append(f"<blockquote>{_inline(line[2:])}</blockquote>")
        else:
            para.append(line.strip())
        i += 1
    flush()
    css = ("body{font-family:sans-serif;max-width:1150px;margin:2em auto;line-height:1.4}"
           "table{border-collapse:collapse;margin:0.6em 0}td,th{border:1px solid #bbb;"
           "padding:3px 7px;font-size:90%}th{background:#eee}img{max-width:100%}"
           "figure{margin:1em 0}figcaption{font-size:85%;color:#555}code{background:#f4f4f4}")
    return (f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{html.escape(title)}"
            f"</title><style>{css}</style></head><body>\n" + "\n".join(out) + "\n</body></html>\n")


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


# --------------------------------------------------------------------------- the report

@dataclass
class RunReport:
    run: RunData
    curve: dict
    stats: dict | None = None
    band: dict | None = None
    rotation: dict | None = None
    points: dict | None = None
    hist: dict = field(default_factory=dict)
    micro: dict = field(default_factory=dict)   # which -> snapshot
    micro_step: int | None = None
    micro_note: str = ""
    principal: tuple | None = None              # mean-stress principal values, minor direction
    figures: list = field(default_factory=list)  # (caption, relative path)


def _slugs(runs: list[RunData]):
    seen = {}
    for run in runs:
        base = re.sub(r"[^A-Za-z0-9_.-]+", "_", run.label) or run.dir.name
        n = seen.get(base, 0)
        seen[base] = n + 1
        run.slug = base if n == 0 else f"{base}-{n + 1}"


def analyse(run: RunData, out: Path, figdir: Path, microstructure: bool = True,
            log=print) -> RunReport:
    rr = RunReport(run, curve_measures(run))
    s = run.slug
    src = run.dir / "figures"
    for pat in ("eps_q_step*.png", "rotation_x_step*.png", "rotation_y_step*.png"):
        for f in sorted(src.glob(pat))[-1:] if src.exists() else []:
            dst = figdir / f"{s}_{f.name}"
            shutil.copyfile(f, dst)
            what = "ε_q on the outer faces and vertical slices" if pat.startswith("eps") else \
                f"mean particle rotation θ_{pat[9]} (eq. 16) on the mid-plane"
            rr.figures.append((f"{run.label}: {what}, step {f.stem[-5:].lstrip('0') or 0} "
                               "(rendered by the run)", dst.relative_to(out)))
    if not run.has_fields or run.field("eps_q") is None:
        return rr
    xyz, e = run.gauss_xyz(), run.field("eps_q")
    rr.stats = eps_q_stats(e, xyz)
    rr.band = fit_band(xyz, e, run.test)
    rr.rotation = rotation_contrast(run)
    if run.field("stress") is not None:
        from coupled.invariants import symmetric
        w, v = np.linalg.eigh(-symmetric(run.field("stress").mean(axis=0)))
        rr.principal = (w, v[:, 0] * np.sign(v[np.argmax(np.abs(v[:, 0])), 0]))
    p = figdir / f"{s}_band.png"
    band_figure(run, xyz, e, rr.band, p)
    rr.figures.append((f"{run.label}: ε_q at the Gauss points of the last output step and "
                       "the fitted band plane", p.relative_to(out)))
    rr.points = pick_points(run)
    rr.hist = {w: point_histories(run, rr.points[w]) for w in ("inside", "outside")}
    p = figdir / f"{s}_points.png"
    points_figure(run, rr.points, rr.hist, p)
    rr.figures.append((f"{run.label}: the two tracked Gauss points (ε_v, q–p, F_a)",
                       p.relative_to(out)))
    if not microstructure:
        rr.micro_note = "skipped (--no-microstructure)."
        return rr
    from coupled.pool import state_file
    rr.micro_step = checkpoint_step(run)
    missing = []
    for w in ("inside", "outside"):
        f = state_file(run.dir / "checkpoint" / "rves", rr.points[w])
        if f.exists():
            rr.micro[w] = contact_snapshot(f)
        else:
            missing.append(f"{w}: `{f}`")
    if missing:
        rr.micro_note = "state file missing, skipped (" + "; ".join(missing) + ")."
    if rr.micro:
        p = figdir / f"{s}_microstructure.png"
        microstructure_figure(run, rr.micro, rr.points, rr.micro_step, p)
        rr.figures.append((f"{run.label}: force chains and contact-normal distribution of "
                           f"the two points, step {rr.micro_step}", p.relative_to(out)))
    return rr


def _by_path(reports, path, weak=False, shape="cube"):
    for rr in reports:
        r = rr.run
        if r.test == path and r.weak == weak and r.shape == shape:
            return rr
    return None


def paper_table(reports) -> list[str]:
    P = PAPER
    def ours(path, fn, weak=False):
        rr = _by_path(reports, path, weak)
        if rr is None:
            return "not run"
        try:
            return f"{fn(rr)} ({rr.run.label})"
        except (TypeError, KeyError, AttributeError):
            return "not stored"
    rows = [
        ("CTC peak σ_a", P["ctc_peak"]["text"], P["ctc_peak"]["source"],
         ours("ctc", lambda r: _kpa(r.curve["peak"]))),
        ("CTC ε_a at the peak", P["ctc_peak_strain"]["text"], P["ctc_peak_strain"]["source"],
         ours("ctc", lambda r: _pct(r.curve["peak_strain"]))),
        ("PBC peak σ_a", P["pbc_peak"]["text"], P["pbc_peak"]["source"],
         ours("pbc", lambda r: _kpa(r.curve["peak"]))),
        ("PBC ε_a at the peak", P["pbc_peak_strain"]["text"], P["pbc_peak_strain"]["source"],
         ours("pbc", lambda r: _pct(r.curve["peak_strain"]))),
        ("CTE minimum σ_a", P["cte_min"]["text"], P["cte_min"]["source"],
         ours("cte", lambda r: f"{_kpa(r.curve['min'])} at {_pct(r.curve['min_strain'])}")),
        ("CTE residual σ_a (last quarter of the strain)", P["cte_residual"]["text"],
         P["cte_residual"]["source"], ours("cte", lambda r: _kpa(r.curve["residual"]))),
    ]
    for path in PATHS:
        k = f"{path}_max_eps_q"
        rows.append((f"{path.upper()} maximum ε_q, final stage", P[k]["text"], P[k]["source"],
                     ours(path, lambda r: f"{r.stats['max']:.3f} at |ε_a| = "
                          f"{_pct(abs(r.curve['final_strain']), 1)}")))
    for path in PATHS:
        u, w = _by_path(reports, path), _by_path(reports, path, weak=True)
        if u is None or w is None:
            val = "not run (no " + " and no ".join(
                n for n, r in ((f"uniform {path.upper()} cube", u), (f"weak {path.upper()} cube", w))
                if r is None) + ")"
        else:
            key = "min" if path == "cte" else "peak"
            drop = (u.curve[key] - w.curve[key]) / u.curve[key]
            val = (f"{'valley' if path == 'cte' else 'peak'} {_kpa(u.curve[key])} → "
                   f"{_kpa(w.curve[key])} ({100 * drop:+.1f} % drop)")
        k = f"{path}_weak_drop"
        rows.append((f"{path.upper()} weak-versus-uniform drop", P[k]["text"], P[k]["source"], val))
    for path in PATHS:
        k = f"{path}_band_angle"
        rw = _by_path(reports, path, weak=True)
        if path == "cte" and _by_path(reports, path) is None and rw is not None:
            rows.append((f"{path.upper()} band angle to the minor stress direction (weak cube)",
                         P[k]["text"], P[k]["source"],
                         ours(path, lambda r: f"{_angle(r.band, 'angle_to_minor')} (dip "
                              f"{_angle(r.band, 'dip')})", weak=True)))
            continue
        rows.append((f"{path.upper()} band angle to the minor stress direction",
                     P[k]["text"], P[k]["source"],
                     ours(path, lambda r: (f"{_angle(r.band, 'angle_to_minor')} (dip "
                                          f"{_angle(r.band, 'dip')})" +
                                          (", diffuse: no band" if r.band["diffuse"] else "")))))
    rows += [
        ("CTC ε_v at the inside / outside point, final", P["ctc_inside_eps_v"]["text"],
         P["ctc_inside_eps_v"]["source"],
         ours("ctc", lambda r: f"{_pct(r.hist['inside']['eps_v'][-1])} / "
              f"{_pct(r.hist['outside']['eps_v'][-1])}")),
        ("PBC ε_v at the inside point, final", P["pbc_inside_eps_v"]["text"],
         P["pbc_inside_eps_v"]["source"],
         ours("pbc", lambda r: _pct(r.hist["inside"]["eps_v"][-1]))),
        ("PBC q at the inside point: peak, residual", P["pbc_inside_q"]["text"],
         P["pbc_inside_q"]["source"],
         ours("pbc", lambda r: f"{_kpa(r.hist['inside']['q'].max())}, "
              f"{_kpa(r.hist['inside']['q'][-1])}")),
        ("PBC mean |θ| in the band (top 20 % ε_q)", P["pbc_rotation"]["text"],
         P["pbc_rotation"]["source"],
         ours("pbc", lambda r: f"{r.rotation['inside']:.3f} rad (max {r.rotation['max']:.3f})")),
        ("CTE maximum |θ|", P["cte_rotation"]["text"], P["cte_rotation"]["source"],
         ours("cte", lambda r: f"{r.rotation['max']:.3f} rad")),
    ]
    return _md_table(("quantity", "paper", "source (Guo & Zhao 2016)", "this project (run)"), rows)


def _missing(**runs) -> str:
    return "no uniform " + " or ".join(k.upper() for k, v in runs.items() if v is None) + " cube"


def findings(reports) -> list[str]:
    """The paper's qualitative findings, each 'holds' / 'does not hold' / 'not run'."""
    out = []
    ctc, cte, pbc = (_by_path(reports, p) for p in PATHS)
    # 1. PBC peak above CTC, softening earlier
    if ctc is None or pbc is None:
        out.append("- **PBC peak above the CTC peak, softening earlier** (§4.1): not run "
                   f"({_missing(ctc=ctc, pbc=pbc)}).")
    else:
        a, b = pbc.curve, ctc.curve
        ok = a["peak"] > b["peak"] and a["peak_strain"] < b["peak_strain"]
        out.append(f"- **PBC peak above the CTC peak, softening earlier** (§4.1): "
                   f"{'holds' if ok else 'does not hold'}: PBC {_kpa(a['peak'])} at "
                   f"{_pct(a['peak_strain'])}, CTC {_kpa(b['peak'])} at {_pct(b['peak_strain'])} "
                   f"(drop peak→final: PBC {100 * a['softening']:.0f} %, CTC "
                   f"{100 * b['softening']:.0f} %).")
    # 2. CTE diffuse with the smallest maximum ε_q
    others = [r for r in (ctc, pbc) if r is not None and r.stats]
    if cte is None or not cte.stats or not others:
        why = _missing(cte=cte) if cte is None else (
            "no ε_q field of the CTE run" if not cte.stats else _missing(ctc=None, pbc=None))
        out.append(f"- **CTE fails diffusely, with the smallest maximum ε_q** (§4.2): not run ({why}).")
    else:
        ok = cte.band["diffuse"] and all(cte.stats["max"] < r.stats["max"] for r in others)
        cmp_ = ", ".join(f"{r.run.test.upper()} {r.stats['max']:.3f}" for r in others)
        out.append(f"- **CTE fails diffusely, with the smallest maximum ε_q** (§4.2): "
                   f"{'holds' if ok else 'does not hold'}: CTE max ε_q {cte.stats['max']:.3f} "
                   f"(max/median {cte.stats['max_over_median']:.2f}, "
                   f"{'diffuse' if cte.band['diffuse'] else 'banded'}) against {cmp_}.")
    # 3. weak elements lower the peak
    parts, any_pair, all_ok = [], False, True
    for path in PATHS:
        u, w = _by_path(reports, path), _by_path(reports, path, weak=True)
        if u is None or w is None:
            parts.append(f"{path.upper()} not run")
            continue
        any_pair = True
        key = "min" if path == "cte" else "peak"
        ok = w.curve[key] < u.curve[key]
        all_ok &= ok
        parts.append(f"{path.upper()} {'valley' if key == 'min' else 'peak'} "
                     f"{_kpa(u.curve[key])} uniform, {_kpa(w.curve[key])} weak "
                     f"({'lower' if ok else 'not lower'})")
    verdict = ("holds" if all_ok else "does not hold") if any_pair else "not run"
    out.append(f"- **Weak elements lower the peak (CTE: the valley)** (§4.1, Fig. 7): {verdict}: "
               + "; ".join(parts) + ".")
    # 4. rotation concentrated in the bands
    parts, vals = [], []
    for rr in reports:
        if rr.rotation is None:
            parts.append(f"{rr.run.label}: not stored")
            continue
        if rr.band["diffuse"]:
            parts.append(f"{rr.run.label}: no band (diffuse ε_q field), not applicable")
            continue
        r = rr.rotation
        ok = r["ratio"] >= ROTATION_RATIO
        vals.append(ok)
        parts.append(f"{rr.run.label}: {r['inside']:.4f} rad at the top-20 % ε_q points vs "
                     f"{r['rest']:.4f} rad elsewhere (×{r['ratio']:.2f}, "
                     f"{'holds' if ok else 'does not hold'})")
    verdict = "not run" if not vals else ("holds" if all(vals) else
                                          "holds in part" if any(vals) else "does not hold")
    out.append(f"- **Particle rotation concentrates in the bands** (§4.2, Fig. 11; criterion: "
               f"mean |θ| inside ≥ {ROTATION_RATIO}× the rest): {verdict}: " + "; ".join(parts) + ".")
    return out


def _run_section(rr: RunReport) -> list[str]:
    r = rr.run
    sc = r.scene
    md = [f"### {r.label}", "",
          f"`{r.dir}`: {r.test.upper()}, {r.shape} {list(sc.specimen.elements)} elements "
          f"({r.spec.n_elements * 8} Gauss points), RVEs of {sc.rve.particles} particles "
          f"(e0 = {sc.rve.void_ratio}"
          + (f"; weak rows {sc.weak_zone.rows} e0 = {sc.weak_zone.void_ratio}" if r.weak else "")
          + f"), {sc.loading.steps} steps to |ε_a| = {_pct(sc.loading.axial_strain, 1)}, "
          f"rve.update = {sc.rve.update}; "
          + ("completed" if r.completed else "**not completed**")
          + (f" in {r.summary['wall_seconds']:.0f} s." if r.summary else " (no summary.json)."), ""]
    c = rr.curve
    md += [f"Curve: peak σ_a {_kpa(c['peak'])} at ε_a {_pct(c['peak_strain'])}, minimum "
           f"{_kpa(c['min'])} at {_pct(c['min_strain'])}, final {_kpa(c['final'])} at "
           f"{_pct(c['final_strain'])} (residual, mean of the last quarter: {_kpa(c['residual'])}).", ""]
    if rr.stats:
        s, b = rr.stats, rr.band
        step = int(r.out_steps[-1])
        md += [f"ε_q at the last output step ({step}, ε_a = {_pct(r.output_strain()[-1])}), "
               f"{len(r.field('eps_q'))} Gauss points:", ""]
        md += _md_table(("min", "20 %", "median", "mean", "80 %", "max", "max/median", "max at"),
                        [(f"{s['min']:.4f}", f"{s['p20']:.4f}", f"{s['median']:.4f}",
                          f"{s['mean']:.4f}", f"{s['p80']:.4f}", f"{s['max']:.4f}",
                          f"{s['max_over_median']:.2f}", f"gp {s['max_gp']} {_xyz(s['max_at'])}")])
        n = b["normal"]
        minor = {"ctc": "lateral, in the dip plane", "pbc": "x", "cte": "vertical"}[r.test]
        if np.isfinite(b["dip"]):
            fit = (f"plane normal ({n[0]:.2f}, {n[1]:.2f}, {n[2]:.2f}) through "
                   f"{_xyz(b['centre'])}; **dip {b['dip']:.1f}° from the horizontal, "
                   f"{b['angle_to_minor']:.1f}° to the minor principal stress direction** "
                   f"({minor}); planarity λ_min/λ_mid = {b['planarity']:.2f}")
        else:
            fit = "too few points for a plane"
        verdict = (f"**Verdict: diffuse, no band** (max/median ε_q {b['max_over_median']:.2f} "
                   f"< {DIFFUSE_RATIO}; the fit above is then no band's)" if b["diffuse"] else
                   f"Verdict: localized (max/median ε_q {b['max_over_median']:.2f} ≥ "
                   f"{DIFFUSE_RATIO})")
        md += ["", f"Shear band: {b['n_points']} points above ε_q = {b['threshold']:.4f}; "
               f"{fit}. {verdict}.", ""]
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
        pts = rr.points
        md += ["Tracked Gauss points, picked from the last ε_q field among the points "
               + ("away from the platens (not in the element layers touching them): "
                  if pts["away_from_platens"] else
                  "(the mesh has fewer than 3 element layers: all points): ")
               + "; ".join(f"{w} = gp {pts[w]} at {_xyz(pts['xyz'][pts[w]])} (reference), "
                           f"ε_q {rr.hist[w]['eps_q'][-1]:.4f}"
                           + (f", ε_v {_pct(rr.hist[w]['eps_v'][-1])}" if "eps_v" in rr.hist[w] else "")
                           + (f", F_a {rr.hist[w]['F_a'][-1]:.3f}" if "F_a" in rr.hist[w] else "")
                           for w in ("inside", "outside")) + ".", ""]
        final = int(r.out_steps[-1])
        if rr.micro:
            note = "" if rr.micro_step == final else (
                f" — the last checkpoint; the run keeps RVE states only at checkpoints "
                f"(outputs.checkpoint_every) and not at its final step {final}")
            md += [f"Force chains and contact normals: RVE states of step {rr.micro_step}{note}. "
                   + "; ".join(f"{w}: {m['n_contacts']} contacts, mean |f_n| {m['fn'].mean():.1f} N, "
                               f"max {m['fn'].max():.1f} N, F_a (from the contacts) {m['F_a']:.3f}"
                               for w, m in rr.micro.items())
                   + (f". {rr.micro_note}" if rr.micro_note else "."), ""]
        else:
            md += [f"Force chains and contact normals: {rr.micro_note or 'no RVE states.'}", ""]
    else:
        md += ["No Gauss-point fields stored (outputs.fields lacks eps_q): no band, points or "
               "microstructure.", ""]
    if not any("rendered by the run" in cap for cap, _ in rr.figures):
        md += ["The run rendered no contour figures (outputs.figures = false, or none yet).", ""]
    for cap, rel in rr.figures:
        md += [f"![{cap}]({rel.as_posix()})", ""]
    return md


def report(run_dirs, out, rve_ref: bool = True, results_md=None,
           microstructure: bool = True, log=print) -> dict:
    """Write ``out/report.md``, ``out/report.html`` and ``out/figures/*.png`` for the runs."""
    runs = [load_run(d) for d in run_dirs]
    if not runs:
        raise ValueError("report: give at least one run folder")
    _slugs(runs)
    out = Path(out)
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    for old in figdir.glob("*.png"):
        old.unlink()
    reports = [analyse(r, out, figdir, microstructure=microstructure, log=log) for r in runs]
    md = ["# Section 4 report: strain localization (Guo & Zhao 2016, Figs. 6–14)", "",
          "Runs: " + ", ".join(f"`{r.dir}`" for r in runs) + ". Compression positive "
          "(σ_a nominal = top force / initial top area; p = −tr σ/3; ε_v = −tr ε).", ""]
    md += ["## Nominal axial stress against axial strain (Figs. 6–7)", ""]
    refs_all = []
    for path in PATHS:
        group = [r for r in runs if r.test == path]
        if not group:
            continue
        refs = []
        if rve_ref:
            refs = rve_reference(group, out, log=log)
            refs_all += refs
        p = figdir / f"stress_strain_{path}.png"
        stress_strain_figure(path, group, refs, p)
        md += [f"![{path.upper()}: nominal axial stress of "
               + ", ".join(r.label for r in group)
               + (", pure-RVE reference as open circles" if refs else "")
               + f"]({p.relative_to(out).as_posix()})", ""]
    if refs_all:
        md += ["Open circles: the pure-DEM element test (`studies/rve_test.py`) of the runs' "
               "[rve] packing under the same loading and confining pressure, at the runs' DEM "
               "steps per unit strain, to their final |ε_a| (σ_a = −σ_zz of the cell); cached in "
               "the report folder's "
               + ", ".join(f"`{(r['folder']).relative_to(out).as_posix()}/`" for r in refs_all)
               + ".", ""]
    elif not rve_ref:
        md += ["Pure-RVE reference skipped (--no-rve-reference).", ""]
    md += ["## The paper's numbers and this project's", "",
           "Uniform cube runs (CTC, CTE, PBC) and the weak cube runs for the drop; the paper's "
           "runs: 1024 elements, 8192 RVEs of 1000 particles, |ε_a| = 10 %. Paper values from "
           "the text of section 4 (figure values the text does not quote are marked so).", ""]
    md += paper_table(reports)
    md += ["", "Band angles: the Gauss points with ε_q above the "
           f"{BAND_PERCENTILE:.0f}th percentile of the last output step (deformed coordinates), "
           "a plane fitted by ε_q-weighted PCA (normal = least-variance direction); the angle "
           "between that plane and the minor principal stress direction (CTC: the lateral "
           "direction in the band's dip plane; PBC: x, y being the plane-strain direction; CTE: "
           "vertical, as the paper's Fig. 12) and the dip from the horizontal. One plane: "
           "conjugate bands (an X) fit as their mean plane; λ_min/λ_mid tells how planar the "
           f"points are. A field with max/median ε_q < {DIFFUSE_RATIO} is called diffuse (no band).", ""]
    md += ["## Qualitative findings of the paper, checked", ""]
    md += findings(reports)
    md += ["", "## Runs", ""]
    md += _md_table(("run", "loading", "specimen", "weak", "peak σ_a", "ε_a at peak",
                     "final σ_a", "max ε_q", "max/median", "band dip", "to minor", "completed"),
                    [(rr.run.label, rr.run.test.upper(), rr.run.shape, "yes" if rr.run.weak else "no",
                      _kpa(rr.curve["peak"]), _pct(rr.curve["peak_strain"]),
                      _kpa(rr.curve["final"]),
                      f"{rr.stats['max']:.3f}" if rr.stats else "–",
                      f"{rr.stats['max_over_median']:.2f}" if rr.stats else "–",
                      _angle(rr.band, "dip"), _angle(rr.band, "angle_to_minor"),
                      "yes" if rr.run.completed else "no") for rr in reports])
    md += [""]
    for rr in reports:
        md += _run_section(rr)
    text = "\n".join(md).rstrip("\n") + "\n"
    (out / "report.md").write_text(text)
    (out / "report.html").write_text(markdown_to_html(text, out, title="Section 4 report"))
    if results_md:
        update_results_md(results_md, text, out)
    return {"report_md": out / "report.md", "report_html": out / "report.html",
            "figures": sorted(figdir.glob("*.png")), "reports": reports, "markdown": text,
            "references": refs_all}
