"""One localization run: projected, run (resumably), measured, and its record archived.

The run goes through :func:`studies.ensemble.run_one` (kept when finished, resumed from its
checkpoint when interrupted, refused over an archived record of another scene), the record
through :func:`studies.ensemble.archive_run` plus what this study adds: the run's PNG figures
(``figures/``: its own contours and the study's plane contours), ``localization.json`` and
``localization.md`` (the measurement and the theories) and the pure-RVE element test the
theories come from (``rve_reference/<path>/``, ~100 kB). Never the RVE log, the checkpoints or
the VTK files.
"""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from coupled.errors import UserError

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
SCENES = REPO / "studies" / "scenes" / "localization"
RECORDS = HERE / "records"
RUNS = Path("runs") / "localization"
RECORD_EXTRA = ("localization.json", "localization.md")


def scene_names() -> list[str]:
    return sorted(p.stem for p in SCENES.glob("*.toml"))


def scene_path(name: str) -> Path:
    p = SCENES / f"{name}.toml"
    if not p.exists():
        raise UserError(f"no localization scene {name!r} ({SCENES})",
                        f"one of: {', '.join(scene_names())}; or --scene PATH")
    return p


def projection_lines(scene_path, speed: float | None = None, log=print) -> list[str]:
    """The projected time of the scene at the measured (or given) DEM speed."""
    from coupled.resources import check_resources
    from coupled.scene import load_scene
    from .projection import measure_speed, project
    scene = load_scene(scene_path)
    check_resources(scene)   # refused, as by femxdem run, when the memory is not there
    if scene.material.kind != "dem":
        return ["projection: no DEM (material.kind is not dem)"]
    if speed is None:
        t0 = time.perf_counter()
        speed = measure_speed(scene_path)
        log(f"measured the DEM speed on the scene's packing in {time.perf_counter() - t0:.1f} s")
    return project(scene, speed).lines()


def analyse(folder, log=print, element_test: bool = True) -> dict:
    """The run in ``folder`` measured at its last output step: its band (3D and the three
    planes) and the theories from the element test of its packing and path (found in
    ``folder/rve_reference``, or made there); ``localization.json``, ``localization.md``
    and the plane contours (``figures/localization_*.png``) written into the folder."""
    from studies.report.runs import assign_slugs, load_run
    from studies.report.rve_reference import make_references
    from .figures import history_figure, plane_figures
    from .measure import band_history, measure_run
    from .report import section_lines
    from .theory import angles_from_element_test, element_test_for
    folder = Path(folder)
    run = load_run(folder)
    assign_slugs([run])
    m = measure_run(run)
    if m is None:
        raise UserError(f"{folder}: the run stored no ε_q field", "add eps_q to outputs.fields")
    m["theory"] = None
    if element_test:
        # an element test of the same packing and path the folder holds already serves at
        # any strain (a run measured before its end keeps its record's test to the full
        # strain); else the report's step makes (or finds) the one of the run's strain
        found = element_test_for(run, [folder / "rve_reference"])
        if found is None:
            made = make_references([run], folder, log=log)
            found = made[0][0] if made else None
        if found is not None:
            m["theory"] = angles_from_element_test(found)
    m["history"] = band_history(run)
    figs = plane_figures(run, m, folder / "figures")
    hist = history_figure(run.label, m["history"], m["theory"],
                          folder / "figures" / "localization_history.png")
    figs += [hist] if hist is not None else []
    (folder / "localization.json").write_text(json.dumps(m, indent=1, default=_json) + "\n")
    lines = section_lines([(run.label, m, m["theory"])],
                          [(f"{run.label}: {p.stem}", p.relative_to(folder)) for p in figs])
    (folder / "localization.md").write_text(
        "\n".join([f"# Localization of {run.label}", "", f"`{folder}`", "", *lines[2:]]) + "\n")
    return m


def archive(folder, dest) -> Path:
    """What :func:`studies.ensemble.archive_run` does not copy of a finished localization
    run: its PNG figures, the study's files and the element test (``dest`` exists: the run's
    record went there first)."""
    folder, dest = Path(folder), Path(dest)
    (dest / "figures").mkdir(parents=True, exist_ok=True)
    for f in sorted((folder / "figures").glob("*.png")):
        shutil.copy2(f, dest / "figures" / f.name)
    for name in RECORD_EXTRA:
        if (folder / name).exists():
            shutil.copy2(folder / name, dest / name)
    for ref in sorted((folder / "rve_reference").glob("*/reference.json")):
        target = dest / "rve_reference" / ref.parent.name
        target.mkdir(parents=True, exist_ok=True)
        for f in ref.parent.iterdir():
            if f.is_file():
                shutil.copy2(f, target / f.name)
    return dest


def finished(folder) -> bool:
    """The folder holds a run that completed its load steps (its summary says so)."""
    summary = Path(folder) / "summary.json"
    return summary.exists() and bool(json.loads(summary.read_text()).get("completed"))


def readme_row(name: str, command: str, folder) -> str:
    """The record's row of studies/localization/README.md: name, command, what it took."""
    s = json.loads((Path(folder) / "summary.json").read_text())
    work = Path(folder) / "log_work.json"
    dem = json.loads(work.read_text())["dem_steps"] if work.exists() else s.get("dem_steps")
    code = (s.get("code") or {}).get("commit") or "–"
    return (f"| `{name}` | `{command}` | {s['wall_seconds'] / 60:.0f} min wall "
            f"({s['steps']} load steps, {s['committed_substeps']} committed sub-steps, "
            f"{s.get('cut_steps', 0)} cut; {dem:,} DEM steps) | {str(code)[:10]} |")


def run(name: str, scene, out, archive_to=None, speed: float | None = None,
        command: str = "", log=print) -> dict:
    """Project, run (or resume, or keep), measure and archive one localization run: the
    measurement, or {} when the run did not complete."""
    from studies.ensemble import run_one
    scene, out = Path(scene), Path(out)
    for line in projection_lines(scene, speed, log=log):
        log(line)
    run_one(scene, out, {}, log=log, label=name, archive=archive_to)
    if not finished(out):
        summary = out / "summary.json"
        failure = json.loads(summary.read_text()).get("failure") if summary.exists() else None
        log(f"{name}: the run stopped ({failure or 'no summary'}); the same command runs it "
            "again from the start (run_one resumes only an interrupted run)")
        return {}
    m = analyse(out, log=log)
    for line in summary_lines(m):
        log(line)
    if archive_to:
        archive(out, archive_to)
        log(f"{name}: record in {archive_to}; its row of studies/localization/README.md:")
        log(readme_row(name, command, out))
    return m


def summary_lines(m: dict) -> list[str]:
    """What the run printed at its end: per plane the band angle, width and the theories."""
    th = m.get("theory")
    out = [f"band at step {m['step']} (ε_a = {100 * m['axial_strain']:.2f} %):"]
    from .report import deg, num
    for key, b in [("3D", m["band"])] + [(k, v) for k, v in m["planes"].items() if v]:
        out.append(f"  {key:8s} θ = {deg(b['angle'], b['angle_step'])}, width "
                   f"{num(b['width_el'], b['width_el_step'], 2)} h, ε_q in/out "
                   f"{num(b['eps_q_in'])}/{num(b['eps_q_out'])}"
                   + (" (diffuse)" if b["diffuse"] else ""))
    if th:
        out.append(f"  theories (φ = {th['phi']:.1f}°, ψ = {th['psi']:.1f}°): Mohr–Coulomb "
                   f"{th['mohr_coulomb']:.1f}°, Roscoe {th['roscoe']:.1f}°, Arthur "
                   f"{th['arthur']:.1f}°")
    return out


def _json(x):
    import numpy as np
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return str(x)
