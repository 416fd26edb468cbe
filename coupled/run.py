"""The run loop of ``femxdem run SCENE.toml``: FEM × DEM load steps, outputs, checkpoints.

One load step (docs/architecture.md, "The life of one load increment"): the top platen moves by its increment, the
confining pressure acts on the current lateral faces, Newton iterates on the RVE pool's
stress and tangent (``coupled.fem.Solver``), and the converged state is committed: geometry,
RVE states, the solve log, the step's outputs. Every ``checkpoint_every`` steps the whole
state (RVE states included) goes to ``checkpoint/``; ``resume=True`` continues from there and
ends with the numbers an uninterrupted run gives.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from data_schema import writing

from .fem import (LinearElastic, Solver, SolverOptions, axial_loading, cube_mesh,
                  cylinder_mesh, platen_bc)
from .fem.records import solve_equivalents
from .outputs import RunOutputs
from .log_hook import SolveLog
from .pool import Assignment, RVEOptions, RVEPool, make_backend, state_file
from .run_folder import RunFolder, source_version
from .scene import Scene


@dataclass(frozen=True)
class PackingRequest:
    """Which prepared packing a group of Gauss points starts from (the rest is [rve])."""

    void_ratio: float
    seed: int


PackingProvider = Callable[[Scene, PackingRequest], tuple[str, str]]  # -> (path, packing id)


def build_specimen(scene: Scene):
    sp = scene.specimen
    if sp.shape == "cube":
        return cube_mesh(size=tuple(sp.size), elements=tuple(sp.elements))
    n_core, n_ring, n_z = sp.elements
    return cylinder_mesh(diameter=sp.size[0], height=sp.size[1], n_core=n_core,
                         n_ring=n_ring, n_z=n_z)


def build_bc(scene: Scene, spec):
    ld, fx = scene.loading, scene.effects
    return platen_bc(spec, top=ld.platens, bottom="fixed" if ld.platens == "rough" else "smooth",
                     plane_strain=ld.test == "pbc",
                     density=fx.gravity_density if fx.gravity else None)


def element_layers(spec, n_layers: int, axis: int = 2) -> np.ndarray:
    """Layer index along ``axis`` (0 = lowest) of every element, from its centroid."""
    c = spec.nodes[spec.conn[:, :8], axis].mean(axis=1)
    lo, hi = spec.nodes[:, axis].min(), spec.nodes[:, axis].max()
    return np.clip(((c - lo) / (hi - lo) * n_layers).astype(int), 0, n_layers - 1)


def plan_packings(scene: Scene, spec, n_qp: int = 8) -> tuple[list[PackingRequest], np.ndarray]:
    """The packings of the run and which one each Gauss point starts from.

    All points share the [rve] packing; points of the weak rows take the weak packing
    (e₀ = weak_zone.void_ratio); with effects.random_field the points draw one of
    rve.realizations packings (seeds rve.seed + k) with a seeded permutation.
    """
    r, n = scene.rve, spec.n_elements * n_qp
    layers = np.repeat(element_layers(spec, scene.specimen.elements[2]), n_qp)
    weak = np.isin(layers, scene.weak_zone.rows)
    if scene.weak_zone.x_columns:  # a row of elements along y, as the paper's Fig. 5
        cols = np.repeat(element_layers(spec, scene.specimen.elements[0], axis=0), n_qp)
        weak &= np.isin(cols, scene.weak_zone.x_columns)
    requests, index = [], np.zeros(n, int)
    if scene.effects.random_field:
        rng = np.random.default_rng([scene.scene.seed, 17])
        draw = rng.integers(0, r.realizations, size=n)
        requests = [PackingRequest(r.void_ratio, r.seed + k) for k in range(r.realizations)]
        index = draw
    else:
        requests = [PackingRequest(r.void_ratio, r.seed)]
    if weak.any():
        requests.append(PackingRequest(scene.weak_zone.void_ratio, r.seed))
        index[weak] = len(requests) - 1
    return requests, index


class Run:
    """One coupled run in its folder; :meth:`execute` does the load steps."""

    def __init__(self, scene: Scene, out: Path, provide_packing: PackingProvider | None = None,
                 resume: bool = False, log=print, predictor=None, overwrite: bool = False):
        self.scene, self.out, self.log = scene, Path(out), log
        self.resume = resume
        self.t_start = time.perf_counter()
        if predictor is not None and scene.material.kind != "dem":
            raise ValueError("a warm start (--surrogate) needs material.kind = 'dem': it is "
                             "a Newton matrix learned from RVE solves")
        # refuses another scene on resume, an existing run unless overwrite, an unwritable
        # folder; writes scene.toml and run.json for a new run only (coupled/run_folder.py)
        self.folder = RunFolder.prepare(self.out, scene, resume=resume, overwrite=overwrite)
        self.code = source_version()
        self.ckpt = self.out / "checkpoint"
        self.spec = build_specimen(scene)
        self.bc = build_bc(scene, self.spec)
        self.n_gauss = self.spec.n_elements * 8
        self.state0 = self._load_checkpoint() if resume else None
        self.model, self.rve_ids = self._build_material(provide_packing)
        # a model of kind "response" gives the first iterate, one of kind "secant" the
        # Newton matrix of the corrections (surrogate.data.KINDS)
        first = predictor is not None and predictor.kind == "response"
        if predictor is not None:
            what = "each step's first iterate" if first else "the Newton matrix"
            log(f"warm start: {what} from {predictor!r} where it is trusted; the DEM "
                "evaluates every iterate and produces every committed state")
        self.solve_log = None
        if scene.outputs.log and scene.material.kind == "dem":
            self.solve_log = SolveLog(
                self.out / "rve_log.h5", run_id=scene.scene.name, rve_ids=self.rve_ids,
                diagnostics=scene.diagnostics, attrs={"scene": scene.to_toml()},
                truncate_to=int(self.state0["log_rows"]) if resume else None)
        self.solver = Solver(self.spec, self.model, self.bc, solver_options(scene),
                             pressure=scene.loading.confining, observers=[self.solve_log],
                             newton_matrix=None if first else predictor,
                             first_iterate_model=predictor if first else None)
        self.outputs = RunOutputs(scene, self.spec, self.out)
        if resume:
            self.solver.load_state(self.state0)
            self.outputs.load_state(self.ckpt)
            self.log(f"resumed from {self.ckpt} at step {self.solver.step_count}")

    # -- material
    def _build_material(self, provide_packing):
        sc, n = self.scene, self.n_gauss
        p0 = sc.loading.confining
        if sc.material.kind == "linear_elastic":
            init = np.broadcast_to(-p0 * np.eye(3), (n, 3, 3)).copy()
            if self.state0 is not None:
                init = self.state0["stress"]
            return LinearElastic(sc.material.E, sc.material.nu, n, initial_stress=init), \
                ["linear_elastic"] * n
        if provide_packing is None:
            raise ValueError("material.kind = 'dem' needs a packing provider")
        requests, index = plan_packings(sc, self.spec)
        files = [provide_packing(sc, req) for req in requests]
        rve_ids = [files[i][1] for i in index]
        if self.state0 is not None:  # resume: every RVE from its checkpointed state
            paths = [str(state_file(self.ckpt / "rves", g)) for g in range(n)]
        else:
            paths = [files[i][0] for i in index]
        assignments = [Assignment(g, paths[g], rve_ids[g]) for g in range(n)]
        par = sc.parallel
        backend = make_backend(par.backend, par.workers)
        pids = f" (pids {' '.join(map(str, backend.pids))})" if backend.pids else ""
        self.log(f"RVE pool: {n} RVEs of {sc.rve.particles} particles on {backend.n_workers} "
                 f"{backend.name} worker(s){pids}, {par.transport} transport, "
                 f"update={sc.rve.update}")
        return RVEPool(assignments, rve_options(sc), backend, transport=par.transport), rve_ids

    # -- progress
    def _progress(self, rec, n_steps, t_loop):
        el = time.perf_counter() - t_loop
        # by the strain left, not the steps left: at a fixed number of DEM steps per unit
        # strain a step's work scales with its increment, and graded schedules start small
        start, end = self._strain_span
        now = abs(rec.axial_strain)
        if end > start and now > start:
            eta = el * max(end - now, 0.0) / (now - start)
        else:
            eta = el / max(rec.step - self.first_step + 1, 1) * (n_steps - rec.step)
        solves = self.model.stats().solves
        rate = f" | {solves / max(el, 1e-9):.1f} RVE solves/s" if solves else ""
        sub = f" (sub-step {rec.substep}, {rec.fraction:.3g})" if rec.fraction < 1 else ""
        # the step's cost so far in full-solve equivalents (its sub-steps, failed attempts)
        eq = solve_equivalents([r for r in self.solver.records if r.step == rec.step])
        cost = f" cost={eq:.2f} solves" if eq is not None else ""
        self.log(f"step {rec.step:4d}/{n_steps}{sub}: eps_a={100 * rec.axial_strain:6.3f}% "
                 f"sigma_a={rec.nominal_axial_stress / 1e3:8.2f} kPa  newton={rec.iterations} "
                 f"res={rec.force_residuals[-1] if rec.force_residuals else 0:.2e}{cost}{rate} "
                 f"| ETA {_hms(eta)}")

    # -- main loop
    def execute(self) -> dict:
        sc = self.scene
        ld = sc.loading
        sign = -1.0 if ld.test == "cte" else 1.0
        # the scene's load steps (uniform, graded or listed): a pure function of [loading],
        # so a resumed run continues the same schedule at increments[step_count:]
        increments = axial_loading(self.spec.height, sign * ld.axial_strain,
                                   pressure=ld.confining, **sc.schedule)
        n_load = len(increments)     # == sc.load_steps
        self.first_step = self.solver.step_count + 1
        travel = [abs(i.top_uz) / self.spec.height for i in increments]
        self._strain_span = (sum(travel[:self.solver.step_count]), sum(travel))   # |ε_a|
        if not self.resume:
            self.outputs.initial(self.solver, self.model)
        t_loop = time.perf_counter()
        stats0 = self.model.stats()
        self._pool_in_solver = 0.0   # pool rounds inside the Newton loop (not checkpoints)
        t_solver = 0.0
        t_out = 0.0
        failure = None
        self._plan_step()
        todo = increments[self.solver.step_count:]
        it = self.solver.run_loading(todo, on_failure="stop")
        while True:
            t0, p0 = time.perf_counter(), self.model.stats().wall
            rec = next(it, None)
            t_solver += time.perf_counter() - t0
            self._pool_in_solver += self.model.stats().wall - p0
            if rec is None:
                break
            t1 = time.perf_counter()
            self._progress(rec, n_load, t_loop)
            self.outputs.step(rec, self.solver, self.model,
                              final=rec.step == n_load and rec.completes_step)
            k = sc.outputs.checkpoint_every
            # the last step too: its RVE states are what a report's force chains show
            if rec.completes_step and k and (rec.step % k == 0 or rec.step == n_load):
                self._checkpoint()
            self._plan_step()
            t_out += time.perf_counter() - t1
        if self.solver.failure is not None:
            failure = str(self.solver.failure)
            self.log(f"run stopped: {failure}")
        loop = time.perf_counter() - t_loop
        dem_loop = self.model.stats().dem_wall - stats0.dem_wall
        t2 = time.perf_counter()
        self.outputs.finish(self.solver, self.model)
        t_out += time.perf_counter() - t2
        summary = self._summary(t_solver, t_out, failure)
        n_steps = max(1, self.solver.step_count - self.first_step + 1)
        summary.update(loop_seconds=loop, seconds_per_step=loop / n_steps,
                       loop_dem_stepping=dem_loop,
                       outside_dem_stepping_share=1 - dem_loop / loop if loop > 0 else 1.0)
        with writing(self.out / "summary.json"):
            (self.out / "summary.json").write_text(json.dumps(summary, indent=1))
        if self.solve_log is not None:
            self.solve_log.close()
        self.model.close()
        return summary

    def _plan_step(self):
        """Diagnostics everywhere only where fields are written; the tracked points always."""
        nxt = self.solver.step_count + 1
        out_step = nxt % self.scene.outputs.every == 0 or nxt == self.scene.load_steps
        self.model.plan_diagnostics(None if out_step else self.outputs.tracked)

    def _first_iterate_summary(self, recs) -> dict:
        """Per committed (sub)step: the first iterate's distance to the committed increment,
        the non-ML one's where a learned one replaced it, the share of points trusted; and
        the step after which the learned one was off (None: on throughout, or none given)."""
        from .fem.predictor import LEARNED_STRIKES, learned_lost
        lost = learned_lost(recs)
        return {"distance": [r.first_distance for r in recs],
                "nonml_distance": [r.nonml_distance for r in recs],
                "learned_trusted": [r.learned_trusted for r in recs],
                "learned_worse_steps": len(lost),
                "learned_off_after_step": (lost[LEARNED_STRIKES - 1]
                                           if len(lost) >= LEARNED_STRIKES else None)}

    def _summary(self, t_solver, t_out, failure):
        wall = time.perf_counter() - self.t_start
        recs = self.solver.records
        st = self.model.stats()
        work = self._work_until_now()
        log_s = self.solve_log.seconds if self.solve_log else 0.0
        fem = max(0.0, t_solver - self._pool_in_solver - log_s)
        steps = {}   # load step -> its committed sub-steps (completed steps only)
        for r in recs:
            steps.setdefault(r.step, []).append(r)
        steps = {k: v for k, v in steps.items() if v[-1].completes_step}
        per_step = [solve_equivalents(v) for v in steps.values()]
        known = [e for e in per_step if e is not None]
        return {
            "scene": self.scene.scene.name,
            "completed": failure is None and bool(recs) and recs[-1].step == self.scene.load_steps,
            "failure": failure,
            "steps": self.scene.load_steps,
            "committed_substeps": len(recs),
            "cut_steps": len({r.step for r in recs if r.cuts}),
            "wall_seconds": wall,
            # the whole run's DEM work, before a resume too (the seconds are this process's)
            "dem_solves": work["solves"],
            "dem_steps": work["dem_steps"],
            "newton_iterations": [r.iterations for r in recs],
            "newton_residuals": [[float(f) for f in r.force_residuals] for r in recs],
            "trials_total": self.solver.trials_total,
            # cost in full-solve equivalents: per load step, the DEM steps of all its solves
            # (every attempt and sub-step) over those of one straight solve of every RVE at
            # its committed increments (None without DEM)
            "solve_equivalents": per_step,
            "solve_equivalents_per_step": sum(known) / len(known) if known else None,
            "failed_attempt_rounds": sum(r.failed_rounds for r in recs),
            "failed_attempt_rounds_per_step": [sum(r.failed_rounds for r in v)
                                               for v in steps.values()],
            "restores": work["restores"],
            "resumed_after_step": self.first_step - 1 if self.resume else None,
            "first_iterate": self._first_iterate_summary(recs),
            "predictor": None if self.solver.newton_matrix is None else {
                "model": self.solver.newton_matrix.path,
                "learned_points": sum(a for _, a, _ in self.solver.matrix_history),
                "fallback_points": sum(b for _, _, b in self.solver.matrix_history),
                "per_step": self.solver.matrix_history},
            "time_breakdown": {
                "dem": st.worker_wall, "dem_stepping": st.dem_wall,
                "fem": fem, "transport": st.transport, "logging": log_s,
                "other": max(0.0, wall - st.worker_wall - fem - st.transport - log_s)},
            "scheme": {"update": self.scene.rve.update if self.scene.material.kind == "dem"
                       else None, "transport": self.scene.parallel.transport,
                       "solver": dict(self.scene.data["solver"])},
            # Newton corrections solver.iterate_bound scaled back (a resumed run: its last part)
            "bounded_corrections": self.solver.bounded_corrections,
            "peak_axial_stress": max((r.nominal_axial_stress for r in recs), default=0.0),
            "final_axial_strain": recs[-1].axial_strain if recs else 0.0,
            "host": socket.gethostname(),
            "code": self.code,     # a resumed run: the code of its last part
            "workers": st.workers,
        }

    # -- checkpoints
    def _checkpoint(self):
        tmp = self.out / "checkpoint.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        with writing(tmp):   # the RVE states' writers (workers, YADE) name no file
            self.model.save_states(tmp / "rves")
        with writing(tmp / "state.npz"):
            np.savez(tmp / "state.npz", **self.solver.state(), stress=self.model.stress,
                     tangent=self.model.tangent,
                     log_rows=self.solve_log.rows if self.solve_log else 0,
                     **{f"work_{k}": v for k, v in self._work_until_now().items()})
        self.outputs.save_state(tmp)
        old = self.out / "checkpoint.old"
        shutil.rmtree(old, ignore_errors=True)
        if self.ckpt.exists():
            os.replace(self.ckpt, old)
        os.replace(tmp, self.ckpt)
        shutil.rmtree(old, ignore_errors=True)
        # continue from the files just written, exactly as a resumed run will
        self.model.reload_states(self.ckpt / "rves")

    def _work_before(self) -> dict:
        """The DEM work committed before this process resumed the run (its checkpoint's;
        zeros for a new run and for checkpoints of older code)."""
        st = self.state0 or {}
        return {k: int(st.get(f"work_{k}", 0)) for k in ("solves", "dem_steps", "restores")}

    def _work_until_now(self) -> dict:
        st, done = self.model.stats(), self._work_before()
        return {"solves": st.solves + done["solves"], "restores": st.restores + done["restores"],
                "dem_steps": st.dem_steps + done["dem_steps"]}

    def _load_checkpoint(self) -> dict:
        with np.load(self.ckpt / "state.npz") as z:
            return {k: z[k] for k in z.files}


def solver_options(scene: Scene) -> SolverOptions:
    """The Newton options of a scene's [solver] section (validated there)."""
    sv = scene.solver
    return SolverOptions(rtol_force=sv.rtol_force, max_iter=sv.max_iterations,
                         max_cuts=sv.max_cuts, substeps=sv.substeps, keep_cut=sv.keep_cut,
                         anderson=sv.anderson, predictor=sv.predictor,
                         min_jacobian_ratio=sv.min_jacobian_ratio,
                         tangent_floor=sv.tangent_floor, perturbation=sv.perturbation,
                         perturbation_seed=sv.perturbation_seed,
                         iterate_bound=sv.iterate_bound)


def rve_options(scene: Scene) -> RVEOptions:
    """How the RVEs are driven, from the scene's [rve] section (validated there)."""
    r = scene.rve
    return RVEOptions(steps_per_strain=r.steps_per_strain, min_steps=r.min_steps,
                      update=r.update, restore=r.restore, checkpoint_every=r.checkpoint_every,
                      diagnostics=scene.diagnostics)


def _hms(s: float) -> str:
    s = int(max(0, s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m{s % 60:02d}s" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def run_scene(scene: Scene, out, provide_packing=None, resume=False, log=print,
              predictor=None, overwrite=False) -> dict:
    run = Run(scene, Path(out), provide_packing, resume, log, predictor, overwrite=overwrite)
    try:
        return run.execute()
    except KeyboardInterrupt:
        # Ctrl-C: every committed step into results.nc (the CLI says where, and how to resume)
        with contextlib.suppress(Exception):
            run.outputs.write_results()
        raise
