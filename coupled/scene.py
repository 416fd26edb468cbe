"""Scenes: one TOML file says everything a coupled run does; validated before any DEM runs.

Every key has a declared type, default and allowed values (:data:`SECTIONS`); a wrong value
or an unknown key is refused with a message naming ``[section].key`` and what is allowed.
The scene reference in docs/scenes.md is generated from the same table
(:func:`reference_markdown`), so the two cannot drift apart.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .dem.engine import DIAGNOSTICS



class SceneError(ValueError):
    """A scene value that is not allowed; the message names the field."""


@dataclass(frozen=True)
class Key:
    name: str
    kind: str                 # float | int | bool | str | floats | ints | strs | gauss
    default: Any
    doc: str
    choices: tuple = ()
    lo: float | None = None   # inclusive bounds for numbers (and list items)
    hi: float | None = None
    length: tuple = ()        # allowed list lengths
    positive: bool = False    # > 0 strictly


def _k(*a, **kw):
    return Key(*a, **kw)


DIAGNOSTIC_FIELDS = tuple(d for d in DIAGNOSTICS if d != "contacts")  # the stored ones
FIELDS = ("displacement", "eps_q", "eps_v", "stress", "p", "q") + DIAGNOSTIC_FIELDS

SECTIONS: dict[str, list[Key]] = {
    "scene": [
        _k("name", "str", "scene", "name used in reports"),
        _k("seed", "int", 1, "seed of every random choice not seeded elsewhere", lo=0),
    ],
    "specimen": [
        _k("shape", "str", "cube", "specimen shape", choices=("cube", "cylinder")),
        _k("size", "floats", [0.05, 0.05, 0.1],
           "cube: [lx, ly, lz]; cylinder: [diameter, height] (m)", length=(2, 3), positive=True),
        _k("elements", "ints", [2, 2, 4],
           "cube: [nx, ny, nz]; cylinder: [n_core, n_ring, n_z] (square core n_core×n_core "
           "blocks, n_ring element layers in each of the 4 ring blocks, n_z layers; "
           "n_core² + 4·n_core·n_ring elements per layer)", length=(3,), lo=1, hi=64),
    ],
    "material": [
        _k("kind", "str", "dem", "constitutive response at the Gauss points",
           choices=("dem", "linear_elastic")),
        _k("E", "float", 1.0e8, "Young's modulus for linear_elastic (Pa)", positive=True),
        _k("nu", "float", 0.25, "Poisson's ratio for linear_elastic", lo=-0.99, hi=0.499),
    ],
    "rve": [
        _k("particles", "int", 300, "particles per RVE (the paper: 1000)", lo=10),
        _k("void_ratio", "float", 0.528, "target e0 of the consolidated packing", lo=0.35, hi=1.2),
        _k("pressure", "float", 1.0e5, "consolidation pressure p0 (Pa)", positive=True),
        _k("seed", "int", 1, "packing seed (realization)", lo=0),
        _k("realizations", "int", 1,
           "distinct packings (seeds seed, seed+1, ...); Gauss points take them in turn "
           "only with effects.random_field, otherwise all use the first", lo=1, hi=1000),
        _k("void_ratio_tol", "float", 0.01, "accept a packing with |e - e0| <= this (a small "
           "cell packs no denser than it can: e.g. e0 = 0.53 +- 0.03 takes the frictionless "
           "'dense' state of 125 to 1000 particles)", positive=True, hi=0.2),
        _k("distribution", "str", "uniform", "radius distribution", choices=("uniform", "psd")),
        _k("radius_min", "float", 2.0e-3, "smallest radius (m)", positive=True),
        _k("radius_max", "float", 6.0e-3, "largest radius (m)", positive=True),
        _k("psd", "floats", [], "for distribution = 'psd': flat list r1, F1, r2, F2, ... "
           "(radius m, cumulative fraction by number)"),
        _k("young", "float", 6.0e8, "E_c of the contact law k_n = E_c r* (Pa)", positive=True),
        _k("poisson", "float", 0.8, "ν_c = k_t / k_n", lo=0.0, hi=10.0),
        _k("friction", "float", 0.5, "interparticle friction angle φ (rad)", lo=0.0, hi=1.5),
        _k("density", "float", 2.65e5, "particle density ρ_p (kg/m³; ×100 scaled)", positive=True),
        _k("damping", "float", 0.1, "local damping α", lo=0.0, hi=0.99),
        _k("steps_per_strain", "float", 1.0e5,
           "DEM steps per unit strain: ns = max(min_steps, ⌈steps_per_strain·max|∇Δu|⌉)",
           positive=True),
        _k("min_steps", "int", 2, "fewest DEM steps of one RVE solve", lo=1),
        _k("update", "str", "restore",
           "how Newton iterations after the first reach their trial: 'restore' restarts every "
           "trial from the start-of-step checkpoint (the authors' scheme, the reference); "
           "'incremental' applies only the correction from the previous trial's state "
           "(cheaper, but the committed state carries the iteration path: measured softer, "
           "see docs/results.md)", choices=("restore", "incremental")),
        _k("checkpoint_every", "int", 1, "update = 'incremental': commits between the RVEs' "
           "in-memory checkpoints (a checkpoint costs ~80 DEM steps; a restore after a cut "
           "step replays the committed increments since the last one)", lo=1, hi=1000),
    ],
    "weak_zone": [
        _k("rows", "ints", [], "element layers (z index, 0 = bottom) made weak; [] = none; "
           "the paper: the one row at mid-height"),
        _k("x_columns", "ints", [], "cube: element columns along x (0 = x=0 side) of the weak "
           "rows; [] = the whole layer. The paper: one column, a row spanning y = 0 to ly"),
        _k("void_ratio", "float", 0.707, "e0 of the weak packings", lo=0.35, hi=1.2),
    ],
    "loading": [
        _k("test", "str", "ctc", "loading", choices=("ctc", "cte", "pbc")),
        _k("platens", "str", "rough", "top platen: rough (no lateral motion) or smooth",
           choices=("rough", "smooth")),
        _k("confining", "float", 1.0e5, "lateral confining pressure (Pa)", lo=0.0),
        _k("axial_strain", "float", 0.10, "final |ε_a|", positive=True, hi=0.5),
        _k("steps", "int", 50, "load steps", lo=1, hi=100000),
    ],
    "solver": [
        _k("rtol_force", "float", 3e-2, "force residual / reaction for convergence (the DEM "
           "stress of a few-hundred-particle RVE is rough at ~1%: tighter stalls)", positive=True),
        _k("rtol_disp", "float", 1e-2, "the authors' ||δu||/||Δu|| criterion", positive=True),
        _k("criterion", "str", "force", "which criterion decides",
           choices=("force", "disp", "both", "either")),
        _k("max_iterations", "int", 12, "Newton iterations per attempt", lo=1, hi=200),
        _k("max_cuts", "int", 4, "halvings of a step that does not converge", lo=0, hi=20),
        _k("predictor", "str", "extrapolate", "first Newton iterate of a step: the previous "
           "step's increment scaled ('extrapolate') or the committed tangent ('tangent', as "
           "the authors)", choices=("extrapolate", "tangent")),
        _k("anderson", "int", 4, "Anderson acceleration depth of the Newton steps (0: plain "
           "Newton with the eq. 9 tangent, as the authors)", lo=0, hi=20),
        _k("tangent_floor", "float", 0.0, "add this fraction of the isotropic part of the "
           "initial mean RVE tangent to the Newton matrix (not to the stress): keeps K regular "
           "where RVEs lose contacts (extension at low mean stress)", lo=0.0, hi=1.0),
        _k("min_jacobian_ratio", "float", 0.02, "stop when an element's min/max det J falls "
           "below this", lo=0.0, hi=1.0),
    ],
    "parallel": [
        _k("backend", "str", "local", "where RVEs live: local processes, MPI ranks, or this "
           "process (serial)", choices=("local", "mpi", "serial")),
        _k("workers", "int", 0, "worker processes for backend = 'local' (0: one per core)",
           lo=0, hi=4096),
        _k("transport", "str", "resident", "resident RVEs, or the authors' serialized scenes "
           "shipped on every call (the reference baseline)", choices=("resident", "serialized")),
    ],
    "outputs": [
        _k("fields", "strs", ["displacement", "eps_q", "eps_v", "stress", "void_ratio",
                              "mean_rotation"], "Gauss-point fields written (VTK, results.nc)",
           choices=FIELDS),
        _k("every", "int", 5, "write fields every k steps (and the last)", lo=1),
        _k("track", "gauss", "auto", "Gauss points whose histories are kept: list of ids, "
           "or 'auto' (the centre one and a corner one)"),
        _k("vtk", "bool", True, "write vtk/step_*.vtu"),
        _k("figures", "bool", True, "write figures/*.png"),
        _k("checkpoint_every", "int", 10, "write a restart checkpoint every k steps (0: never)",
           lo=0),
        _k("log", "bool", True, "record every RVE solve in rve_log.h5"),
    ],
    "effects": [
        _k("gravity", "bool", False, "body force ρ g (−z) on the specimen"),
        _k("gravity_density", "float", 1600.0, "bulk density for gravity (kg/m³)", positive=True),
        _k("random_field", "bool", False, "Gauss points take different packings "
           "(rve.realizations of them), which the paper did not attempt"),
        _k("rolling_resistance", "float", 0.0, "η_r: rolling friction of the contacts, the "
           "largest rolling moment over |f_n| r̄ (YADE's CohFrictMat moment law; 0: none, the "
           "paper's law). The packings are consolidated with it", lo=0.0, hi=10.0),
        _k("rolling_stiffness", "float", 1.0, "α_r: rolling stiffness k_r = α_r k_s r₁ r₂ "
           "(only with rolling_resistance > 0)", positive=True),
    ],
}


@dataclass(frozen=True)
class Scene:
    """A validated scene: ``scene.loading.test`` etc. (sections as read-only namespaces)."""

    data: dict
    source: str = ""
    path: str = ""

    def __getattr__(self, section):
        try:
            return _Section(section, self.data[section])
        except KeyError:
            raise AttributeError(section) from None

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


class _Section:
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


def _fail(sec, key, msg):
    raise SceneError(f"scene: [{sec}].{key} {msg}")


def _number(sec, key, v, integer):
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    if isinstance(v, bool) or not ok or (not integer and not math.isfinite(v)):
        _fail(sec, key, f"must be {'an integer' if integer else 'a finite number'}, got {v!r}")
    return int(v) if integer else float(v)


def _check_bounds(sec, key, spec: Key, v):
    if spec.positive and not v > 0:
        _fail(sec, key, f"must be > 0, got {v!r}")
    if spec.lo is not None and v < spec.lo:
        _fail(sec, key, f"must be >= {spec.lo}, got {v!r}")
    if spec.hi is not None and v > spec.hi:
        _fail(sec, key, f"must be <= {spec.hi}, got {v!r}")


def _coerce(sec, spec: Key, v):
    key, kind = spec.name, spec.kind
    if kind in ("float", "int"):
        v = _number(sec, key, v, kind == "int")
        _check_bounds(sec, key, spec, v)
        return v
    if kind == "bool":
        if not isinstance(v, bool):
            _fail(sec, key, f"must be true or false, got {v!r}")
        return v
    if kind == "str":
        if not isinstance(v, str):
            _fail(sec, key, f"must be a string, got {v!r}")
        if spec.choices and v not in spec.choices:
            _fail(sec, key, f"must be one of {list(spec.choices)}, got {v!r}")
        return v
    if kind == "gauss":
        if v == "auto":
            return v
        if not isinstance(v, list) or not all(isinstance(i, int) and not isinstance(i, bool)
                                               and i >= 0 for i in v):
            _fail(sec, key, f"must be 'auto' or a list of Gauss point ids >= 0, got {v!r}")
        return list(v)
    # lists
    if not isinstance(v, list):
        _fail(sec, key, f"must be a list, got {v!r}")
    if spec.length and len(v) not in spec.length:
        _fail(sec, key, f"must have {' or '.join(map(str, spec.length))} entries, got {len(v)}")
    item = {"floats": "float", "ints": "int", "strs": "str"}[kind]
    out = []
    for x in v:
        if item == "str":
            if not isinstance(x, str) or (spec.choices and x not in spec.choices):
                _fail(sec, key, f"entries must be among {list(spec.choices)}, got {x!r}")
            out.append(x)
        else:
            x = _number(sec, key, x, item == "int")
            _check_bounds(sec, key, spec, x)
            out.append(x)
    return out


def validate_table(raw: dict, sections: dict[str, list[Key]], what: str = "scene") -> dict:
    """Every section and key of a parsed TOML document checked against ``sections``;
    defaults filled in. Errors name ``[section].key`` and what is allowed."""
    if not isinstance(raw, dict):
        raise SceneError(f"{what}: the document must be a TOML table")
    unknown = [s for s in raw if s not in sections]
    if unknown:
        raise SceneError(f"{what}: unknown section(s) {unknown}; allowed: {list(sections)}")
    data = {}
    for sec, keys in sections.items():
        given = raw.get(sec, {})
        if not isinstance(given, dict):
            raise SceneError(f"{what}: [{sec}] must be a table")
        names = {k.name for k in keys}
        extra = [k for k in given if k not in names]
        if extra:
            raise SceneError(f"{what}: unknown key(s) {extra} in [{sec}]; allowed: "
                             f"{sorted(names)}")
        data[sec] = {k.name: _coerce(sec, k, given[k.name]) if k.name in given else
                     (list(k.default) if isinstance(k.default, list) else k.default)
                     for k in keys}
    return data


def validate_scene(raw: dict, source: str = "", path: str = "") -> Scene:
    """Check every section and key of a parsed TOML document; fill defaults."""
    data = validate_table(raw, SECTIONS)
    _cross_checks(data)
    return Scene(data, source, path)


def _cross_checks(d):
    sp = d["specimen"]
    n_size = 3 if sp["shape"] == "cube" else 2
    if len(sp["size"]) != n_size:
        _fail("specimen", "size", f"must have {n_size} entries for shape = '{sp['shape']}' "
              f"({'[lx, ly, lz]' if n_size == 3 else '[diameter, height]'}), "
              f"got {sp['size']}")
    if sp["shape"] == "cylinder" and d["loading"]["test"] == "pbc":
        _fail("loading", "test", "'pbc' needs the cube specimen (y faces held), got the cylinder")
    r = d["rve"]
    if r["radius_min"] > r["radius_max"]:
        _fail("rve", "radius_min", f"({r['radius_min']}) must be <= rve.radius_max "
              f"({r['radius_max']})")
    if r["distribution"] == "psd" and (len(r["psd"]) < 4 or len(r["psd"]) % 2):
        _fail("rve", "psd", "must list at least two (radius, fraction) pairs as a flat list")
    nz = sp["elements"][2]
    bad = [z for z in d["weak_zone"]["rows"] if not 0 <= z < nz]
    if bad:
        _fail("weak_zone", "rows", f"must be element layers in [0, {nz - 1}], got {bad}")
    if d["weak_zone"]["x_columns"]:
        if sp["shape"] != "cube":
            _fail("weak_zone", "x_columns", "applies to the cube only")
        nx = sp["elements"][0]
        bad = [i for i in d["weak_zone"]["x_columns"] if not 0 <= i < nx]
        if bad:
            _fail("weak_zone", "x_columns", f"must be element columns in [0, {nx - 1}], got {bad}")
    eff = d["effects"]
    if eff["rolling_stiffness"] != 1.0 and eff["rolling_resistance"] == 0.0:
        _fail("effects", "rolling_stiffness", "is used only with effects.rolling_resistance > 0")
    if eff["rolling_resistance"] > 0.0 and d["material"]["kind"] != "dem":
        _fail("effects", "rolling_resistance", "is a contact law of the RVEs: needs "
              "material.kind = 'dem'")
    if d["effects"]["random_field"] and r["realizations"] < 2:
        _fail("rve", "realizations", "must be >= 2 when effects.random_field = true")
    if d["parallel"]["transport"] == "serialized" and d["parallel"]["backend"] == "serial":
        _fail("parallel", "transport", "'serialized' needs worker processes (backend local or mpi)")
    if d["material"]["kind"] != "dem":
        dem_only = [f for f in d["outputs"]["fields"] if f in DIAGNOSTIC_FIELDS]
        if dem_only:
            _fail("outputs", "fields", f"{dem_only} need material.kind = 'dem'")


def load_scene(path: str | Path, overrides: dict | None = None) -> Scene:
    """Read and validate a scene file; ``overrides`` = {"section.key": value}."""
    path = Path(path)
    if not path.exists():
        raise SceneError(f"scene file not found: {path}")
    text = path.read_text()
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"scene: {path} is not valid TOML: {exc}") from None
    for dotted, value in (overrides or {}).items():
        sec, _, key = dotted.partition(".")
        raw.setdefault(sec, {})[key] = value
    return validate_scene(raw, text, str(path))


def scene_from_text(text: str) -> Scene:
    return validate_scene(tomllib.loads(text), text)


def reference_markdown() -> str:
    """docs/scenes.md: every section and key with type, default and allowed values."""
    out = ["# Scene reference", "",
           "A scene is a TOML file; every key is optional (defaults below). Unknown sections "
           "or keys, wrong types and values outside the allowed range are refused before any "
           "DEM runs, with a message naming `[section].key`.", "",
           "Generated by `python -m coupled.scene` from `coupled/scene.py`.", ""]
    for sec, keys in SECTIONS.items():
        out += [f"## [{sec}]", "", "| key | type | default | allowed | meaning |",
                "|---|---|---|---|---|"]
        for k in keys:
            allowed = []
            if k.choices:
                allowed.append(" / ".join(f"`{c}`" for c in k.choices))
            if k.positive:
                allowed.append("> 0")
            if k.lo is not None:
                allowed.append(f">= {k.lo}")
            if k.hi is not None:
                allowed.append(f"<= {k.hi}")
            if k.length:
                allowed.append(f"{' or '.join(map(str, k.length))} entries")
            out.append(f"| `{k.name}` | {k.kind} | `{_toml_value(k.default)}` | "
                       f"{', '.join(allowed)} | {k.doc} |")
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    print(reference_markdown())
