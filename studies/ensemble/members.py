"""An ensemble's members and other runs of its study: what a member changes of the scene,
running (kept when finished, resumed from a checkpoint, else started), archiving a finished
run's record and seeding a study's folder from an archive (docs/ensemble.md, "An ensemble
that outlives the machine")."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from .quantities import LOG_WORK, log_work

PERTURBATION = 1e-3
"""Relative size of the members' perturbation of each step's first Newton iterate."""


def first_steps(base, steps: int) -> dict:
    """Overrides for a benchmark or an ensemble: the scene's first ``steps`` load steps (0: all)
    with the same increment size, and no figures, VTK or restart checkpoints."""
    return {**base.first_steps_loading(steps),
            "outputs.figures": False, "outputs.vtk": False, "outputs.checkpoint_every": 0}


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
    same = same_scene(folder, scene)
    if same and finished(folder):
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


def archive_run(folder, dest) -> Path | None:
    """A finished run's record copied to ``dest``: :data:`RECORD` and the DEM work of its RVE
    log (:data:`LOG_WORK`) — ~0.1–0.3 MB, where the log and the checkpoints take 10–50 MB —
    so an ensemble measured on one machine can be committed and judged against on another
    (:func:`seed_from_archive`). None (nothing copied) for a run that did not complete."""
    folder, dest = Path(folder), Path(dest)
    if not finished(folder):
        return None
    dest.mkdir(parents=True, exist_ok=True)
    for name in RECORD:
        if (folder / name).exists() and (folder / name).resolve() != (dest / name).resolve():
            shutil.copy2(folder / name, dest / name)
    work = log_work(folder)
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
    if not finished(archived) or same_scene(archived, scene):
        return
    from coupled.errors import UserError
    from coupled.run_folder import scene_differences
    differ = scene_differences((archived / "scene.toml").read_text(), scene.to_toml())
    raise UserError(f"{archived}: the archived run is of another scene than this command's: "
                    f"{'; '.join(differ) or 'the scene text differs'}",
                    "give the command the archive's scene (its command in the archive's "
                    "README, with each --set), or another --archive")


def finished(folder: Path) -> bool:
    """The folder holds a run that completed its load steps (its summary says so)."""
    summary = Path(folder) / "summary.json"
    return summary.exists() and bool(json.loads(summary.read_text()).get("completed"))


def same_scene(folder: Path, scene) -> bool:
    """The folder's run is of ``scene``: its stored scene, read by today's code (keys added
    since take their defaults, which keep the old behaviour), is the same text."""
    from coupled.run_folder import read_today
    stored = folder / "scene.toml"
    return stored.exists() and read_today(stored.read_text()) == scene.to_toml()
