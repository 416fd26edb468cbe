"""What the verdict reads of one run: the quantities of interest (compression positive, as
the paper), the run's curves at the load-step ends and its last ε_q field with the band's
geometry, and what the run cost (Newton rounds, DEM steps, full-solve equivalents)."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

LOG_WORK = "log_work.json"
"""A run record's DEM work as its RVE log gave it (:func:`log_work`), the log left out."""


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
    log = log_work(folder)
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


def log_work(folder) -> dict | None:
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
    log = log_work(folder)
    return log["solve_equivalents"] if log else None


def _update_of(folder) -> str | None:
    """The run's ``rve.update`` as the scene it started with says (None without one)."""
    import tomllib
    from coupled.run_folder import stored_scene
    text = stored_scene(Path(folder))
    return tomllib.loads(text).get("rve", {}).get("update") if text else None


def median_range(rows: list[dict], key: str) -> dict | None:
    """{median, min, max} of ``key`` over the rows that have it (None if none has)."""
    v = [r[key] for r in rows if r.get(key) is not None]
    if not v:
        return None
    return {"median": float(np.median(v)), "min": float(np.min(v)), "max": float(np.max(v))}
