"""What the Newton solver records and keeps: the progress of every iteration
(:class:`IterationInfo`), every committed (sub)step (:class:`StepRecord`), the attempt's
internal trials and residuals, and the solver's committed state as arrays for restart
checkpoints (:class:`Checkpointing`, mixed into :class:`~coupled.fem.newton.Solver`)."""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from .element import volume_geometry


@dataclass
class IterationInfo:
    """Passed to the progress callback after every material evaluation."""

    step: int
    substep: int
    fraction: float
    iteration: int
    force_residual: float
    disp_residual: float
    seconds: float


@dataclass
class StepRecord:
    """One committed (sub)step.  Axial quantities are compression positive (as the paper)."""

    step: int
    substep: int
    fraction: float                 # of the requested increment
    cuts: int                       # halvings so far in this step
    iterations: int                 # material evaluations (trials) of the converged attempt
    force_residuals: list[float]
    disp_residuals: list[float]     # ||δ|| / ||Δu|| per iteration (recorded; not a criterion)
    reaction_top: np.ndarray        # (3,) force of the platen on the specimen, N, code sign
    axial_force: float              # −reaction_top[2], N
    top_area: float                 # current top area, m²
    nominal_axial_stress: float     # axial_force / initial top area, Pa
    axial_stress: float             # axial_force / current top area, Pa
    axial_strain: float             # −top_uz_total / h0
    top_uz: float                   # total top displacement, m, code sign
    pressure: float                 # confining pressure, Pa
    seconds: float
    trials_total: int               # material evaluations including failed attempts
    completes_step: bool = False    # the last sub-step of its load step
    # the cost since the previous commit (failed attempts included): DEM steps of every
    # solve, and those of one straight solve of every point at this committed increment
    # (their ratio is the cost in full-solve equivalents; 0 for analytic materials)
    dem_steps: int = 0
    straight_dem_steps: int = 0
    failed_rounds: int = 0          # trials in attempts thrown away before a cut
    # the committed attempt's first iterate: its distance |H_0 − H*| / |H*| to the committed
    # increment; with a learned first iterate also the non-ML one's (which it replaced) and
    # the share of points where the model was trusted (None otherwise)
    first_distance: float | None = None
    nonml_distance: float | None = None
    learned_trusted: float | None = None


@dataclass
class TrialState:
    """One iterate of an attempt: what commits if it converged."""

    du: np.ndarray
    H: np.ndarray
    geom: object
    x: np.ndarray
    reaction_full: np.ndarray
    top_uz: float
    pressure: float
    force_hist: list = field(default_factory=list)
    disp_hist: list = field(default_factory=list)


@dataclass
class Residual:
    """The residual of one trial response on its geometry."""

    R: np.ndarray           # f_ext − f_int, all DOFs
    rf: float               # relative force residual
    r_abs: float            # ||R_free||
    ref: float              # the force scale of rf
    geom: object            # the trial geometry
    reaction: np.ndarray    # f_int − f_ext


def record_dict(r: StepRecord) -> dict:
    d = asdict(r)
    d["reaction_top"] = np.asarray(d["reaction_top"]).tolist()
    return {k: (float(v) if isinstance(v, np.floating) else v) for k, v in d.items()}


def solve_equivalents(records) -> float | None:
    """The cost of committed (sub)steps in full-solve equivalents: the DEM steps of all their
    solves (failed attempts included) over those of one straight solve of every point at
    their committed increments (None without DEM)."""
    straight = sum(r.straight_dem_steps for r in records)
    return sum(r.dem_steps for r in records) / straight if straight else None


class Checkpointing:
    """The solver's committed state as arrays (mixed into the Solver, whose attributes these
    are): what a resumed run needs to continue exactly as an uninterrupted one."""

    def state(self) -> dict:
        """The committed state as arrays (``np.savez``-able): what :meth:`load_state` needs to
        continue exactly as an uninterrupted run (the material keeps its own)."""
        last = self._last_increment
        return dict(u=self.u, grad_acc=self.grad_acc, top_uz=self.top_uz, pressure=self.pressure,
                    step_count=self.step_count, trials_total=self.trials_total,
                    kept_fraction=self.kept_fraction, x_geom=self.x_geom,
                    last_du=last[0] if last else np.zeros(0), last_dw=last[1] if last else 0.0,
                    tangent_floor=self._floor if self._floor is not None else np.zeros(0),
                    records=json.dumps([record_dict(r) for r in self.records]),
                    matrix_history=np.array(self.matrix_history, np.int64).reshape(-1, 3))

    def load_state(self, st: dict) -> None:
        """Continue from :meth:`state` (arrays as ``np.load`` gives them back)."""
        self.u = st["u"].copy()
        self.grad_acc = st["grad_acc"].copy()
        self.top_uz, self.pressure = float(st["top_uz"]), float(st["pressure"])
        self.step_count, self.trials_total = int(st["step_count"]), int(st["trials_total"])
        self.kept_fraction = float(st["kept_fraction"]) if "kept_fraction" in st else 1.0
        if self.opt.updated_geometry:  # exactly the committed geometry, not x0 + u re-rounded
            self.x_geom = st["x_geom"].copy()
            self.geom = volume_geometry(self.x_geom[self.spec.conn], self.rule)
        if "tangent_floor" in st and st["tangent_floor"].size:
            self._floor = st["tangent_floor"].copy()   # from the run's initial tangent
        if st["last_du"].size:
            self._last_increment = (st["last_du"].copy(), float(st["last_dw"]))
        # a checkpoint of older code also has the retired cheap rounds' fields (always 0
        # and [] at the defaults its run could be resumed with): dropped
        known = {f.name for f in fields(StepRecord)}
        self.records = [StepRecord(**{**{k: v for k, v in d.items() if k in known},
                                      "reaction_top": np.array(d["reaction_top"])})
                        for d in json.loads(str(st["records"]))]
        if "matrix_history" in st and len(st["matrix_history"]):
            self.matrix_history = [tuple(int(v) for v in row) for row in st["matrix_history"]]

