"""What a coupled run will need, estimated from the scene before any packing or DEM work.

``check_resources(scene)`` returns a :class:`ResourceEstimate` (RVE count, memory per worker
and in total, DEM steps per RVE solve, a rough time per load step) and refuses, with
:class:`ResourceError`, a run whose memory exceeds what this machine has available
(``MemAvailable`` of /proc/meminfo) unless ``force=True``. ``estimate.text()`` is the
paragraph the CLI prints. The numbers are rough (±50 %): they tell 1 GB from 1 TB and a
minute from a month, which is what a user needs before starting.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

from .errors import UserError

GAUSS_POINTS_PER_ELEMENT = 8

# Resident memory of one RVE in a worker: the RSS growth of a process holding k RVEs, each
# loaded from the packing, checkpointed in memory once and stepped once (what a worker holds
# between rounds). Measured 2026-12-15 (YADE 2023.02a, Debian 12, dense packings, seed 1) with
#   python -m studies.bench memory 300 40    -> 1649459 bytes per RVE, base RSS 264949760
#   python -m studies.bench memory 1000 20   -> 5563802 bytes per RVE, base RSS 277172224
# (studies/bench/memory.py; when measured, this module's own __main__)
RVE_BYTES_MEASURED = ((300, 1_649_459), (1000, 5_563_802))
WORKER_BASE_BYTES = 265e6   # a worker process with YADE booted (base_rss above)
# The master's FEM: peak RSS of linear-elastic runs (no RVE), /usr/bin/time -f %M of
#   femxdem run studies/scenes/default.toml --set material.kind=linear_elastic
#   --set specimen.elements=[E,E,2E] ...: 16 elements 144 MB, 512: 252 MB, 1728: 489 MB
MASTER_BASE_BYTES = 140e6
FEM_BYTES_PER_ELEMENT = 0.2e6

# DEM steps per second of one RVE on one core (docs/dem.md "Benchmark", studies/bench/rve.py):
# 9,140 for 300 particles, 1,829 for 1000; between and beyond, the power law through both.
# (Machines here differ: the same benchmark gave 3,758 and 5,583 for 300 on 2026-12-18, -22.)
DEM_STEPS_PER_SECOND_MEASURED = ((300, 9140.0), (1000, 1829.0))
# Newton rounds (pool rounds) of a load step, failed attempts included: the restore
# reference's measured median is 7.8 (small default scene), 10.4 (bench scene), 4.4 (plane
# strain) per load step, and `make run` took 268 rounds for 23 steps (11.7: 8 steps fail
# once at full size after the peak); 6 before gave 3.2 min for a run of 13 min here
ROUNDS_PER_STEP = 10
# update = "incremental": iterations after the first apply only their correction; measured
# on `make run` (docs/results.md: 5.2e6 DEM steps over 50 steps x 128 RVEs at ns = 600) the
# DEM steps of a load step are ~1.4 ns per RVE instead of ROUNDS_PER_STEP x ns.
INCREMENTAL_STEPS_FACTOR = 1.4


class ResourceError(UserError):
    """A run that does not fit this machine (``--force`` runs it anyway)."""


@dataclass(frozen=True)
class ResourceEstimate:
    """What a run needs: RVEs, memory (bytes), DEM steps and seconds (rough)."""

    elements: int
    rves: int
    particles: int
    workers: int
    backend: str
    memory_per_worker: float   # bytes of one worker process (the master for serial)
    memory_total: float        # bytes of every process on this machine
    memory_available: float | None   # MemAvailable of this machine, None if unknown
    dem_steps_per_solve: int   # ns of one RVE solve at the (largest) axial increment
    seconds_per_step: float    # a load step of the largest increment
    seconds_total: float
    load_steps: int

    @property
    def fits(self) -> bool:
        return self.memory_available is None or self.memory_total <= self.memory_available

    def text(self) -> str:
        """One paragraph: what the run needs, as the CLI prints it before starting."""
        if not self.rves:
            return (f"resources: {self.elements} elements, no RVEs (linear elastic): "
                    f"~{_gb(self.memory_total)} of memory.")
        avail = (f", {_gb(self.memory_available)} available"
                 if self.memory_available is not None else "")
        return (f"resources: {self.rves:,} RVEs ({self.elements:,} elements x "
                f"{GAUSS_POINTS_PER_ELEMENT} Gauss points) of {self.particles} particles on "
                f"{self.workers} {self.backend} worker(s): ~{_gb(self.memory_total)} of memory "
                f"(~{_gb(self.memory_per_worker)} per worker{avail}); ~"
                f"{self.dem_steps_per_solve:,} DEM steps per RVE solve, ~"
                f"{_duration(self.seconds_per_step)} per load step, ~"
                f"{_duration(self.seconds_total)} for {self.load_steps} steps (rough).")


def check_resources(scene, force: bool = False) -> ResourceEstimate:
    """The estimate of ``scene``; ResourceError if it does not fit in memory (unless force)."""
    est = estimate_resources(scene)
    if not est.fits and not force:
        raise ResourceError(
            f"the run needs ~{_gb(est.memory_total)} of memory ({est.rves:,} RVEs of "
            f"{est.particles} particles: [specimen].elements, [rve].particles), this machine "
            f"has {_gb(est.memory_available)} available",
            "use fewer elements or particles, run it under MPI on more machines, "
            "or add --force to start it anyway")
    return est


def estimate_resources(scene, workers: int | None = None) -> ResourceEstimate:
    """Memory and time of a run of ``scene`` on ``workers`` (default: as the scene says)."""
    n_el = element_count(scene.specimen.shape, scene.specimen.elements)
    dem = scene.material.kind == "dem"
    n_rve = n_el * GAUSS_POINTS_PER_ELEMENT if dem else 0
    n_par = scene.rve.particles
    backend = scene.parallel.backend
    n_workers = max(1, min(workers or scene_workers(scene), n_rve or 1))
    master = MASTER_BASE_BYTES + FEM_BYTES_PER_ELEMENT * n_el
    per_rve = rve_bytes(n_par)
    per_worker = WORKER_BASE_BYTES + math.ceil(n_rve / n_workers) * per_rve if dem else 0.0
    if backend == "serial" and dem:
        per_worker += master   # the RVEs live in the master itself
        total = per_worker
    else:
        total = master + per_worker * _workers_on_this_machine(backend, n_workers)
    ns = dem_steps_per_solve(scene) if dem else 0
    per_step = _seconds_per_step(scene, n_rve, n_workers, ns) if dem else 0.0
    schedule = scene.load_schedule   # graded steps are cheaper: ns scales with the increment
    seconds = sum(_seconds_per_step(scene, n_rve, n_workers, dem_steps_per_solve(scene, s))
                  for s in schedule) if dem else 0.0
    return ResourceEstimate(
        elements=n_el, rves=n_rve, particles=n_par, workers=n_workers if dem else 0,
        backend=backend, memory_per_worker=per_worker, memory_total=total,
        memory_available=available_memory(), dem_steps_per_solve=ns,
        seconds_per_step=per_step, seconds_total=seconds, load_steps=len(schedule))


def element_count(shape: str, elements) -> int:
    """Elements of the specimen mesh (coupled.fem.mesh), without building it."""
    a, b, c = (int(e) for e in elements)
    if shape == "cube":
        return a * b * c
    return (a * a + 4 * a * b) * c   # cylinder: n_core, n_ring, n_z (cylinder_mesh)


def scene_workers(scene) -> int:
    """Worker processes the run will have: local as the scene says (0: one per core), MPI
    ranks beyond rank 0 (from mpirun's environment), one for serial."""
    par = scene.parallel
    if par.backend == "local":
        return par.workers or os.cpu_count() or 1
    if par.backend == "mpi":
        return max(1, mpi_world_size() - 1)
    return 1


def mpi_world_size() -> int:
    """Ranks of the MPI job this process is in, from mpirun's environment (1: none);
    read without importing mpi4py, which would initialize MPI."""
    for var in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS"):
        if os.environ.get(var, "").isdigit():
            return int(os.environ[var])
    return 1


def _workers_on_this_machine(backend: str, n_workers: int) -> int:
    if backend != "mpi":
        return n_workers
    local = os.environ.get("OMPI_COMM_WORLD_LOCAL_SIZE", os.environ.get("MPI_LOCALNRANKS", ""))
    return max(1, int(local) - 1) if local.isdigit() else n_workers


def rve_bytes(particles: int) -> float:
    """Resident bytes of one RVE: linear through the measured points."""
    (n0, b0), (n1, b1) = RVE_BYTES_MEASURED
    return b0 + (b1 - b0) * (particles - n0) / (n1 - n0)


def dem_steps_per_second(particles: int) -> float:
    """DEM steps per second of one RVE on one core: the power law through the measurements."""
    (n0, r0), (n1, r1) = DEM_STEPS_PER_SECOND_MEASURED
    alpha = math.log(r0 / r1) / math.log(n1 / n0)
    return r0 * (n0 / particles) ** alpha


def dem_steps_per_solve(scene, increment: float | None = None) -> int:
    """ns = max(min_steps, ceil(steps_per_strain * max|grad du|)) at the axial increment
    (the largest component of a homogeneous step; a band's is larger, the rest smaller):
    of the load step ``increment`` (|ε_a|), by default the scene's largest (the uniform one)."""
    if increment is None:
        increment = max(scene.load_schedule)
    return max(int(scene.rve.min_steps), math.ceil(scene.rve.steps_per_strain * increment))


def _seconds_per_step(scene, n_rve: int, n_workers: int, ns: int) -> float:
    if scene.rve.update == "restore":
        per_rve = ROUNDS_PER_STEP * ns
    else:  # every round steps at least min_steps, however small its correction
        per_rve = max(INCREMENTAL_STEPS_FACTOR * ns, ROUNDS_PER_STEP * scene.rve.min_steps)
    steps_per_worker = math.ceil(n_rve / n_workers) * per_rve
    return steps_per_worker / dem_steps_per_second(scene.rve.particles)


def available_memory() -> float | None:
    """MemAvailable of /proc/meminfo in bytes (None where there is none)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _gb(n: float) -> str:
    if n >= 1e12:
        return f"{n / 1e12:,.1f} TB"
    return f"{n / 1e9:,.1f} GB" if n >= 1e8 else f"{n / 1e6:,.0f} MB"


def _duration(s: float) -> str:
    for unit, size in (("years", 3.15e7), ("days", 86400), ("h", 3600), ("min", 60)):
        if s >= size:
            return f"{s / size:,.1f} {unit}"
    return f"{s:.0f} s"
