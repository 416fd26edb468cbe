"""Coercion and validation: one value against its key (:func:`check_value`; :func:`key_spec`,
:func:`default`, :func:`bounds` read the declaration), the checks across keys
(:data:`_CROSS_CHECKS`, :func:`cross_check`; :func:`psd_problem` and
:func:`radius_order_problem` are shared with rve_sampling.packing), and a whole document
against a key table (:func:`validate_table`). A wrong value or an unknown key is refused with
a message naming ``[section].key``, what is allowed and what was given.
"""
from __future__ import annotations

import math
import numbers
import re
from typing import Any

from .keys import DIAGNOSTIC_FIELDS, MAX_LOAD_STEPS, SECTIONS, Key, SceneError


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


def cross_check(data: dict, what: str = "scene") -> None:
    """SceneError ``"{what}: [section].key ..."`` for the first of :data:`_CROSS_CHECKS` that
    ``data`` (a validated document, :func:`validate_table`) fails."""
    try:
        for check in _CROSS_CHECKS:
            check(data)
    except _Invalid as bad:
        raise SceneError(f"{what}: {bad.label} {bad}") from None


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
