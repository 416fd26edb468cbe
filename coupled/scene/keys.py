"""The key table: every scene setting's type, default, bounds and meaning (:data:`SECTIONS`),
the notes a reader of docs/scenes.md needs before a section's table (:data:`SECTION_NOTES`),
and how a value is written in a scene's TOML (:func:`toml_value`).

:data:`SECTIONS` is the one source of every setting: the validator
(:mod:`coupled.scene.validate`), the stored scene (``Scene.to_toml``) and docs/scenes.md
(:mod:`coupled.scene.reference`) all read it, so none can drift from another.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..dem.rve import DIAGNOSTICS
from ..fem.options import PREDICTORS, REFERENCE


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

# the [solver] defaults: the converged reference (coupled.fem.options.REFERENCE, one source)
_SOLVER = REFERENCE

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
        Key("rtol_force", "float", _SOLVER.rtol_force, "force residual / reaction for "
            "convergence. 0.01 since 2026-12-24 (the refinement study, docs/convergence.md): "
            "on the small default scene the peak σ_a falls 348 → 327 → 316 → 312 → 308 → 308 kPa "
            "at 0.1 / 0.05 / 0.03 / 0.02 / 0.01 / 0.005 (first order, the limit 304.5 ± 0.6 "
            "kPa; the packing σ 8.1 kPa); loose tolerances stop early on the stiff side. 0.03 "
            "before (stored scenes say which)", positive=True),
        Key("max_iterations", "int", _SOLVER.max_iter, "Newton iterations per attempt; <= 200 bounds the RVE "
            "solves of one attempt", lo=1, hi=200),
        Key("max_cuts", "int", _SOLVER.max_cuts, "halvings of a step that does not converge; <= 20 (a step "
            "halved 20 times is 1e-6 of itself)", lo=0, hi=20),
        Key("substeps", "int", _SOLVER.substeps, "equal committed sub-steps each load step is "
            "applied in (outputs and the ensemble's verdict read the load-step ends); <= 16, so "
            "a sub-step can still be cut twice above 1/64 of its load step. 4 since 2026-12-24 "
            "(the refinement study: at rtol_force 0.01 whole steps cost 1.7x the DEM steps of "
            "quarter steps and were cut, one member stopped; 1, 2, 4, 8 parts agree within the "
            "members' scatter on the small default scene). 1 before (stored scenes without "
            "the key read 1)", lo=1, hi=16),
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
        "The defaults since 2026-12-24 are the converged reference's setting, chosen by the "
        "refinement study (docs/convergence.md; `femxdem convergence studies/refinement/"
        "default.toml`): rtol_force 0.01, substeps 4, iterate_bound 4, with the scenes' 3e5 "
        "DEM steps per unit strain. Its summed distance to the three knobs' limits on the "
        "small default scene: 1.1 packing σ on the peak σ_a (σ = 8.1 kPa over 4 packings), "
        "1.2 on the mean σ_a before the peak, 0.8 after it; the settings before (rtol_force "
        "0.03, whole steps) 2.0 / 2.3 / 1.2 σ, at 1.4× the DEM steps. On small plane strain "
        "(seed 3) the old 0.03 put the peak 11.8 % (3.1 σ, σ = 20.3 kPa) above the tolerance's "
        "limit, 0.01 0.8 σ (the DEM rate not refined there). "
        "Before that date, the defaults were the reference scheme's settings, chosen by the ensemble verdict "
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


def toml_value(v) -> str:
    """``v`` as a TOML value (a stored scene's line, a message, docs/scenes.md)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)
