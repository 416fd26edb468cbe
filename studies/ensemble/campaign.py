"""The ensemble study (``femxdem ensemble``): members, kept-out members and the chosen
candidates of a scene run (resumably, through an archive across machines), the ensemble
measured, every candidate judged, the report written."""
from __future__ import annotations

import shutil
from pathlib import Path

from .candidates import CHECKS, POWER, VARIANTS
from .members import PERTURBATION, first_steps, run_members, run_one, seed_from_archive
from .tables import report_lines
from .tolerance import MIN_MEMBERS, Ensemble
from .verdict import judge, leave_one_out


def study_overrides(scene_path, overrides: dict | None = None, steps: int = 0) -> dict:
    """The overrides of a study's every run: ``overrides``, the scene's first ``steps`` load
    steps (0: all), restart checkpoints every 5 steps (members resume after a stop), and no
    figures or VTK unless ``overrides`` asks for them."""
    from coupled.scene import load_scene
    out = dict(overrides or {})
    if steps:
        out.update(first_steps(load_scene(scene_path, out), steps))
    out["outputs.checkpoint_every"] = 5
    out.setdefault("outputs.figures", False)
    out.setdefault("outputs.vtk", False)
    return out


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
