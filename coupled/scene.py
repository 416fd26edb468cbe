"""Scenes: one TOML file says everything a coupled run does; validated before any DEM runs.

:data:`SECTIONS` is the one source of every setting's type, default, bounds and meaning: the
scene validator, docs/scenes.md (:func:`reference_markdown`) and the other consumers of a
setting (:func:`key_spec`, :func:`default`, :func:`bounds`, :func:`check_value`) all read it,
so none can drift from another. A wrong value or an unknown key is refused with a message
naming ``[section].key``, what is allowed and what was given.
"""
from __future__ import annotations

import math
import numbers
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from .dem.rve import DIAGNOSTICS
from .fem.newton import SolverOptions, load_schedule
from .fem.options import PREDICTORS


class SceneError(ValueError):
    """A scene value that is not allowed; the message names the field."""


@dataclass(frozen=True)
class Key:
    """One setting: its declared type, default, meaning and allowed values."""

    name: str
    kind: str                 # float | int | bool | str | floats | ints | strs | gauss
    default: Any
    doc: str
    choices: tuple = ()
    lo: float | None = None   # inclusive bounds for numbers (and list items)
    hi: float | None = None
    length: tuple = ()        # allowed list lengths
    positive: bool = False    # > 0 strictly
    above: float | None = None   # > above strictly (numbers and list items), e.g. growth > 1
    pattern: tuple = ()       # str: (regex the whole value must match, what it allows)


DIAGNOSTIC_FIELDS = tuple(d for d in DIAGNOSTICS if d != "contacts")  # the stored ones
FIELDS = ("displacement", "eps_q", "eps_v", "stress", "p", "q") + DIAGNOSTIC_FIELDS

# the range a consolidation can reach (dense ~0.53, loose ~0.71): [rve] and [weak_zone] share it
_VOID_RATIO = dict(lo=0.35, hi=1.2)
# the scene name is a folder name (runs/NAME): no separators, no '..', nothing a shell mangles
_FOLDER_NAME = (r"[A-Za-z0-9_][A-Za-z0-9._-]{0,99}", "a folder name: letters, digits, '.', "
                "'_' or '-', not starting with '.' or '-', at most 100 characters")

# load steps of a run, whatever the schedule (the bound of [loading].steps)
MAX_LOAD_STEPS = 100_000

# the [solver] defaults are the FEM's own (one source): coupled.fem.newton.SolverOptions
_SOLVER = SolverOptions()

SECTIONS: dict[str, list[Key]] = {
    "scene": [
        Key("name", "str", "scene", "name used in reports and as the run folder (runs/NAME)",
            pattern=_FOLDER_NAME),
        Key("seed", "int", 1, "seed of every random choice not seeded elsewhere", lo=0),
    ],
    "specimen": [
        Key("shape", "str", "cube", "specimen shape", choices=("cube", "cylinder")),
        Key("size", "floats", [0.05, 0.05, 0.1],
            "cube: [lx, ly, lz]; cylinder: [diameter, height] (m)", length=(2, 3), positive=True),
        Key("elements", "ints", [2, 2, 4],
            "cube: [nx, ny, nz]; cylinder: [n_core, n_ring, n_z] (square core n_core×n_core "
            "blocks, n_ring element layers in each of the 4 ring blocks, n_z layers; "
            "n_core² + 4·n_core·n_ring elements per layer); <= 64 bounds the mesh (64³ elements "
            "are 2 million RVEs)", length=(3,), lo=1, hi=64),
    ],
    "material": [
        Key("kind", "str", "dem", "constitutive response at the Gauss points",
            choices=("dem", "linear_elastic")),
        Key("E", "float", 1.0e8, "Young's modulus for linear_elastic (Pa)", positive=True),
        Key("nu", "float", 0.25, "Poisson's ratio for linear_elastic", lo=-0.99, hi=0.499),
    ],
    "rve": [
        Key("particles", "int", 300, "particles per RVE (the paper: 1000); >= 10 fill a periodic "
            "cell, <= 100000 bounds the time of one RVE solve and of its consolidation",
            lo=10, hi=100_000),
        Key("void_ratio", "float", 0.528, "target e0 of the consolidated packing (dense ~0.53, "
            "loose ~0.71)", **_VOID_RATIO),
        Key("pressure", "float", 1.0e5, "consolidation pressure p0 (Pa)", positive=True),
        Key("seed", "int", 1, "packing seed (realization)", lo=0),
        Key("realizations", "int", 1,
            "distinct packings (seeds seed, seed+1, ...); Gauss points take them in turn "
            "only with effects.random_field, otherwise all use the first; <= 1000 bounds the "
            "consolidations a run starts with", lo=1, hi=1000),
        Key("void_ratio_tol", "float", 0.01, "accept a packing with |e - e0| <= this (a small "
            "cell packs no denser than it can: e.g. e0 = 0.53 +- 0.03 takes the frictionless "
            "'dense' state of 125 to 1000 particles)", positive=True, hi=0.2),
        Key("distribution", "str", "uniform", "radius distribution", choices=("uniform", "psd")),
        Key("radius_min", "float", 2.0e-3, "smallest radius (m)", positive=True),
        Key("radius_max", "float", 6.0e-3, "largest radius (m)", positive=True),
        Key("psd", "floats", [], "for distribution = 'psd': flat list r1, F1, r2, F2, ... "
            "(radius m, increasing; cumulative fraction by number, rising from 0 to 1)"),
        Key("young", "float", 6.0e8, "E_c of the contact law k_n = E_c r* (Pa)", positive=True),
        Key("poisson", "float", 0.8, "ν_c = k_t / k_n", lo=0.0, hi=10.0),
        Key("friction", "float", 0.5, "interparticle friction angle φ (rad)", lo=0.0, hi=1.5),
        Key("density", "float", 2.65e5, "particle density ρ_p (kg/m³; ×100 scaled)", positive=True),
        Key("damping", "float", 0.1, "local damping α", lo=0.0, hi=0.99),
        Key("steps_per_strain", "float", 1.0e5,
            "DEM steps per unit strain: ns = max(min_steps, ⌈steps_per_strain·max|∇Δu|⌉); "
            "<= 1e8 keeps ns <= 1e6 for increments up to 1 %", positive=True, hi=100_000_000),
        Key("min_steps", "int", 2, "fewest DEM steps of one RVE solve; <= 1e6 bounds one solve",
            lo=1, hi=1_000_000),
        Key("update", "str", "restore",
            "how Newton iterations after the first reach their trial: 'restore' restarts every "
            "trial from the start-of-step checkpoint (the authors' scheme, the reference); "
            "'incremental' applies only the correction from the previous trial's state "
            "(cheaper, but the committed state carries the iteration path: measured softer, "
            "see docs/results.md)", choices=("restore", "incremental")),
        Key("restore", "str", "fork",
            "update = 'restore': how a trial gets back to the start of the step. 'fork': each "
            "worker keeps its RVEs at the committed state in a snapshot process and solves "
            "every trial round in a forked copy-on-write child of it (exact: the committed "
            "state in memory, bit for bit; a restore and its first step measured 7-8x cheaper "
            "than loadTmp's, no saveTmp at commit; Linux). 'checkpoint': YADE's saveTmp/loadTmp in the worker (the "
            "restored scene is deserialized: its trials differ from fork's by round-off). "
            "'fork' falls back to 'checkpoint' where fork cannot be used; incremental updates "
            "always use checkpoints (docs/dem.md, Restores)", choices=("fork", "checkpoint")),
        Key("checkpoint_every", "int", 1, "update = 'incremental': commits between the RVEs' "
            "in-memory checkpoints (a checkpoint costs ~80 DEM steps; a restore after a cut "
            "step replays the committed increments since the last one, so <= 1000 bounds the "
            "replay)", lo=1, hi=1000),
    ],
    "weak_zone": [
        Key("rows", "ints", [], "element layers (z index, 0 = bottom) made weak; [] = none; "
            "the paper: the one row at mid-height"),
        Key("x_columns", "ints", [], "cube: element columns along x (0 = x=0 side) of the weak "
            "rows; [] = the whole layer. The paper: one column, a row spanning y = 0 to ly"),
        Key("void_ratio", "float", 0.707, "e0 of the weak packings", **_VOID_RATIO),
    ],
    "loading": [
        Key("test", "str", "ctc", "loading", choices=("ctc", "cte", "pbc")),
        Key("platens", "str", "rough", "top platen: rough (no lateral motion) or smooth",
            choices=("rough", "smooth")),
        Key("confining", "float", 1.0e5, "lateral confining pressure (Pa)", lo=0.0),
        Key("axial_strain", "float", 0.10, "final |ε_a|", positive=True, hi=0.5),
        Key("steps", "int", 50, "load steps; <= 100000 bounds the run (of a graded schedule "
            "too); the uniform step is axial_strain / steps", lo=1, hi=MAX_LOAD_STEPS),
        Key("first_step", "float", 0.0, "graded steps: the |ε_a| of the first load step (< "
            "axial_strain / steps), each next one growth × the previous until it reaches the "
            "uniform step axial_strain / steps; the strain left then goes in ⌈left / uniform⌉ "
            "equal steps (none larger than the uniform one, the last ends at axial_strain). "
            "Small early steps resolve the steep start of a curve at little cost (the DEM "
            "steps of a solve scale with the increment); 0: uniform steps", lo=0.0, hi=0.5),
        Key("growth", "float", 2.0, "graded steps (first_step > 0): ratio of one step to the "
            "previous", above=1.0),
        Key("strain_targets", "floats", [], "listed steps: the |ε_a| at the end of every load "
            "step, strictly increasing, the last = axial_strain (steps, first_step and "
            "growth are then not used); [] = none", positive=True, hi=0.5),
    ],
    "solver": [
        Key("rtol_force", "float", _SOLVER.rtol_force, "force residual / reaction for convergence (the DEM "
            "stress of a few-hundred-particle RVE is rough at ~1%: tighter stalls). Chosen by "
            "the ensemble verdict (docs/results.md): on the small default scene 0.05 and 0.1 "
            "cost 0.66x and 0.24x the DEM steps but FAIL it (the pre-peak curve 1.12x and "
            "2.25x its tolerance too high), on plane strain the peak 10 % and 47 % too high; "
            "0.01 costs 2.4x and FAILs on the default scene at 1.04x T (its ε_q field; the peak "
            "3.5 % lower): the reference's own tolerance error is at the ensemble's tolerance",
            positive=True),
        Key("max_iterations", "int", _SOLVER.max_iter, "Newton iterations per attempt; <= 200 bounds the RVE "
            "solves of one attempt", lo=1, hi=200),
        Key("max_cuts", "int", _SOLVER.max_cuts, "halvings of a step that does not converge; <= 20 (a step "
            "halved 20 times is 1e-6 of itself)", lo=0, hi=20),
        Key("substeps", "int", _SOLVER.substeps, "equal committed sub-steps each load step is "
            "applied in (outputs and the ensemble's verdict read the load-step ends); <= 16, so "
            "a sub-step can still be cut twice above 1/64 of its load step. 2 cost 0.45x the DEM "
            "steps on the small default scene and FAIL its ensemble at 2.10x T (the pre-peak "
            "curve 1-3.5 % of the peak higher): not a default", lo=1, hi=16),
        Key("keep_cut", "bool", _SOLVER.keep_cut, "after a step cut, the later load steps "
            "start at the sub-step size the cut reached (for the rest of the run) instead of "
            "failing at the whole step first; the committed sub-steps are straight solves as "
            "ever, only failed attempts are saved. The default since 2026-12-23, judged by "
            "pairs (the [solver] note): 0.58–0.98x the DEM steps on the small scenes' runs it "
            "changes, 0.60x on the default scene, 0.83x on the benchmark scene, every run "
            "PASSing its ensemble; a stored scene without the key (runs before) reads false"),
        Key("predictor", "str", _SOLVER.predictor, "first Newton iterate of a step: the previous "
            "step's increment scaled ('extrapolate'; the tangent's at the first step), or the "
            "committed tangent's solve ('tangent', as the authors)", choices=PREDICTORS),
        Key("perturbation", "float", _SOLVER.perturbation, "an ensemble member's seeded "
            "perturbation of each step's first Newton iterate (every free DOF × (1 + "
            "perturbation·ξ)): no physics, it reveals the path's scatter (femxdem ensemble; "
            "docs/ensemble.md); 0: none", lo=0.0, hi=0.1),
        Key("perturbation_seed", "int", _SOLVER.perturbation_seed, "the seed of that "
            "perturbation (an ensemble member's number)", lo=0),
        Key("iterate_bound", "float", _SOLVER.iterate_bound, "bounded Newton iterates (a trust "
            "region): a correction that would take any Gauss point's |∇Δu| beyond this many "
            "times the step's own size (its first iterate's, or the platen strain's) is scaled "
            "back onto the bound, which doubles each time it acts within an attempt; bounds "
            "what one RVE solve costs (its DEM steps scale with its increment). 0: unbounded; "
            "else >= 1 (docs/convergence.md)", lo=0.0, hi=1000.0),
        Key("anderson", "int", _SOLVER.anderson, "Anderson acceleration depth of the Newton steps (0: plain "
            "Newton with the eq. 9 tangent, as the authors)", lo=0, hi=20),
        Key("tangent_floor", "float", _SOLVER.tangent_floor, "add this fraction of the isotropic part of the "
            "initial mean RVE tangent to the Newton matrix (not to the stress): keeps K regular "
            "where RVEs lose contacts (extension at low mean stress)", lo=0.0, hi=1.0),
        Key("min_jacobian_ratio", "float", _SOLVER.min_jacobian_ratio, "stop when an element's min/max det J falls "
            "below this", lo=0.0, hi=1.0),
    ],
    "parallel": [
        Key("backend", "str", "local", "where RVEs live: local processes, MPI ranks, or this "
            "process (serial)", choices=("local", "mpi", "serial")),
        Key("workers", "int", 0, "worker processes for backend = 'local' (0: one per core)",
            lo=0, hi=4096),
        Key("transport", "str", "resident", "resident RVEs, or the authors' serialized scenes "
            "shipped on every call (the reference baseline)", choices=("resident", "serialized")),
    ],
    "outputs": [
        Key("fields", "strs", ["displacement", "eps_q", "eps_v", "stress", "void_ratio",
                               "mean_rotation"], "Gauss-point fields written (VTK, results.nc)",
            choices=FIELDS),
        Key("every", "int", 5, "write fields every k steps (and the last)", lo=1),
        Key("track", "gauss", "auto", "Gauss points whose histories are kept: list of ids, "
            "or 'auto' (the centre one and a corner one)"),
        Key("vtk", "bool", True, "write vtk/step_*.vtu"),
        Key("figures", "bool", True, "write figures/*.png"),
        Key("checkpoint_every", "int", 10, "write a restart checkpoint every k steps (0: never)",
            lo=0),
        Key("log", "bool", True, "record every RVE solve in rve_log.h5"),
    ],
    "effects": [
        Key("gravity", "bool", False, "body force ρ g (−z) on the specimen"),
        Key("gravity_density", "float", 1600.0, "bulk density for gravity (kg/m³)", positive=True),
        Key("random_field", "bool", False, "Gauss points take different packings "
            "(rve.realizations of them), which the paper did not attempt"),
        Key("rolling_resistance", "float", 0.0, "η_r: rolling friction of the contacts, the "
            "largest rolling moment over |f_n| r̄ (YADE's CohFrictMat moment law; 0: none, the "
            "paper's law). The packings are consolidated with it", lo=0.0, hi=10.0),
        Key("rolling_stiffness", "float", 1.0, "α_r: rolling stiffness k_r = α_r k_s r₁ r₂ "
            "(only with rolling_resistance > 0)", positive=True),
    ],
}


# what a reader of docs/scenes.md needs before a section's table
SECTION_NOTES: dict[str, str] = {
    "solver": (
        "The defaults are the reference scheme's settings, chosen by the ensemble verdict "
        "(docs/ensemble.md; numbers in docs/results.md). A setting replaces a default only "
        "when it passes the verdict on every judged scene (the small default scene, plane "
        "strain 1 × 1 × 2 with packing seed 3, the benchmark scene's first 10 steps) and costs "
        "fewer DEM steps than every ensemble member on each of them: a single run inside the "
        "members' spread is a draw, not a saving. Measured on the two small scenes: nothing "
        "cheaper passes on both. rtol_force 0.05 and 0.1 fail on both (the curve up to the "
        "peak 2–47 % of the peak too stiff), the noise-aware acceptance fails on the default "
        "scene (1.35 × T), the secant Newton matrix and the rate correction on plane strain "
        "(2.9 and 1.8 × T); Anderson depth 3 passes on both at 0.73× and 0.96× the members' "
        "median DEM steps, the second inside their range (0.92–1.09), so the depth stays 4. "
        "Every load step in two committed halves (substeps = 2) costs 0.45× and 0.55× the "
        "DEM steps and fails on both (2.10 and 2.26 × T, the curve before the peak). On the "
        "benchmark scene no check costs less than the members (0.97–1.11×). A setting that "
        "changes a run only from some event on (keep_cut, a cut's sub-step size kept for the "
        "later load steps: a run without a cut is the same run, bit for bit) is a draw where "
        "it differs and no information where it does not, so it is judged by pairs "
        "(studies/ensemble/paired.py; rule fixed 2026-12-23 before its runs were made): every member "
        "of the two small scenes' ensembles run again with it. It replaces a default when "
        "the verdict passes its paired runs (each against the ensemble without its pair) "
        "within the false-fail target (≤ 1 in 10), the sign test over the pairs makes it "
        "costlier on neither scene (one-sided 5 %), the pairs whose DEM steps differ, on "
        "both together, make it cheaper by that test, and on the scenes judged by one run "
        "(the benchmark scene, the default scene itself) it costs fewer DEM steps than "
        "every member. "
        "Measured on the members: on plane strain no pair differs (the members with a cut, "
        "2, 8 and 13, have it at the last load step; the others have none), on the small "
        "default scene 4 of 10, all 4 cheaper (0.62–0.92× the DEM steps): p = 0.0625, not cheaper at 5 %. Confirmation, fixed before its runs: "
        "the kept-out runs of both scenes whose reference run has a cut (small default "
        "10–11, 13–21; plane strain 15, 23) paired the same way (studies/ensemble/paired.py "
        "--kept-out), judged against the whole ensemble; keep_cut becomes the default if "
        "those pairs alone make it cheaper at 5 %, costlier on neither scene, and the "
        "verdict passes them within the false-fail target. Measured: 13 of 13 cheaper "
        "(small default 11 of 11 at 0.58–0.97× the DEM steps, plane strain 2 of 2 at 0.94 "
        "and 0.98×; p = 0.00012), every one PASSes (≤ 0.95 × T); with the benchmark scene "
        "(0.83× its members' median, below every member) and the default scene itself "
        "(0.60×, below every member) keep_cut is the default since 2026-12-23. Runs "
        "stored before lack the key and read it as false (CHANGED_DEFAULTS). The variants "
        "that never became a default (the displacement criterion, the secant Newton matrix "
        "and first iterate, the noise-aware convergence, cheap rounds and their rate "
        "correction) were deleted on 2026-12-24: one solver is left (docs/fem.md; the "
        "retired keys below)."),
}


class Retired(NamedTuple):
    """A scene key that was measured and deleted on ``date``. A document may still give it
    at ``value``, its old default (what every run did without it: stored scenes of old runs
    have it), and it is dropped; any other value is refused, saying ``why`` (the
    measurement, one line) and what is ``left`` for the same purpose."""

    value: Any
    date: str
    why: str
    left: str


# the one solver (2026-12-24): what the ensemble verdict measured and never made a default
_SECANT_WHY = ("a setting of the secant Newton matrix (solver.secant, retired with it: it "
               "FAILed plane strain at 2.9x T, docs/results.md)")
_SECANT_LEFT = ("the eq. 9 Newton matrix with solver.anderson and solver.tangent_floor; a "
                "learned Newton matrix: femxdem run --surrogate MODEL")
_NOISE_WHY = ("a setting of the noise-aware convergence (solver.noise_every, retired with it: "
              "it FAILed the small default scene at 1.35 x T, docs/results.md)")
_NOISE_LEFT = ("solver.rtol_force (a step commits only within it), solver.max_iterations, "
               "solver.max_cuts")
_CHEAP_LEFT = ("every Newton round at the scene's DEM rate (rve.steps_per_strain); "
               "solver.iterate_bound bounds what one round costs")
ONE_SOLVER = "2026-12-24"

RETIRED: dict[tuple[str, str], Retired] = {
    ("solver", "stall_cut"): Retired(
        False, "2026-12-18", "stopping a Newton attempt at a stalled tail and cutting from "
        "its best iterate lost: on the small default scene (one run) the sub-steps' tails "
        "stalled at the same floor, cuts cascaded to 1/16 sub-steps at step 6, the run was "
        "stopped unfinished", "solver.max_cuts (step cuts)"),
    ("solver", "two_pass"): Retired(
        False, "2026-12-18", "cheap rounds continuing by corrections from the previous "
        "trial's RVE state gained nothing: on the 60-particle test scene (one run) 4.25 "
        "full-solve equivalents per step against 4.24 without it (the straight re-solves "
        "gave rf 0.049-0.072)", _CHEAP_LEFT),
    ("solver", "rtol_disp"): Retired(
        0.01, ONE_SOLVER, "the authors' ||δu||/||Δu|| tolerance, read only by solver.criterion "
        "= 'disp', 'both' or 'either' (retired with it)", "solver.rtol_force (||δu||/||Δu|| "
        "is still recorded per iteration: the records' disp_residuals)"),
    ("solver", "criterion"): Retired(
        "force", ONE_SOLVER, "the force criterion is the only one the defaults and every "
        "ensemble verdict were measured with (solver.rtol_force, docs/results.md); the "
        "displacement criterion ('disp', 'both', 'either') never decided a judged run",
        "solver.rtol_force"),
    ("solver", "secant"): Retired(
        False, ONE_SOLVER, "the secant Newton matrix (eq. 9 softened along each Gauss point's "
        "increments) measured on the small default scene (one run, mode 'iterate'): PASS at "
        "1.07x the ensemble members' cost, FAIL on plane strain (pre-peak ε_v 2.9x T) at "
        "0.85x (docs/results.md)", _SECANT_LEFT),
    ("solver", "secant_floor"): Retired(0.2, ONE_SOLVER, _SECANT_WHY, _SECANT_LEFT),
    ("solver", "secant_mode"): Retired("committed", ONE_SOLVER, _SECANT_WHY, _SECANT_LEFT),
    ("solver", "noise_every"): Retired(
        0, ONE_SOLVER, "the noise-aware acceptance of stalled Newton tails (the DEM map's "
        "residual noise σ̂ measured, tails within rtol_force + noise_k·σ̂ accepted) FAILed the "
        "ensemble verdict on the small default scene alone (1.35 x T) and with the secant "
        "matrix in 1 of 3 runs (1.30 x T), at 0.56-0.66x the members' DEM steps; on plane "
        "strain it passed at 1.00x, saving nothing (docs/results.md)", _NOISE_LEFT),
    ("solver", "noise_k"): Retired(2.0, ONE_SOLVER, _NOISE_WHY, _NOISE_LEFT),
    ("solver", "noise_cap"): Retired(1.0, ONE_SOLVER, _NOISE_WHY, _NOISE_LEFT),
    ("solver", "stagnation"): Retired(2, ONE_SOLVER, _NOISE_WHY, _NOISE_LEFT),
    ("solver", "anderson_noise"): Retired(True, ONE_SOLVER, _NOISE_WHY,
                                          "solver.anderson (the mixing depth)"),
    ("solver", "anderson_restart"): Retired(
        0.0, ONE_SOLVER, "restarting the Anderson history when the residual rises, a companion "
        "of the noise-aware convergence (solver.noise_every, retired with it: it FAILed the "
        "small default scene at 1.35 x T), never measured to pay",
        "solver.anderson (the mixing depth)"),
    ("solver", "trial_rate"): Retired(
        1.0, ONE_SOLVER, "cheap rounds (Newton's rounds at trial_rate × the DEM rate, the "
        "converged iterate solved again at the scene's rate) measured at 0.3 on the small "
        "default scene (3 runs): PASS, but 1.11x the members' DEM steps; after the peak no "
        "re-solve passed at once (0 of 33, rf median 0.058)", _CHEAP_LEFT),
    ("solver", "rate_correction"): Retired(
        0, ONE_SOLVER, "the rate correction of cheap rounds measured with trial_rate 0.3 on "
        "the small default scene (3 runs): PASS, 0.84x the members' DEM steps (inside their "
        "spread, 0.76-1.23); on plane strain FAIL (pre-peak σ_a 1.79x T) at 0.83x",
        _CHEAP_LEFT),
}


class RetiredValue(NamedTuple):
    """A value of a kept key that was measured and deleted on ``date``: refused, saying
    ``why`` and what is ``left``."""

    date: str
    why: str
    left: str


RETIRED_VALUES: dict[tuple[str, str, Any], RetiredValue] = {
    ("solver", "predictor", "secant"): RetiredValue(
        ONE_SOLVER, "the secant first iterate (one linear solve with every point's committed "
        "tangent softened along its last increment) was never judged by the ensemble; on the "
        "dilatant law of surrogate/synthetic.py its first residuals were 0.11-0.12 against "
        "extrapolation's 0.04 (a rank-one scaling along the increment cannot give the "
        "lateral, dilatant part of the stress change: docs/fem.md)",
        "solver.predictor = \"extrapolate\" (the default) or \"tangent\"; a learned first "
        "iterate: femxdem run --surrogate MODEL (kind response)"),
}


CHANGED_DEFAULTS: dict[tuple[str, str], Any] = {
    # true from 2026-12-23 (chosen by the ensembles: SECTION_NOTES["solver"]); the key came
    # on 2026-12-22, so runs stored before lack it and ran without it
    ("solver", "keep_cut"): False,
}
"""Keys whose default changed after runs had been stored without them: {key: old default}
(:func:`as_stored`). A key added with a default that keeps the old behaviour needs no
entry; a default changed later does, or old runs would read as another scene."""


def _same_value(given, old) -> bool:
    """``given`` is ``old``: a bool only as that bool, a number as that number (1 reads as
    1.0, as the key read it), a string as that string."""
    if isinstance(old, bool) or isinstance(given, bool):
        return given is old
    if isinstance(old, numbers.Real):
        return isinstance(given, numbers.Real) and given == old
    return type(given) is type(old) and given == old


def _drop_retired(raw, what: str, refuse: bool = True):
    """``raw`` without the :data:`RETIRED` keys it gives at their old value (which keeps
    the behaviour: dropped silently); SceneError for one at any other value, and for a
    :data:`RETIRED_VALUES` value of a kept key (``refuse=False``: dropped too, the value
    read as the key's default)."""
    if not isinstance(raw, dict):
        return raw   # validate_table names it
    out = dict(raw)
    for (sec, key), r in RETIRED.items():
        table = out.get(sec)
        if not isinstance(table, dict) or key not in table:
            continue
        value = table[key]
        if refuse and not _same_value(value, r.value):
            raise SceneError(
                f"{what}: [{sec}].{key} was deleted on {r.date}: {r.why}. Only its old value "
                f"{_toml_value(r.value)} is accepted (and ignored), got {_toml_value(value)}; "
                f"what is left: {r.left}")
        out[sec] = {k: v for k, v in table.items() if k != key}
    for (sec, key, value), r in RETIRED_VALUES.items():
        table = out.get(sec)
        if isinstance(table, dict) and key in table and _same_value(table[key], value):
            if refuse:
                raise SceneError(f"{what}: [{sec}].{key} = {_toml_value(value)} was deleted "
                                 f"on {r.date}: {r.why}; what is left: {r.left}")
            out[sec] = {k: v for k, v in table.items() if k != key}
    return out


@dataclass(frozen=True)
class Scene:
    """A validated scene: ``scene.loading.test`` etc. (sections as read-only namespaces)."""

    data: dict
    source: str = ""
    path: str = ""

    def __getattr__(self, section):
        try:
            return Section(section, self.data[section])
        except KeyError:
            raise AttributeError(section) from None

    @property
    def schedule(self) -> dict:
        """The [loading] keys of the load steps, as keyword arguments of
        coupled.fem.newton.load_schedule and axial_loading (after axial_strain)."""
        ld = self.data["loading"]
        return dict(n_steps=ld["steps"], first_step=ld["first_step"], growth=ld["growth"],
                    targets=ld["strain_targets"])

    @property
    def load_schedule(self) -> list[float]:
        """The |ε_a| increment of every load step (uniform, graded or listed: [loading])."""
        return load_schedule(self.data["loading"]["axial_strain"], **self.schedule)

    @property
    def load_steps(self) -> int:
        """The number of load steps of the run (loading.steps only for uniform steps):
        step k of the outputs is the k-th step of :attr:`load_schedule`."""
        return len(self.load_schedule)

    @property
    def load_strains(self) -> list[float]:
        """|ε_a| at the end of every load step: the running sums of :attr:`load_schedule`,
        the last one loading.axial_strain itself (not its sum's round-off)."""
        out, total = [], 0.0
        for s in self.load_schedule:
            total += s
            out.append(total)
        out[-1] = self.data["loading"]["axial_strain"]
        return out

    def first_steps_loading(self, n: int) -> dict:
        """Overrides {"loading.key": value} that run only the first ``n`` load steps of this
        scene with the same increments (0 or more than it has: all), for a benchmark or a
        band: uniform steps as n steps to n/steps of the strain, others as listed targets."""
        ld = self.data["loading"]
        if not ld["first_step"] and not ld["strain_targets"]:
            n = n or ld["steps"]
            return {"loading.steps": n,
                    "loading.axial_strain": ld["axial_strain"] * n / ld["steps"]}
        strains = self.load_strains[:n or None]
        return {"loading.strain_targets": strains, "loading.axial_strain": strains[-1],
                "loading.first_step": 0.0}

    @property
    def diagnostics(self) -> tuple[str, ...]:
        """RVE diagnostics the outputs need (nothing else is computed)."""
        return tuple(f for f in self.data["outputs"]["fields"] if f in DIAGNOSTIC_FIELDS)

    def to_toml(self) -> str:
        lines = []
        for sec, keys in SECTIONS.items():
            lines.append(f"[{sec}]")
            for k in keys:
                lines.append(f"{k.name} = {_toml_value(self.data[sec][k.name])}")
            lines.append("")
        return "\n".join(lines)


class Section:
    def __init__(self, name, values):
        self._name, self._values = name, values

    def __getattr__(self, key):
        try:
            return self._values[key]
        except KeyError:
            raise AttributeError(f"[{self._name}] has no key {key!r}") from None


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


# --------------------------------------------------------------------------- one setting

def key_spec(section: str, key: str) -> Key:
    """The declaration of ``[section].key`` (type, default, bounds, meaning)."""
    try:
        return next(k for k in SECTIONS[section] if k.name == key)
    except (KeyError, StopIteration):
        raise KeyError(f"no scene key [{section}].{key}") from None


def default(section: str, key: str) -> Any:
    """The default of ``[section].key`` (a fresh copy for lists)."""
    return _fresh(key_spec(section, key).default)


def _fresh(value):
    return list(value) if isinstance(value, list) else value  # no scene shares a default list


def bounds(section: str, key: str) -> tuple[float | None, float | None]:
    """Inclusive (lo, hi) of a number key, None where open; a ``positive`` key gives lo = 0
    and refuses 0 itself (an ``above`` key: lo = above, refused itself): :func:`check_value`
    applies all of it."""
    spec = key_spec(section, key)
    lo = spec.lo
    if lo is None:
        lo = spec.above if spec.above is not None else 0.0 if spec.positive else None
    return lo, spec.hi


def check_value(section: str, key: str, value, what: str = "scene", label: str | None = None):
    """``value`` checked as the scene checks ``[section].key`` (returned as int, float, ...);
    SceneError ``"{what}: {label} must ..."``, label ``[section].key`` unless given."""
    try:
        return _coerce(key_spec(section, key), value)
    except _Invalid as bad:
        raise SceneError(f"{what}: {label or f'[{section}].{key}'} {bad}") from None


# --------------------------------------------------------------------------- checks of one value

class _Invalid(Exception):
    """What is wrong with a value ("must be >= 1, got 0"); the caller names the key."""

    def __init__(self, msg: str, label: str = ""):
        super().__init__(msg)
        self.label = label


def _number(v, integer: bool):
    # bool is an int to Python, never to a scene; numpy scalars are numbers (PackingSpec)
    ok = isinstance(v, numbers.Integral if integer else numbers.Real)
    if isinstance(v, bool) or not ok or (not integer and not math.isfinite(v)):
        raise _Invalid(f"must be {'an integer' if integer else 'a finite number'}, got {v!r}")
    return int(v) if integer else float(v)


def _check_bounds(spec: Key, v, given):
    # the message shows what the user gave (0), not its coerced form (0.0)
    if spec.positive and not v > 0:
        raise _Invalid(f"must be > 0, got {given!r}")
    if spec.above is not None and not v > spec.above:
        raise _Invalid(f"must be > {spec.above}, got {given!r}")
    if spec.lo is not None and v < spec.lo:
        raise _Invalid(f"must be >= {spec.lo}, got {given!r}")
    if spec.hi is not None and v > spec.hi:
        raise _Invalid(f"must be <= {spec.hi}, got {given!r}")


def _coerce_scalar(spec: Key, kind: str, v):
    if kind in ("float", "int"):
        x = _number(v, integer=kind == "int")
        _check_bounds(spec, x, v)
        return x
    if kind == "bool":
        if not isinstance(v, bool):
            raise _Invalid(f"must be true or false, got {v!r}")
        return v
    if not isinstance(v, str):
        raise _Invalid(f"must be a string, got {v!r}")
    if spec.choices and v not in spec.choices:
        raise _Invalid(f"must be one of {list(spec.choices)}, got {v!r}")
    if spec.pattern and not re.fullmatch(spec.pattern[0], v):
        raise _Invalid(f"must be {spec.pattern[1]}, got {v!r}")
    return v


def _coerce_gauss(v):
    if v == "auto":
        return v
    if not isinstance(v, list) or not all(isinstance(i, int) and not isinstance(i, bool)
                                           and i >= 0 for i in v):
        raise _Invalid(f"must be 'auto' or a list of Gauss point ids >= 0, got {v!r}")
    return list(v)


_ITEM_KIND = {"floats": "float", "ints": "int", "strs": "str"}


def _coerce_list(spec: Key, v):
    if not isinstance(v, list):
        raise _Invalid(f"must be a list, got {v!r}")
    if spec.length and len(v) not in spec.length:
        raise _Invalid(f"must have {' or '.join(map(str, spec.length))} entries, got {len(v)}")
    item = _ITEM_KIND[spec.kind]
    for x in v:
        if item == "str" and (not isinstance(x, str) or (spec.choices and x not in spec.choices)):
            raise _Invalid(f"entries must be among {list(spec.choices)}, got {x!r}")
    return [_coerce_scalar(spec, item, x) for x in v]


def _coerce(spec: Key, v):
    """``v`` as ``spec`` declares it, or _Invalid saying what is wrong."""
    if spec.kind == "gauss":
        return _coerce_gauss(v)
    if spec.kind in _ITEM_KIND:
        return _coerce_list(spec, v)
    return _coerce_scalar(spec, spec.kind, v)


# --------------------------------------------------------------------------- checks across keys
# (shared with rve_sampling.packing.PackingSpec, so both refuse with the same words)

def radius_order_problem(radius_min: float, radius_max: float) -> str | None:
    """What is wrong with a uniform radius range, or None."""
    if radius_min > radius_max:
        return f"({radius_min}) must be <= rve.radius_max ({radius_max})"
    return None


def psd_problem(pairs) -> str | None:
    """What is wrong with a size distribution [(radius, cumulative fraction), ...], or None."""
    if len(pairs) < 2 or not all(isinstance(p, (tuple, list)) and len(p) == 2 for p in pairs):
        return "must list at least two (radius, cumulative fraction) pairs"
    radii, fractions = [p[0] for p in pairs], [p[1] for p in pairs]
    if radii[0] <= 0 or any(b <= a for a, b in zip(radii, radii[1:])):
        return "radii must be > 0 and increasing"
    if (fractions[0] != 0.0 or fractions[-1] != 1.0
            or any(b < a for a, b in zip(fractions, fractions[1:]))):
        return "fractions must rise from 0 to 1"
    return None


def _fail(sec, key, msg):
    raise _Invalid(msg, f"[{sec}].{key}")


def _check_specimen(d):
    sp = d["specimen"]
    n_size = 3 if sp["shape"] == "cube" else 2
    if len(sp["size"]) != n_size:
        _fail("specimen", "size", f"must have {n_size} entries for shape = '{sp['shape']}' "
              f"({'[lx, ly, lz]' if n_size == 3 else '[diameter, height]'}), "
              f"got {sp['size']}")
    if sp["shape"] == "cylinder" and d["loading"]["test"] == "pbc":
        _fail("loading", "test", "'pbc' needs the cube specimen (y faces held), got the cylinder")


def _check_rve(d):
    r = d["rve"]
    problem = radius_order_problem(r["radius_min"], r["radius_max"])
    if problem:
        _fail("rve", "radius_min", problem)
    if r["distribution"] == "psd":
        if len(r["psd"]) % 2:
            _fail("rve", "psd", "must be a flat list of (radius, fraction) pairs: r1, F1, r2, F2, ...")
        problem = psd_problem(list(zip(r["psd"][0::2], r["psd"][1::2])))
        if problem:
            _fail("rve", "psd", problem)
    if d["effects"]["random_field"] and r["realizations"] < 2:
        _fail("rve", "realizations", "must be >= 2 when effects.random_field = true")


def _check_weak_zone(d):
    sp, wz = d["specimen"], d["weak_zone"]
    nz = sp["elements"][2]
    bad = [z for z in wz["rows"] if not 0 <= z < nz]
    if bad:
        _fail("weak_zone", "rows", f"must be element layers in [0, {nz - 1}], got {bad}")
    if wz["x_columns"]:
        if sp["shape"] != "cube":
            _fail("weak_zone", "x_columns", "applies to the cube only")
        nx = sp["elements"][0]
        bad = [i for i in wz["x_columns"] if not 0 <= i < nx]
        if bad:
            _fail("weak_zone", "x_columns", f"must be element columns in [0, {nx - 1}], got {bad}")


def _check_effects(d):
    eff = d["effects"]
    if eff["rolling_stiffness"] != 1.0 and eff["rolling_resistance"] == 0.0:
        _fail("effects", "rolling_stiffness", "is used only with effects.rolling_resistance > 0")
    if eff["rolling_resistance"] > 0.0 and d["material"]["kind"] != "dem":
        _fail("effects", "rolling_resistance", "is a contact law of the RVEs: needs "
              "material.kind = 'dem'")


def _check_loading(d):
    ld = d["loading"]
    a, first, growth, targets = (ld["axial_strain"], ld["first_step"], ld["growth"],
                                 ld["strain_targets"])
    uniform = a / ld["steps"]
    if targets:
        if first > 0:
            _fail("loading", "strain_targets", f"cannot be combined with loading.first_step "
                  f"(got first_step = {first!r}): give the steps' strains or grade them, "
                  f"not both")
        for x, y in zip(targets, targets[1:]):
            if not y > x:
                _fail("loading", "strain_targets", f"must be strictly increasing, got {x!r} "
                      f"then {y!r}")
        if not math.isclose(targets[-1], a, rel_tol=1e-12, abs_tol=0.0):
            _fail("loading", "strain_targets", f"must end at loading.axial_strain ({a!r}), "
                  f"got {targets[-1]!r} last")
        if len(targets) > MAX_LOAD_STEPS:
            _fail("loading", "strain_targets", f"must list at most {MAX_LOAD_STEPS} steps, "
                  f"got {len(targets)}")
    if not targets and first > 0:
        if not first < uniform:
            _fail("loading", "first_step", f"must be < loading.axial_strain / loading.steps "
                  f"(the uniform step, {uniform!r}), got {first!r}")
        graded = math.ceil(math.log(uniform / first) / math.log(growth))   # before the build
        if graded + ld["steps"] > MAX_LOAD_STEPS:
            _fail("loading", "first_step", f"with loading.growth = {growth!r} gives {graded} "
                  f"graded steps before the uniform ones, more than {MAX_LOAD_STEPS} load "
                  f"steps in all (got first_step = {first!r})")


def _check_parallel_and_outputs(d):
    if d["parallel"]["transport"] == "serialized" and d["parallel"]["backend"] == "serial":
        _fail("parallel", "transport", "'serialized' needs worker processes (backend local or mpi)")
    if d["material"]["kind"] != "dem":
        dem_only = [f for f in d["outputs"]["fields"] if f in DIAGNOSTIC_FIELDS]
        if dem_only:
            _fail("outputs", "fields", f"{dem_only} need material.kind = 'dem'")


def _check_solver(d):
    sv = d["solver"]
    if 0.0 < sv["iterate_bound"] < 1.0:
        _fail("solver", "iterate_bound", f"must be 0 (unbounded) or >= 1 (a bound below the "
              f"step's own size would stop Newton short), got {sv['iterate_bound']!r}")


_CROSS_CHECKS = (_check_specimen, _check_rve, _check_weak_zone, _check_loading, _check_effects,
                 _check_parallel_and_outputs, _check_solver)


# --------------------------------------------------------------------------- documents

def validate_table(raw: dict, sections: dict[str, list[Key]], what: str = "scene") -> dict:
    """Every section and key of a parsed TOML document checked against ``sections``;
    defaults filled in. Errors name ``[section].key`` and what is allowed."""
    if not isinstance(raw, dict):
        raise SceneError(f"{what}: the document must be a TOML table")
    unknown = [s for s in raw if s not in sections]
    if unknown:
        raise SceneError(f"{what}: unknown section(s) {unknown}; allowed: {list(sections)}")
    return {sec: _validate_section(raw.get(sec, {}), sec, keys, what)
            for sec, keys in sections.items()}


def _validate_section(given, sec: str, keys: list[Key], what: str) -> dict:
    if not isinstance(given, dict):
        raise SceneError(f"{what}: [{sec}] must be a table")
    names = {k.name for k in keys}
    extra = [k for k in given if k not in names]
    if extra:
        raise SceneError(f"{what}: unknown key(s) {extra} in [{sec}]; allowed: {sorted(names)}")
    out = {}
    for k in keys:
        try:
            out[k.name] = _coerce(k, given[k.name]) if k.name in given else _fresh(k.default)
        except _Invalid as bad:
            raise SceneError(f"{what}: [{sec}].{k.name} {bad}") from None
    return out


def validate_scene(raw: dict, source: str = "", path: str = "", reading: bool = False) -> Scene:
    """Check every section and key of a parsed TOML document; fill defaults. ``reading``:
    a stored run read for its records (a report), never to run: its retired keys are
    dropped whatever their value, a retired value of a kept key reads as the default."""
    what = f"scene {path}" if path else "scene"
    data = validate_table(_drop_retired(raw, what, refuse=not reading), SECTIONS, what)
    try:
        for check in _CROSS_CHECKS:
            check(data)
    except _Invalid as bad:
        raise SceneError(f"{what}: {bad.label} {bad}") from None
    return Scene(data, source, path)


def _read_scene_text(path: Path) -> str:
    """The text of a scene file, refusing what cannot be one (naming the file)."""
    if path.is_dir():
        raise SceneError(f"scene {path}: is a directory, not a scene file (give SCENE.toml)")
    if not path.exists():
        raise SceneError(f"scene file not found: {path}")
    try:
        blob = path.read_bytes()
    except OSError as exc:
        raise SceneError(f"scene {path}: cannot be read: {exc.strerror}") from None
    nul = blob.find(b"\0")
    if nul >= 0:  # valid UTF-8 can still be binary: TOML allows no NUL
        raise SceneError(f"scene {path}: is not a TOML text file (binary: a NUL byte at "
                         f"offset {nul})")
    try:
        return blob.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SceneError(f"scene {path}: is not a TOML text file (not UTF-8 at byte "
                         f"{exc.start})") from None


def load_scene(path: str | Path, overrides: dict | None = None, reading: bool = False) -> Scene:
    """Read and validate a scene file; ``overrides`` = {"section.key": value}. A run
    folder's own ``scene.toml`` (beside its ``run.json``) is read as that run ran
    (:func:`as_stored`)."""
    path = Path(path)
    text = _read_scene_text(path)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"scene {path}: is not valid TOML: {exc}") from None
    if not raw:  # else a blank file would silently run the default scene
        raise SceneError(f"scene {path}: empty file; a scene needs at least [scene] name = "
                         f"\"...\" (every other key has a default: see docs/scenes.md)")
    if path.name == "scene.toml" and (path.parent / "run.json").exists():
        raw = as_stored(raw)
    for dotted, value in (overrides or {}).items():
        sec, _, key = dotted.partition(".")
        table = raw.setdefault(sec, {})
        if isinstance(table, dict):  # not a table: validate_table names it
            table[key] = value
    return validate_scene(raw, text, str(path), reading)


def scene_from_text(text: str) -> Scene:
    return validate_scene(tomllib.loads(text), text)


def stored_scene_from_text(text: str, reading: bool = False) -> Scene:
    """A run's stored scene text (run.json, scene.toml, results.nc) as that run ran
    (``reading``: :func:`validate_scene`)."""
    return validate_scene(as_stored(tomllib.loads(text)), text, reading=reading)


def as_stored(raw: dict) -> dict:
    """``raw``, a run's stored scene, with each :data:`CHANGED_DEFAULTS` key it lacks at
    the old default. A stored scene gives every key the code had when the run started
    (``Scene.to_toml``), so a key it lacks came later, and the run went by its old
    default; a scene a user writes takes today's."""
    out = {sec: dict(table) if isinstance(table, dict) else table
           for sec, table in raw.items()}
    for (sec, key), old in CHANGED_DEFAULTS.items():
        table = out.get(sec)
        if isinstance(table, dict):   # a stored scene has every section
            table.setdefault(key, old)
    return out


# --------------------------------------------------------------------------- docs/scenes.md

REGENERATE = ".venv/bin/python -m coupled.scene > docs/scenes.md"


def _allowed(k: Key) -> str:
    allowed = []
    if k.choices:
        allowed.append(" / ".join(f"`{c}`" for c in k.choices))
    if k.positive:
        allowed.append("> 0")
    if k.above is not None:
        allowed.append(f"> {k.above}")
    if k.lo is not None:
        allowed.append(f">= {k.lo}")
    if k.hi is not None:
        allowed.append(f"<= {k.hi}")
    if k.length:
        allowed.append(f"{' or '.join(map(str, k.length))} entries")
    if k.pattern:
        allowed.append(k.pattern[1])
    return ", ".join(allowed)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")  # |e - e0| and max|∇Δu| would split the table row


def reference_markdown() -> str:
    """docs/scenes.md: every section and key with type, default and allowed values."""
    out = ["# Scene reference", "",
           f"Generated from `coupled/scene.py` by `{REGENERATE}`: do not edit by hand "
           "(`tests/test_scene.py` fails when the two differ).", "",
           "A scene is a TOML file; every key is optional (defaults below), but an empty file "
           "is refused. Unknown sections or keys, wrong types and values outside the allowed "
           "range are refused before any DEM runs, with a message naming `[section].key`, "
           "what is allowed and what was given.", ""]
    for sec, keys in SECTIONS.items():
        out += [f"## [{sec}]", ""] + ([SECTION_NOTES[sec], ""] if sec in SECTION_NOTES else [])
        out += ["| key | type | default | allowed | meaning |", "|---|---|---|---|---|"]
        out += [f"| `{k.name}` | {k.kind} | `{_toml_value(k.default)}` | {_allowed(k)} | "
                f"{_cell(k.doc)} |" for k in keys]
        out.append("")
    out += ["## Retired keys", "",
            "Measured and deleted. A scene may still give one at its old value (stored scenes "
            "of older runs do), which changes nothing and is ignored; any other value is "
            "refused, with the date, the measurement and what is left.", "",
            "| key | accepted value | deleted | why | what is left |", "|---|---|---|---|---|"]
    out += [f"| `[{sec}].{key}` | `{_toml_value(r.value)}` | {r.date} | {_cell(r.why)} | "
            f"{_cell(r.left)} |" for (sec, key), r in RETIRED.items()]
    out += ["", "Retired values of kept keys (refused):", "",
            "| key = value | deleted | why | what is left |", "|---|---|---|---|"]
    out += [f"| `[{sec}].{key} = {_toml_value(v)}` | {r.date} | {_cell(r.why)} | "
            f"{_cell(r.left)} |" for (sec, key, v), r in RETIRED_VALUES.items()]
    out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    print(reference_markdown())
