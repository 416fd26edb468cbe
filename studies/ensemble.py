"""The reference as a distribution: a perturbed ensemble of pure runs, and a verdict on a
candidate with measured error rates (docs/ensemble.md).

Past the peak the path of a coupled FEM×DEM run is chaotic: equally valid runs of the
reference scheme differ by several % of the peak. So a candidate (a faster scheme, a warm
start) is judged against an **ensemble**: K pure reference runs (``rve.update = "restore"``)
of the scene that differ only by a seeded perturbation that cannot matter physically: every
load step's first Newton iterate × (1 + 1e-3·ξ) per free DOF (ξ standard normal, seeded by
the member's number k; member 0 is the scene itself). The first iterate is free — only the
straight DEM solve at the converged increment commits — but a perturbed start ends Newton
elsewhere inside its tolerance (the numerical scatter, before the peak) and the DEM's chaos
grows any difference after it (measured per step: :func:`divergence`). As ICON's probtest and
CESM's ensemble consistency test do for weather and climate codes.

Quantities of interest (compression positive, as the paper): the σ_a and ε_v curves at the
load-step ends, before and after the ensemble's peak; the peak σ_a, the strain at the peak,
the post-peak mean σ_a; the ε_q field at the last step (pointwise RMS) and its max, the band
angle and band width (studies/report/analysis.fit_band). Each is a **deviation** of a run from
the ensemble mean: a signed scalar, or the RMS of a curve's or field's pointwise deviation.

The verdict, per quantity: the members' leave-one-out deviations d_i (member i from the mean
of the others) estimate the path scatter σ̂ (σ̂² = mean d_i² / (1 + 1/(K−1))); a run
exchangeable with the members deviates from the K-member mean with variance σ²(1 + 1/K), so
its tolerance is the prediction bound ``T = t_{K−1, 1−α/2} · σ̂ · √(1 + 1/K)`` (Student's t,
α = 0.01). Quantised quantities add their resolution (the strain at the peak: a step's
strain, Δ²/12). A candidate passes when every |deviation| ≤ T; its distance is |dev|/T, and the
verdict names the worst. A quantity whose members do not diverge (σ̂ below 1e-6 of its scale)
makes the ensemble degenerate: refused, never used as a zero band.
"""
from __future__ import annotations

import json
import math
import shutil
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

PERTURBATION = 1e-3
"""Relative size of the members' perturbation of each step's first Newton iterate."""
ALPHA = 0.01
"""Two-sided level of each quantity's prediction bound (fixed before any candidate)."""
DEGENERATE = 1e-6
"""σ̂ below this fraction of a quantity's scale: the members did not diverge."""
MIN_MEMBERS = 4
"""Fewest members of an ensemble (its leave-one-out check judges each against 3)."""


class DegenerateEnsemble(ValueError):
    """Members that do not diverge: no tolerance can be measured from them."""


# ------------------------------------------------------------------------------ members
def member_overrides(scene, k: int, size: float = PERTURBATION) -> dict:
    """What member k changes: the reference scheme, and for k ≥ 1 every step's first Newton
    iterate perturbed by a relative ``size``·ξ per free DOF, seeded by k (member 0 is the
    scene itself)."""
    change = {"rve.update": "restore", "solver.perturbation": 0.0, "solver.perturbation_seed": 0}
    if k:
        change.update({"solver.perturbation": float(size), "solver.perturbation_seed": int(k)})
    return change


def member_name(k: int) -> str:
    return f"member-{k:02d}"


def run_members(scene_path, out, ks, overrides: dict | None = None, log=print, provide=None,
                prefix: str = "", size: float = PERTURBATION,
                archive: Path | None = None) -> dict[str, Path]:
    """Run members ``ks`` of the scene into ``out/member-KK`` (a finished one is kept, an
    interrupted one resumed from its checkpoint); {name: folder}. ``archive``: the folder
    each finished member's record is copied to (:func:`archive_run`)."""
    from coupled.scene import load_scene
    base = load_scene(scene_path, overrides or {})
    return {member_name(k): run_one(scene_path, out / member_name(k),
                                    {**(overrides or {}), **member_overrides(base, k, size)},
                                    log=log, provide=provide, label=prefix + member_name(k),
                                    archive=archive and Path(archive) / member_name(k))
            for k in ks}


def run_one(scene_path, folder: Path, overrides: dict, log=print, provide=None,
            label: str = "", predictor=None, archive: Path | None = None) -> Path:
    """One run of the scene with ``overrides`` into ``folder``: kept when finished, resumed
    when it has a checkpoint of the same scene, else started. ``predictor``: a warm start's
    model (coupled.run.run_scene); ``archive``: where its record goes once it is finished
    (:func:`archive_run`)."""
    from coupled.run import run_scene
    from coupled.scene import load_scene
    from rve_sampling.packing import packing_provider
    folder = Path(folder)
    summary = folder / "summary.json"
    scene = load_scene(scene_path, overrides)
    if archive:
        _refuse_another_archived_scene(Path(archive), scene)
    same = _same_scene(folder, scene)
    if same and _finished(folder):
        log(f"{label or folder.name}: finished, kept")
        if archive:
            archive_run(folder, archive)
        return folder
    resume = same and (folder / "checkpoint" / "state.npz").exists() and not summary.exists()
    log(f"{label or folder.name}: {'resuming' if resume else 'running'} "
        f"{', '.join(f'{k}={v}' for k, v in overrides.items())}")
    provide = provide or packing_provider(log=lambda m: None)
    folder.parent.mkdir(parents=True, exist_ok=True)   # kept_out/, power/, ... of the study
    s = run_scene(scene, folder, provide, resume=resume, overwrite=not resume,
                  predictor=predictor,
                  log=lambda m: log(f"  {label}: {m}") if m.startswith(("step", "run stopped"))
                  else None)
    if not s["completed"]:
        log(f"{label or folder.name}: did not complete ({s['failure']}); it is judged on the "
            "steps it has (a member must complete)")
    elif archive:
        archive_run(folder, archive)
    return folder


RECORD = ("scene.toml", "run.json", "summary.json", "results.nc")
"""What the verdict and the cost read of a finished run (results.nc holds its fields)."""
LOG_WORK = "log_work.json"
"""A run record's DEM work as its RVE log gave it (:func:`_log_work`), the log left out."""


def archive_run(folder, dest) -> Path | None:
    """A finished run's record copied to ``dest``: :data:`RECORD` and the DEM work of its RVE
    log (:data:`LOG_WORK`) — ~0.1–0.3 MB, where the log and the checkpoints take 10–50 MB —
    so an ensemble measured on one machine can be committed and judged against on another
    (:func:`seed_from_archive`). None (nothing copied) for a run that did not complete."""
    folder, dest = Path(folder), Path(dest)
    if not _finished(folder):
        return None
    dest.mkdir(parents=True, exist_ok=True)
    for name in RECORD:
        if (folder / name).exists() and (folder / name).resolve() != (dest / name).resolve():
            shutil.copy2(folder / name, dest / name)
    work = _log_work(folder)
    if work:
        (dest / LOG_WORK).write_text(json.dumps(work, indent=1) + "\n")
    return dest


def seed_from_archive(archive, out, log=print) -> list[Path]:
    """The archived run records missing from ``out`` copied into it, at the same relative
    paths: the study then keeps them as finished runs (when they are of its scene: run_one
    compares the stored scene) and runs only the rest. Returns the folders seeded."""
    archive, out = Path(archive), Path(out)
    seeded = []
    for summary in sorted(archive.rglob("summary.json")):
        rel = summary.parent.relative_to(archive)
        target = out / rel
        if (target / "summary.json").exists():
            continue
        target.mkdir(parents=True, exist_ok=True)
        for f in summary.parent.iterdir():
            if f.is_file():
                shutil.copy2(f, target / f.name)
        seeded.append(target)
    if seeded:
        log(f"{len(seeded)} finished run(s) taken from the archive {archive}: "
            + ", ".join(str(p.relative_to(out)) for p in seeded))
    return seeded


def _refuse_another_archived_scene(archived: Path, scene) -> None:
    """An archived finished run of another scene is never run again over: a command that
    differs from the archive's (a default changed since, a --set left out) would replace
    the archive's members one by one with runs of its own scene."""
    if not _finished(archived) or _same_scene(archived, scene):
        return
    from coupled.errors import UserError
    from coupled.run_folder import scene_differences
    differ = scene_differences((archived / "scene.toml").read_text(), scene.to_toml())
    raise UserError(f"{archived}: the archived run is of another scene than this command's: "
                    f"{'; '.join(differ) or 'the scene text differs'}",
                    "give the command the archive's scene (its command in the archive's "
                    "README, with each --set), or another --archive")


def _finished(folder: Path) -> bool:
    """The folder holds a run that completed its load steps (its summary says so)."""
    summary = Path(folder) / "summary.json"
    return summary.exists() and bool(json.loads(summary.read_text()).get("completed"))


def _same_scene(folder: Path, scene) -> bool:
    """The folder's run is of ``scene``: its stored scene, read by today's code (keys added
    since take their defaults, which keep the old behaviour), is the same text."""
    from coupled.run_folder import read_today
    stored = folder / "scene.toml"
    return stored.exists() and read_today(stored.read_text()) == scene.to_toml()


# ------------------------------------------------------------------ quantities of a run
@dataclass
class RunQuantities:
    """What the verdict reads of one run: curves at the load-step ends and the last ε_q field."""

    folder: str
    strain: np.ndarray        # |ε_a| at the end of load steps 1..N
    sigma_a: np.ndarray       # nominal axial stress, Pa, compression +
    eps_v: np.ndarray         # volumetric strain, compression +
    step_size: np.ndarray     # |Δε_a| of each load step
    eps_q: np.ndarray | None  # ε_q at the Gauss points, last step
    band: dict | None         # band_geometry of that field: angle, width, their resolution


def read_quantities(folder) -> RunQuantities:
    from studies.report.runs import load_run
    run = load_run(folder)
    r = run.res
    step = np.asarray(r["step"])
    ends = np.array([np.flatnonzero(step == s)[-1] for s in np.unique(step[step > 0])], int)
    strain = np.abs(np.asarray(r["axial_strain"])[ends])
    eq, band = None, None
    if run.has_fields and run.field("eps_q") is not None and run.out_steps[-1] == step.max():
        eq = np.asarray(run.field("eps_q"), float)
        band = band_geometry(run.gauss_xyz(0), eq, run.test)
    return RunQuantities(str(folder), strain, np.asarray(r["axial_stress"])[ends],
                         np.asarray(r["volumetric_strain"])[ends],
                         np.diff(np.concatenate([[0.0], strain])), eq, band)


def band_geometry(xyz, eps_q, test: str) -> dict:
    """The band's angle to the minor principal stress and its width (fit_band on the last ε_q
    field), and what one Gauss point more or less in the band changes them by
    (``angle_step``, ``width_step``: half the difference between the fits to one point more
    and one fewer): the resolution the mesh gives them."""
    from studies.report.analysis import fit_band

    def fitted(points=None):
        fit = fit_band(xyz, eps_q, test, points=points)
        lam = _band_thickness_variance(xyz, eps_q, fit)
        return fit["n_points"], fit["angle_to_minor"], math.sqrt(12 * lam)
    n, angle, width = fitted()
    steps = (float("nan"), float("nan"))
    if 5 <= n < len(eps_q):
        (_, a0, w0), (_, a1, w1) = fitted(n - 1), fitted(n + 1)
        steps = (abs(a1 - a0) / 2, abs(w1 - w0) / 2)
    return {"angle": angle, "width": width, "angle_step": steps[0], "width_step": steps[1]}


def _band_thickness_variance(xyz, eps_q, fit) -> float:
    """ε_q-weighted variance of the band points' distance to the fitted plane (a uniform slab
    of width w has w²/12)."""
    sel = fit["selected"]   # the points fit_band made the plane from
    if sel.sum() < 4:
        return float("nan")
    d = (xyz[sel] - fit["centre"]) @ fit["normal"]
    w = eps_q[sel]
    return float((w * d * d).sum() / w.sum())


# ------------------------------------------------------------------------ the quantities
@dataclass(frozen=True)
class Quantity:
    """One quantity of interest: ``name``, its unit for reading, a scale that makes its
    deviation readable, and whether it is quantised (its resolution squared / 12 is added)."""

    name: str
    label: str
    unit: str
    continuous: bool = True


QUANTITIES = (
    Quantity("sigma_a_pre", "σ_a curve, pre-peak (RMS)", "% of peak"),
    Quantity("sigma_a_post", "σ_a curve, post-peak (RMS)", "% of peak"),
    Quantity("eps_v_pre", "ε_v curve, pre-peak (RMS)", "% strain"),
    Quantity("eps_v_post", "ε_v curve, post-peak (RMS)", "% strain"),
    Quantity("peak", "peak σ_a", "% of peak"),
    Quantity("peak_strain", "strain at the peak", "% strain", continuous=False),
    Quantity("post_mean", "post-peak mean σ_a", "% of peak"),
    Quantity("eps_q_field", "ε_q field, last step (RMS pointwise)", "% of max ε_q"),
    Quantity("eps_q_max", "max ε_q, last step", "% of max ε_q"),
    Quantity("band_angle", "band angle to the minor principal stress", "degrees",
             continuous=False),
    Quantity("band_width", "band width", "m", continuous=False),
)
COMPLETED = Quantity("completed", "load steps completed (a run that stops early fails)",
                     "steps missing", continuous=False)
BY_NAME = {q.name: q for q in (*QUANTITIES, COMPLETED)}


@dataclass
class Reference:
    """The ensemble's means a deviation is measured from (K members or K−1 of them)."""

    strain: np.ndarray
    sigma_a: np.ndarray
    eps_v: np.ndarray
    peak_index: int           # load step (0-based) of the mean curve's peak
    peak: float
    eps_q: np.ndarray | None
    eps_q_max: float | None
    band_angle: float | None
    band_width: float | None


def reference_of(runs: list[RunQuantities]) -> Reference:
    strain = runs[0].strain
    for r in runs[1:]:
        if r.strain.shape != strain.shape or not np.allclose(r.strain, strain, rtol=1e-9,
                                                              atol=1e-12):
            raise ValueError(f"ensemble members {runs[0].folder} and {r.folder} have other "
                             "load steps: members run the same scene")
    sig = np.mean([r.sigma_a for r in runs], axis=0)
    eqs = [r.eps_q for r in runs if r.eps_q is not None]
    bands = [r.band for r in runs if r.band is not None]
    i = int(np.argmax(sig))

    def mean_of(key):
        v = [b[key] for b in bands]
        return float(np.mean(v)) if len(bands) == len(runs) and np.isfinite(v).all() else None
    eq = np.mean(eqs, axis=0) if len(eqs) == len(runs) else None
    return Reference(strain, sig, np.mean([r.eps_v for r in runs], axis=0), i, float(sig[i]),
                     eq, float(eq.max()) if eq is not None else None,
                     mean_of("angle"), mean_of("width"))


def deviations(run: RunQuantities, ref: Reference) -> dict[str, float]:
    """Each quantity's deviation of ``run`` from ``ref`` (signed for scalars, RMS ≥ 0 for
    curves and fields), in the units of QUANTITIES; absent ones are left out."""
    sig = np.interp(ref.strain, run.strain, run.sigma_a)
    ev = np.interp(ref.strain, run.strain, run.eps_v)
    p = ref.peak_index
    pre, post = slice(0, p + 1), slice(p + 1, None)
    pc = 100 / ref.peak   # σ_a in % of the ensemble's peak

    def rms(x):
        return float(np.sqrt(np.mean(np.square(x)))) if len(x) else None
    # the peak as the members' is read: at the ensemble's strains, so a run with finer load
    # steps is not credited with a maximum between them (same steps: its own points; a run
    # that stops short is not judged on its curves: judge_quantities)
    i = int(np.argmax(sig))
    out = {
        "sigma_a_pre": pc * rms((sig - ref.sigma_a)[pre]),
        "eps_v_pre": 100 * rms((ev - ref.eps_v)[pre]),
        "peak": pc * (float(sig[i]) - ref.peak),
        "peak_strain": 100 * (float(ref.strain[i]) - float(ref.strain[p])),
    }
    if len(ref.strain[post]):
        out["sigma_a_post"] = pc * rms((sig - ref.sigma_a)[post])
        out["eps_v_post"] = 100 * rms((ev - ref.eps_v)[post])
        out["post_mean"] = pc * (float(np.mean(sig[post])) - float(np.mean(ref.sigma_a[post])))
    if ref.eps_q is not None and run.eps_q is not None and run.eps_q.shape == ref.eps_q.shape:
        eq = 100 / ref.eps_q_max
        out["eps_q_field"] = eq * rms(run.eps_q - ref.eps_q)
        out["eps_q_max"] = eq * (float(run.eps_q.max()) - ref.eps_q_max)
        if (run.band is not None and ref.band_angle is not None and ref.band_width is not None
                and np.isfinite([run.band["angle"], run.band["width"]]).all()):
            out["band_angle"] = run.band["angle"] - ref.band_angle
            out["band_width"] = run.band["width"] - ref.band_width
    return out


BAND_STEP = {"band_angle": "angle_step", "band_width": "width_step"}
"""The band quantities' resolution keys in band_geometry's dict."""


def resolution(name: str, runs: list[RunQuantities], ref: Reference) -> float:
    """The quantisation step of a quantity (0: continuous): the strain at the peak is known
    to a load step; the band's angle and width to what one Gauss point more or less in the
    band changes (band_geometry; the members' mean)."""
    if name == "peak_strain":
        return 100 * float(runs[0].step_size[ref.peak_index])
    if name in BAND_STEP:
        steps = [r.band[BAND_STEP[name]] for r in runs if r.band is not None]
        steps = [x for x in steps if np.isfinite(x)]
        return float(np.mean(steps)) if steps else 0.0
    return 0.0


# ----------------------------------------------------------------------------- ensemble
@dataclass
class Tolerance:
    name: str
    sigma: float        # σ̂: the path scatter of the quantity
    bound: float        # T: the prediction bound of a run exchangeable with the members
    loo: list           # the members' leave-one-out deviations


def tolerances(runs: list[RunQuantities], refuse_degenerate: bool = True,
               minimum: int = MIN_MEMBERS) -> dict[str, Tolerance]:
    """Each quantity's σ̂ and bound T from the members' leave-one-out deviations."""
    k = len(runs)
    if k < minimum:
        raise ValueError(f"an ensemble needs at least {minimum} members, got {k}")
    from scipy.stats import t as student
    ref = reference_of(runs)
    loo = [deviations(r, reference_of(runs[:i] + runs[i + 1:])) for i, r in enumerate(runs)]
    c = float(student.ppf(1 - ALPHA / 2, k - 1))
    out, flat = {}, []
    for q in QUANTITIES:
        d = [x[q.name] for x in loo if q.name in x]
        if len(d) < k:
            continue
        var = float(np.mean(np.square(d))) / (1 + 1 / (k - 1))
        sigma = math.sqrt(var + resolution(q.name, runs, ref) ** 2 / 12)
        scale = _scale(q, ref)
        if q.continuous and sigma <= DEGENERATE * scale:
            flat.append(f"{q.label}: σ̂ = {sigma:.3g} {q.unit}")
        out[q.name] = Tolerance(q.name, sigma, c * sigma * math.sqrt(1 + 1 / k), d)
    if flat and refuse_degenerate:
        raise DegenerateEnsemble(
            f"the {k} members did not diverge ({'; '.join(flat)}): their perturbation "
            f"found no path scatter to measure a tolerance from — a zero band "
            "would fail every other run; run more steps (past the peak) or use another scene")
    return out


def _scale(q: Quantity, ref: Reference) -> float:
    """What 'large' is for a quantity in its unit (for the degeneracy test only): the whole
    peak, the whole max ε_q, the largest |ε_v| of the mean curve."""
    if q.unit == "% strain":
        return 100 * float(np.max(np.abs(ref.eps_v))) + 1e-30
    return 100.0 if q.unit.startswith("% of") else 1.0


@dataclass
class Ensemble:
    """A measured ensemble: its members' folders, the tolerances and the cost distribution."""

    scene: str
    members: dict                 # name -> folder
    tolerance: dict               # quantity -> Tolerance (as dict)
    divergence: list              # per load step: spread of σ_a (std / peak, %)
    costs: dict                   # name -> run_cost
    overrides: dict = field(default_factory=dict)
    perturbation: float = PERTURBATION   # the members' first-iterate perturbation

    @classmethod
    def measure(cls, scene, members: dict, overrides=None,
                perturbation: float = PERTURBATION) -> "Ensemble":
        costs = {n: run_cost(f) for n, f in members.items()}
        stopped = [n for n, c in costs.items() if not c["completed"]]
        if stopped:
            raise ValueError(f"ensemble members {', '.join(stopped)} did not complete their "
                             "load steps: members are finished reference runs (smaller load "
                             "steps, or more solver.max_cuts)")
        runs = [read_quantities(f) for f in members.values()]
        tol = tolerances(runs)
        return cls(str(scene), {n: str(f) for n, f in members.items()},
                   {n: asdict(t) for n, t in tol.items()}, divergence(runs), costs,
                   dict(overrides or {}), float(perturbation))

    @cached_property
    def _runs(self) -> list[RunQuantities]:
        return [read_quantities(f) for f in self.members.values()]

    def runs(self) -> list[RunQuantities]:
        """The members' quantities (read once)."""
        return self._runs

    def save(self, folder) -> Path:
        p = Path(folder) / "ensemble.json"
        p.write_text(json.dumps(asdict(self), indent=1, default=_json))
        return p

    @classmethod
    def load(cls, folder) -> "Ensemble":
        from coupled.errors import UserError
        p = Path(folder) / "ensemble.json"
        if not p.exists():
            raise UserError(f"{folder}: no ensemble.json", "make one with femxdem ensemble")
        d = json.loads(p.read_text())
        # members live in the ensemble's folder: found there by name, wherever it moved
        d["members"] = {n: str(Path(folder) / Path(f).name) for n, f in d["members"].items()}
        d.setdefault("perturbation", 1e-3)   # the only size before it was stored
        if any("solve_equivalents" not in c for c in d["costs"].values()):
            # saved before the log-based equivalents: costs read again from the members
            d["costs"] = {n: run_cost(f) for n, f in d["members"].items()}
        return cls(**d)

    def cost_summary(self) -> dict:
        """Median and range over the members of rounds per step, DEM steps, cut steps."""
        costs = list(self.costs.values())
        out = {key: median_range(costs, key)
               for key in ("rounds_per_step", "dem_steps", "cut_steps",
                           "solve_equivalents_per_step", "solve_equivalents")}
        return {k: v for k, v in out.items() if v is not None}


def median_range(rows: list[dict], key: str) -> dict | None:
    """{median, min, max} of ``key`` over the rows that have it (None if none has)."""
    v = [r[key] for r in rows if r.get(key) is not None]
    if not v:
        return None
    return {"median": float(np.median(v)), "min": float(np.min(v)), "max": float(np.max(v))}


def _json(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return str(x)


def divergence(runs: list[RunQuantities]) -> list[float]:
    """Per load step, the members' σ_a spread (standard deviation, % of the mean peak)."""
    sig = np.array([r.sigma_a for r in runs])
    return list(100 * sig.std(axis=0, ddof=1) / sig.mean(axis=0).max())


def run_cost(folder, quantities: RunQuantities | None = None,
             per_steps: int | None = None) -> dict:
    """What a run cost: Newton rounds per load step, DEM steps and solves, cut steps,
    full-solve equivalents per step (DEM steps over one straight solve's, when the run
    records it). The DEM work is read from the RVE log where there is one: it holds every
    solve of the committed path, also of a run resumed by code whose summary counted only
    the work after the resume. ``quantities``: the run's, if read already. ``per_steps``:
    the load steps its rounds are counted over (a candidate with finer steps: the
    ensemble's, so that its rounds per step compare with the members'; default its own)."""
    s = json.loads((Path(folder) / "summary.json").read_text())
    q = quantities or read_quantities(folder)
    n = max(1, len(q.strain))
    steps = s.get("steps") or n
    log = _log_work(folder)
    return {"rounds": s["trials_total"], "rounds_per_step": s["trials_total"] / (per_steps or n),
            "dem_steps": log["dem_steps"] if log else s["dem_steps"],
            "dem_solves": log["dem_solves"] if log else s["dem_solves"],
            "worker_seconds": s["time_breakdown"]["dem"],
            "cut_steps": int(s.get("cut_steps", s["committed_substeps"] - n)),
            "completed": bool(s["completed"]),
            "load_steps": int(steps),
            "solve_equivalents_per_step": s.get("solve_equivalents_per_step"),
            "solve_equivalents": log["solve_equivalents"] if log else None,
            "failed_attempt_rounds": s.get("failed_attempt_rounds")}


def _log_work(folder) -> dict | None:
    """The DEM work in a run's RVE log: its solves, their DEM steps, and those over the DEM
    steps of its committed solves (each a straight solve of its committed increment: the
    floor of one solve per point and step; None for incremental updates, whose commits are
    corrections) — so runs of any code version compare. Without a log, an archived record's
    :data:`LOG_WORK`; None without either."""
    from data_schema import read_records
    log = Path(folder) / "rve_log.h5"
    if not log.exists():
        kept = Path(folder) / LOG_WORK   # an archived record (archive_run)
        return json.loads(kept.read_text()) if kept.exists() else None
    rec = read_records(log, ["committed", "dem_steps"])
    total = float(np.sum(rec["dem_steps"]))
    straight = float(np.sum(rec["dem_steps"][rec["committed"].astype(bool)]))
    eq = total / straight if straight and _update_of(folder) != "incremental" else None
    return {"dem_solves": int(len(rec["dem_steps"])), "dem_steps": int(total),
            "solve_equivalents": eq}


def solve_equivalents_of_log(folder) -> float | None:
    """The run's DEM steps over those of its committed solves, from its RVE log (None
    without a log, without DEM, or for incremental updates)."""
    log = _log_work(folder)
    return log["solve_equivalents"] if log else None


def _update_of(folder) -> str | None:
    """The run's ``rve.update`` as the scene it started with says (None without one)."""
    import tomllib
    from coupled.run_folder import stored_scene
    text = stored_scene(Path(folder))
    return tomllib.loads(text).get("rve", {}).get("update") if text else None


# ------------------------------------------------------------------------------ verdict
@dataclass
class Verdict:
    passed: bool
    worst: str                 # the quantity farthest out, in units of its tolerance
    distance: float            # |deviation| / T of the worst
    rows: list                 # per quantity: name, label, deviation, bound, distance
    cost: dict                 # cost ratios to the members' median, with their range

    def line(self) -> str:
        q = BY_NAME[self.worst]
        r = next(x for x in self.rows if x["name"] == self.worst)
        out = sum(x["distance"] > 1 for x in self.rows)
        return (f"{'PASS' if self.passed else 'FAIL'}: worst quantity {q.label}: "
                f"{r['deviation']:+.3g} {q.unit} = {self.distance:.2f} × its tolerance "
                f"({r['bound']:.3g} {q.unit}); {out} of {len(self.rows)} quantities outside "
                "the ensemble's tolerance")


def judge_quantities(cand: RunQuantities, runs: list[RunQuantities],
                     tol: dict[str, Tolerance]) -> list[dict]:
    ref = reference_of(runs)
    missing = int(np.sum(ref.strain > cand.strain.max() + 1e-12)) if len(cand.strain) else len(ref.strain)
    if missing:   # curves past its end would be extrapolated: the run is not judged on them
        return [{"name": COMPLETED.name, "label": COMPLETED.label, "unit": COMPLETED.unit,
                 "deviation": -missing, "bound": 0.0, "distance": math.inf}]
    dev = deviations(cand, ref)
    rows = []
    for q in QUANTITIES:
        if q.name in tol and q.name in dev:
            t = tol[q.name]
            rows.append({"name": q.name, "label": q.label, "unit": q.unit,
                         "deviation": dev[q.name], "bound": t.bound,
                         "distance": _distance(dev[q.name], t.bound)})
    return rows


def _distance(deviation: float, bound: float) -> float:
    if bound > 0:
        return abs(deviation) / bound
    return 0.0 if deviation == 0 else math.inf


def judge(candidate, ens: Ensemble, quantities: RunQuantities | None = None) -> Verdict:
    """The candidate run folder against the ensemble: PASS when every quantity is within
    its tolerance; the cost as ratios to the members' median. ``quantities``: the
    candidate's, if read already."""
    tol = {n: Tolerance(**t) for n, t in ens.tolerance.items()}
    cand = quantities or read_quantities(candidate)
    rows = judge_quantities(cand, ens.runs(), tol)
    missing = sorted(set(tol) - {r["name"] for r in rows})
    if missing and rows[0]["name"] != COMPLETED.name:
        from coupled.errors import UserError
        raise UserError(f"{candidate}: cannot be judged on {', '.join(missing)} (the run is "
                        "shorter than the ensemble's, or has no ε_q field at its last step)",
                        "judge a finished run of the ensemble's scene and outputs")
    worst = max(rows, key=lambda r: r["distance"])
    per = min(len(ens.runs()[0].strain), len(cand.strain))
    return Verdict(all(r["distance"] <= 1 for r in rows), worst["name"], worst["distance"],
                   rows, cost_ratio(run_cost(candidate, cand, per), ens))


def cost_ratio(cost: dict, ens: Ensemble) -> dict:
    """The candidate's cost over the members' median, and over their max and min (its
    spread); where the members' median is 0 (cut steps, often) only the value."""
    out = {}
    for key, m in ens.cost_summary().items():
        if cost.get(key) is None:
            continue
        out[key] = {"value": cost[key], "ratio": cost[key] / m["median"] if m["median"] else None,
                    "low": cost[key] / m["max"] if m["max"] else None,
                    "high": cost[key] / m["min"] if m["min"] else None}
    return out


def leave_one_out(ens: Ensemble) -> list[tuple[str, Verdict]]:
    """Each member judged against the others (K−1 members, their own tolerances): the
    false-fail check that needs no extra run."""
    runs = ens.runs()
    names = list(ens.members)
    out = []
    for i, name in enumerate(names):
        rows, worst = judge_against(runs[i], runs[:i] + runs[i + 1:])
        out.append((name, Verdict(all(r["distance"] <= 1 for r in rows), worst["name"],
                                  worst["distance"], rows, cost_ratio(ens.costs[name], ens))))
    return out


def judge_against(cand: RunQuantities, others: list[RunQuantities],
                  tol: dict[str, Tolerance] | None = None) -> tuple[list[dict], dict]:
    """``cand`` judged against ``others``: its rows and the worst row. ``tol``: the others'
    tolerances if measured already, else their own as the leave-one-out check measures
    them (no refusal of a degenerate quantity; three runs are enough)."""
    if tol is None:
        tol = tolerances(others, refuse_degenerate=False, minimum=MIN_MEMBERS - 1)
    rows = judge_quantities(cand, others, tol)
    return rows, max(rows, key=lambda r: r["distance"])


# ------------------------------------------------------------------------------- tables
def tolerance_table(ens: Ensemble) -> list[str]:
    rows = ["| quantity | σ̂ (path scatter) | tolerance T | members' leave-one-out deviations |",
            "|---|---|---|---|"]
    for q in QUANTITIES:
        t = ens.tolerance.get(q.name)
        if t:
            rows.append(f"| {q.label} | {t['sigma']:.3g} {q.unit} | {t['bound']:.3g} {q.unit} | "
                        + ", ".join(f"{d:+.3g}" for d in t["loo"]) + " |")
    return rows


def divergence_line(ens: Ensemble) -> str:
    return ("members' σ_a spread per load step (std, % of the peak): "
            + " ".join(f"{d:.2g}" for d in ens.divergence))


def cost_lines(ens: Ensemble) -> list[str]:
    out = []
    for key, m in ens.cost_summary().items():
        out.append(f"{key}: median {m['median']:.4g} (range {m['min']:.4g}–{m['max']:.4g}) "
                   f"over {len(ens.costs)} members")
    return out


def ratio_text(cost: dict, key: str) -> str:
    """A cost ratio to the members' median with its spread (to their largest and smallest
    value): ``0.91 (0.86–1.02)``; '–' when the median is 0 (no ratio)."""
    c = cost.get(key)
    if not c or c["ratio"] is None:
        return "–"
    spread = "" if c["low"] is None or c["high"] is None else \
        f" ({c['low']:.2f}–{c['high']:.2f})"
    return f"{c['ratio']:.2f}{spread}"


def verdict_table(named: list[tuple[str, Verdict]]) -> list[str]:
    """One row per judged run: the verdict, its worst quantity, and its cost (rounds per
    load step, DEM steps and full-solve equivalents as ratios to the members' median with
    the range over the members, cut steps)."""
    rows = ["| run | verdict | worst quantity | distance (× tolerance) | rounds / step | "
            "vs median | DEM steps vs median | full-solve equivalents vs median | cut steps |",
            "|---|---|---|---|---|---|---|---|---|"]
    for name, v in named:
        r, cut = v.cost.get("rounds_per_step"), v.cost.get("cut_steps")
        rounds = f"{r['value']:.1f}" if r else "–"
        rows.append(f"| {name} | {'PASS' if v.passed else 'FAIL'} | {BY_NAME[v.worst].label} | "
                    f"{v.distance:.2f} | {rounds} | "
                    f"{ratio_text(v.cost, 'rounds_per_step')} | {ratio_text(v.cost, 'dem_steps')} | "
                    f"{ratio_text(v.cost, 'solve_equivalents')} | "
                    f"{cut['value'] if cut else '–'} |")
    return rows


# -------------------------------------------------------------------------------- study
CHECKS = {
    # path variants that should not matter: judged as candidates (exchangeability), never
    # members; a FAIL among them is a false fail of the verdict
    "predictor-tangent": lambda sc: {"solver.predictor": "tangent"
                                     if sc.solver.predictor != "tangent" else "extrapolate"},
    "rtol_force-x29of30": lambda sc: {"solver.rtol_force": sc.solver.rtol_force * 29 / 30},
    "anderson-1": lambda sc: {"solver.anderson": sc.solver.anderson - 1
                              if sc.solver.anderson > 1 else 2},
    "serialized": lambda sc: {"parallel.transport": "serialized"},
}
POWER = {
    # physics changes the verdict must fail, smallest first (the packing stays the same:
    # rve.pressure, not loading.confining, sets its consolidation), and the incremental
    # scheme's known bias
    "confining-1%": lambda sc: {"loading.confining": sc.loading.confining * 0.99},
    "confining-2%": lambda sc: {"loading.confining": sc.loading.confining * 0.98},
    "confining-3%": lambda sc: {"loading.confining": sc.loading.confining * 0.97},
    "confining-5%": lambda sc: {"loading.confining": sc.loading.confining * 0.95},
    "incremental": lambda sc: {"rve.update": "incremental"},
}


VARIANTS = {
    # what the project built to be cheaper than the reference solver: re-judged unchanged
    "rtol_force-0.1": lambda sc: {"solver.rtol_force": 0.1},
    "rtol_force-0.05": lambda sc: {"solver.rtol_force": 0.05},
    # (secant-iterate, noise-aware and secant-iterate+noise were judged and their keys
    # retired on 2026-12-24: coupled.scene.RETIRED; their archived runs are text in the
    # reports that judged them)
    # every load step in two committed halves: a restore round's DEM steps scale with the
    # increment, and a smaller increment needs fewer rounds (the bench members' cut steps: 3-4
    # rounds per half against 6-12 per whole step)
    "substeps-2": lambda sc: {"solver.substeps": 2 * sc.solver.substeps},
    # a cut's sub-step size kept for the later load steps: the same committed sub-steps
    # after a cut, without the failed attempts at the whole step
    "keep-cut": lambda sc: {"solver.keep_cut": True},
}


def study(scene_path, out, members: int = 6, extra: int = 2, overrides: dict | None = None,
          checks: bool = False, power: bool = False, variants: bool = False,
          realizations: int = 0, only: list[str] | None = None,
          perturbation: float = PERTURBATION, archive=None,
          log=print) -> tuple[Ensemble, list[str]]:
    """Members, kept-out members and the chosen candidates of a scene, run (resumably) into
    ``out``; the ensemble measured from the members; every candidate judged (``only``: of
    the chosen tables' runs, these names). ``archive``: a folder of run records that seeds
    ``out`` first and takes each run's record as it finishes (:func:`archive_run`), so the
    study goes on across machines. Returns the ensemble and the report's markdown lines
    (also ``out/ensemble.md``)."""
    from coupled.errors import UserError
    from coupled.scene import load_scene
    if members < MIN_MEMBERS:
        raise ValueError(f"--members must be at least {MIN_MEMBERS}, got {members}")
    chosen_tables = [t for on, t in ((power, POWER), (checks, CHECKS), (variants, VARIANTS)) if on]
    known = [n for t in chosen_tables for n in t]
    unknown = sorted(set(only or ()) - set(known))
    if unknown:
        raise UserError(f"--only: {', '.join(unknown)} is not a run of the chosen tables",
                        f"allowed: {', '.join(known) or 'none (choose --checks, --power or --variants)'}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    overrides = dict(overrides or {})
    base = load_scene(scene_path, overrides)
    if archive:
        seed_from_archive(archive, out, log=log)

    def kept(*parts):
        return archive and Path(archive).joinpath(*parts)

    ran = run_members(scene_path, out, range(members), overrides, log=log, size=perturbation,
                      archive=kept())
    ens = Ensemble.measure(scene_path, ran, overrides, perturbation)
    ens.save(out)
    if archive:   # the archive is an ensemble folder itself: femxdem compare --ensemble ARCHIVE
        ens.save(archive)
    judged = [(f"{n} (left out)", v) for n, v in leave_one_out(ens)]
    kept_out = run_members(scene_path, out / "kept_out", range(members, members + extra),
                           overrides, log=log, prefix="kept-out ", size=perturbation,
                           archive=kept("kept_out"))
    candidates = [(f"{n} (kept out)", f) for n, f in kept_out.items()]
    ref = {**overrides, "rve.update": "restore"}
    for chosen, table, what in ((power, POWER, "power"), (checks, CHECKS, "check"),
                                (variants, VARIANTS, "variant")):
        for name, change in (table.items() if chosen else ()):
            if only and name not in only:
                continue
            f = run_one(scene_path, out / what / name, {**ref, **change(base)}, log=log,
                        label=f"{what} {name}", archive=kept(what, name))
            candidates.append((f"{name} ({what})", f))
    for k in range(1, realizations + 1):
        name = f"seed+{k}"
        f = run_one(scene_path, out / "realization" / name,
                    {**ref, "rve.seed": base.rve.seed + k}, log=log, label=f"realization {name}",
                    archive=kept("realization", name))
        candidates.append((f"{name} (other packing: physics scatter)", f))
    judged += [(n, judge(f, ens)) for n, f in candidates]
    lines = report_lines(ens, judged)
    (out / "ensemble.md").write_text("\n".join(lines) + "\n")
    if archive:
        shutil.copy2(out / "ensemble.md", Path(archive) / "ensemble.md")
    return ens, lines


def report_lines(ens: Ensemble, judged: list[tuple[str, Verdict]]) -> list[str]:
    fails = [n for n, v in judged if not v.passed and ("left out" in n or "kept out" in n
                                                        or "(check)" in n)]
    exchangeable = [n for n, _ in judged if "left out" in n or "kept out" in n or "(check)" in n]
    lines = [f"# Ensemble of {ens.scene}" + (f" ({', '.join(f'{k}={v}' for k, v in ens.overrides.items())})"
                                            if ens.overrides else ""),
             "", f"{len(ens.members)} members: member 0 the scene, member k every step's first "
             f"Newton iterate × (1 + {ens.perturbation:g}·ξ) per free DOF, ξ seeded by k",
             "", divergence_line(ens), "", *tolerance_table(ens), "", *cost_lines(ens), "",
             *verdict_table(judged), "",
             f"false fails: {len(fails)} of {len(exchangeable)} runs that should pass"
             + (f" ({', '.join(fails)})" if fails else "")]
    power = [(n, v) for n, v in judged if "(power)" in n]
    if power:
        caught = [n.split(" (")[0] for n, v in power if not v.passed]
        missed = [n.split(" (")[0] for n, v in power if v.passed]
        lines += ["", f"power: FAILED (detected) {', '.join(caught) or 'none'}; passed (not "
                  f"detected) {', '.join(missed) or 'none'}"]
    return lines
