"""What a localization run will take on this machine, before it starts.

The estimate of :mod:`coupled.resources` (its DEM steps per RVE solve at each load step's
increment, ``ROUNDS_PER_STEP`` rounds of a full solve per load step, the RVEs per worker) is
made at its tabled DEM speed (``dem_steps_per_second``: a benchmark on another day); here it
is scaled to the DEM speed **measured now** on the scene's own packing, the way
``studies/bench_rve.py`` measures it (one RVE, one core, ``run_steps`` timed, the median of
repeats). On a machine that is busy the measured speed is lower and the projection longer:
it is what the run would take now.

Beside it, the same schedule at the refinement study's measured cost of its held setting
(:data:`HELD_SOLVE_EQUIVALENTS` full-solve equivalents per load step, rather than the
estimate's 10 rounds): the number to plan with. The run's own ETA (its ``step`` lines) then
follows from its progress.

The measurement loads YADE, so it runs in a subprocess (``python -m
studies.localization.projection SCENE``), never in the process that starts the run's pool.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

HELD_SOLVE_EQUIVALENTS = 5.0
"""DEM steps of a run over those of its straight (committed) solves, at the refinement
study's held setting (rtol_force 0.01, 4 sub-steps, iterate_bound 4, 3e5 DEM steps per unit
strain): 4.81 on the small default scene at 1 x 1 x 2 elements (its first 10 graded steps, to
1.47 %), 4.94, 4.88 and 5.05 on packing seeds 2-4 (``log_work.json`` of
studies/refinement/default/levels/rtol_force=0.01_substeps=4_steps_per_strain=3e5_iterate_bound=4/
and studies/refinement/default/packings/). Past the peak, in a band, it may be larger."""

MEASURE_STEPS = 1000
MEASURE_REPEATS = 3


@dataclass(frozen=True)
class Projection:
    """A run's projected cost at the measured DEM speed (seconds)."""

    scene: str
    rves: int
    workers: int
    load_steps: int
    dem_steps_per_solve: int          # ns at the largest (uniform) load step
    measured_speed: float             # DEM steps/s of one RVE on one core, now
    tabled_speed: float               # coupled.resources' DEM steps/s for these particles
    resources_seconds: float          # coupled.resources' estimate at the measured speed
    resources_step_seconds: float     # ... of the largest load step
    held_seconds: float               # at HELD_SOLVE_EQUIVALENTS per load step
    held_step_seconds: float          # ... of the largest load step
    resources_text: str               # coupled.resources' own paragraph (tabled speed)

    def lines(self) -> list[str]:
        return [
            self.resources_text,
            f"projection: measured DEM speed {self.measured_speed:,.0f} DEM steps/s on one core "
            f"(studies/bench_rve.py's timing on the scene's packing; coupled.resources tables "
            f"{self.tabled_speed:,.0f}): {self.rves:,} RVEs on {self.workers} worker(s), "
            f"{self.load_steps} load steps, ~{self.dem_steps_per_solve:,} DEM steps per RVE "
            f"solve at the largest step",
            f"  coupled.resources ({_rounds()} full solves per load step): "
            f"~{duration(self.resources_step_seconds)} per load step, "
            f"~{duration(self.resources_seconds)} in all",
            f"  at the refinement study's measured {HELD_SOLVE_EQUIVALENTS:g} full-solve "
            f"equivalents per load step: ~{duration(self.held_step_seconds)} per load step, "
            f"~{duration(self.held_seconds)} in all (the run prints its own ETA per step)"]


def _rounds() -> int:
    from coupled.resources import ROUNDS_PER_STEP
    return ROUNDS_PER_STEP


def duration(s: float) -> str:
    """Seconds as h:mm or min or s, for the projection lines."""
    if s >= 3600:
        return f"{int(s // 3600)} h {int(round(s % 3600 / 60)):02d} min"
    if s >= 60:
        return f"{s / 60:.0f} min"
    return f"{s:.0f} s"


def project(scene, speed: float, workers: int | None = None) -> Projection:
    """The projection of ``scene`` at ``speed`` DEM steps/s (one RVE, one core)."""
    from coupled.resources import (dem_steps_per_second, dem_steps_per_solve,
                                   estimate_resources)
    est = estimate_resources(scene, workers)
    tabled = dem_steps_per_second(scene.rve.particles)
    scale = tabled / speed
    per_worker = math.ceil(est.rves / max(est.workers, 1))

    def held(increment):
        return per_worker * HELD_SOLVE_EQUIVALENTS * dem_steps_per_solve(scene, increment) / speed
    return Projection(scene.scene.name, est.rves, est.workers, est.load_steps,
                      est.dem_steps_per_solve, float(speed), float(tabled),
                      est.seconds_total * scale, est.seconds_per_step * scale,
                      sum(held(s) for s in scene.load_schedule),
                      held(max(scene.load_schedule)), est.text())


def measure_speed(scene_path, steps: int = MEASURE_STEPS,
                  repeats: int = MEASURE_REPEATS) -> float:
    """DEM steps/s of one RVE of the scene's packing on one core, measured in a subprocess
    (the packing from the cache, or prepared: the run needs it anyway)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, "-m", "studies.localization.projection",
                        str(Path(scene_path).resolve()), "--steps", str(steps),
                        "--repeats", str(repeats)],
                       capture_output=True, text=True, cwd=REPO, env=env, timeout=1800)
    if r.returncode != 0:
        raise RuntimeError(f"measuring the DEM speed failed: {r.stderr.strip()[-2000:]}")
    return float(json.loads(r.stdout.strip().splitlines()[-1])["steps_per_second"])


def _measure_here(scene_path, steps: int, repeats: int) -> dict:
    """bench_rve's timing of ``run_steps`` on one RVE of the scene's [rve] packing."""
    from coupled.dem.rve import RVE
    from coupled.scene import load_scene
    from rve_sampling.packing import prepare_packing
    from studies.bench.rve import timed
    from studies.report.runs import packing_spec
    scene = load_scene(scene_path)
    packing = prepare_packing(packing_spec(scene), log=lambda m: None)
    rve = RVE(packing.path, steps_per_strain=scene.rve.steps_per_strain)
    try:
        rve.run_steps(min(steps, 100))   # contacts settle, caches warm
        per_step = timed(lambda: rve.run_steps(steps), repeats) / steps
    finally:
        rve.close()
    return {"particles": scene.rve.particles, "packing": packing.id,
            "steps_per_second": 1.0 / per_step}


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="python -m studies.localization.projection",
                                 description="DEM steps/s of one RVE of a scene's packing "
                                 "(one core), as JSON")
    ap.add_argument("scene")
    ap.add_argument("--steps", type=int, default=MEASURE_STEPS)
    ap.add_argument("--repeats", type=int, default=MEASURE_REPEATS)
    a = ap.parse_args(argv)
    print(json.dumps(_measure_here(a.scene, a.steps, a.repeats)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
