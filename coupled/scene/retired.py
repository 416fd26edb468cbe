"""The retired keys and values (measured and deleted: :data:`RETIRED`,
:data:`RETIRED_VALUES`), the keys whose default changed after runs were stored without them
(:data:`CHANGED_DEFAULTS`), and how a document and a run's stored scene read with them
(:func:`drop_retired`, :func:`as_stored`).
"""
from __future__ import annotations

import numbers
from typing import Any, NamedTuple

from .keys import SceneError, toml_value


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
    # 4 from 2026-12-24 (the refinement study, docs/convergence.md); the key came the same
    # day, so runs stored before lack it and ran unbounded
    ("solver", "iterate_bound"): 0.0,
    # 4 from 2026-12-24 (the refinement study); runs stored before the key came ran whole
    # steps. (rtol_force changed that day too, 0.03 -> 0.01, but every stored scene has it)
    ("solver", "substeps"): 1,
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


def drop_retired(raw, what: str, refuse: bool = True):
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
                f"{toml_value(r.value)} is accepted (and ignored), got {toml_value(value)}; "
                f"what is left: {r.left}")
        out[sec] = {k: v for k, v in table.items() if k != key}
    for (sec, key, value), r in RETIRED_VALUES.items():
        table = out.get(sec)
        if isinstance(table, dict) and key in table and _same_value(table[key], value):
            if refuse:
                raise SceneError(f"{what}: [{sec}].{key} = {toml_value(value)} was deleted "
                                 f"on {r.date}: {r.why}; what is left: {r.left}")
            out[sec] = {k: v for k, v in table.items() if k != key}
    return out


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
