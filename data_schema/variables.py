"""The registry: every stored variable with its name, shape, dtype, units and meaning.

Conventions (fixed here, for every file the project writes):

* SI units; ``units`` is a UDUNITS-style string: ``"Pa"``, ``"m"``, ``"s"``, ``"rad"``,
  ``"1"`` for a dimensionless quantity and ``""`` for identifiers, counters of things that are
  not quantities, and flags.
* Stored stress and strain tensors are tension positive (the code's convention, paper eq. 6
  remark). The scalar invariants of the element-test history (``p``, ``volumetric_strain``,
  ``axial_strain``) are compression positive, as the paper plots them (eqs. 7-8).
* Tensors are stored whole: (3, 3) and (3, 3, 3, 3), never Voigt vectors. Index order:
  ``grad_du[i, j] = d(Δu_i)/d(x_j)``; ``tangent[i, j, k, l] = dσ_ij / d(∇Δu)_kl``.
* Every variable has a leading row dimension in files: ``record`` for a record file
  (one row per RVE solve) and ``increment`` for a history file (one row per increment).
  The results of a coupled run (``coupled_run_results``) hold several row dimensions
  (``step_index``, ``tracked``, ``output_step``, ...): each variable names its own.
"""
from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, replace

import numpy as np

SCHEMA_VERSION = "1.2"
"""Schema version "major.minor": minor releases only add variables and kinds; major ones
break. 1.1: optional ``tangent_before``; 1.2: kind ``coupled_run_results``."""

DTYPES = ("float64", "int64", "bool", "str")
TENSOR_DIMS = ("i", "j", "k", "l")


@dataclass(frozen=True)
class Variable:
    """One stored variable. ``shape`` is the shape of one row (without the row dimension)."""

    name: str
    shape: tuple[int, ...]
    dtype: str            # one of DTYPES
    units: str
    description: str
    required: bool
    finite: bool = False     # values must be finite (no NaN/inf) in every stored row
    symmetric: bool = False  # rank 2: X_ij = X_ji; rank 4: major and minor symmetric
    equation: str = ""       # paper equation, e.g. "eq. 9"
    file_dims: tuple[str, ...] = ()  # every dim in files when not (kind.row_dim, *dims)
    coordinate: bool = False  # stored as a (CF auxiliary) coordinate, not a data variable

    def __post_init__(self):
        if self.dtype not in DTYPES:
            raise ValueError(f"{self.name}: dtype must be one of {DTYPES}, got {self.dtype!r}")
        if len(self.shape) > len(TENSOR_DIMS):
            raise ValueError(f"{self.name}: at most {len(TENSOR_DIMS)} tensor dimensions")
        if self.file_dims and len(self.file_dims) <= len(self.shape):
            raise ValueError(f"{self.name}: file_dims {self.file_dims} leave no row dimension "
                             f"before the per-row shape {self.shape}")

    @property
    def dims(self) -> tuple[str, ...]:
        """Names of the per-row dimensions: () scalar, ("i",) vector, ("i","j") ..."""
        return TENSOR_DIMS[: len(self.shape)]

    @property
    def numpy_dtype(self) -> np.dtype:
        """The numpy dtype rows are held in (str -> object array of Python str)."""
        return np.dtype(object) if self.dtype == "str" else np.dtype(self.dtype)


@dataclass(frozen=True)
class Kind:
    """A record kind: its row dimension, the file layout and its variables."""

    name: str
    row_dim: str          # "record", "increment" or "step_index": the dim rows are counted on
    layout: str           # "records" (HDF5 via RecordWriter) or "netcdf" (xarray Dataset)
    description: str
    variables: dict       # name -> Variable, in storage order
    files: str = ""       # the files of this kind, e.g. "rve_log.h5"
    text_attr: str = "description"  # the variable attribute holding its description
    invariant_groups: tuple[str, ...] = ()  # name prefixes whose p, q, ... derive from stress

    def file_dims(self, var: Variable) -> tuple[str, ...]:
        """The dims of ``var`` in files: leading row dims, then its tensor dims."""
        return var.file_dims or (self.row_dim, *var.dims)


# --------------------------------------------------------------------------- definitions
def _v(name, shape, dtype, units, description, required=True, finite=False,
       symmetric=False, equation="", file_dims=(), coordinate=False):
    return Variable(name, tuple(shape), dtype, units, description, required, finite,
                    symmetric, equation, tuple(file_dims), coordinate)


def _diagnostics(when: str, suffix: str = "", state_only: bool = False):
    """The optional microstructure diagnostics (stored only when asked for)."""
    out = [
        _v("void_ratio" + suffix, (), "float64", "1",
           f"void ratio e = V_voids / V_solids of the RVE {when}", required=False),
        _v("fabric" + suffix, (3, 3), "float64", "1",
           f"contact-normal fabric tensor φ = (1/N_c) Σ n^c ⊗ n^c {when}; trace 1",
           required=False, symmetric=True, equation="eq. 14"),
    ]
    if state_only:
        return out
    return out + [
        _v("fabric_anisotropy", (), "float64", "1",
           f"fabric anisotropy intensity F_a = sqrt(3/2 F:F), deviatoric fabric "
           f"F = 15/2 dev φ, {when}", required=False, equation="eq. 15"),
        _v("mean_rotation", (3,), "float64", "rad",
           f"accumulated average particle rotation θ = (1/N_p) Σ θ^p (x, y, z), {when}",
           required=False, equation="eq. 16"),
        _v("coordination_number", (), "float64", "1",
           f"mean coordination number 2 N_c / N_p {when}", required=False),
        _v("unbalanced_force", (), "float64", "1",
           f"YADE unbalanced force (mean resultant force on bodies / mean contact force) "
           f"{when}", required=False),
    ]


_RVE_SOLVE = [
    _v("run_id", (), "str", "", "identifier of the coupled run or of the dataset"),
    _v("path_id", (), "int64", "",
       "strain-path / sample id in batch datasets; -1 in coupled runs"),
    _v("step", (), "int64", "",
       "load step (coupled) or increment along the strain path (datasets), 0-based"),
    _v("iteration", (), "int64", "",
       "Newton iteration within the step, 0-based (0 in datasets)"),
    _v("gauss_point", (), "int64", "",
       "global Gauss point index (coupled); -1 when not applicable"),
    _v("gauss_xyz", (3,), "float64", "m",
       "Gauss point coordinates in the start-of-step configuration; NaN when not applicable"),
    _v("rve_id", (), "str", "", "RVE packing identifier (hash of the cached packing file)"),
    _v("grad_du", (3, 3), "float64", "1",
       "displacement-gradient increment ∇Δu applied over the solve, d(Δu_i)/d(x_j) on the "
       "start-of-step configuration, rotation included", finite=True),
    _v("stress_before", (3, 3), "float64", "Pa",
       "Cauchy stress at the start of the solve (committed state), tension positive",
       finite=True, equation="eq. 6"),
    _v("tangent_before", (3, 3, 3, 3), "float64", "Pa",
       "homogenized tangent of the committed state the solve started from (schema 1.1); "
       "major and minor symmetric", required=False, finite=True, symmetric=True,
       equation="eq. 9"),
    _v("stress", (3, 3), "float64", "Pa",
       "homogenized Cauchy stress after the solve (Love formula), tension positive",
       finite=True, equation="eq. 6"),
    _v("tangent", (3, 3, 3, 3), "float64", "Pa",
       "homogenized tangent D_ijkl = dσ_ij / d(∇Δu)_kl after the solve; major and minor "
       "symmetric", finite=True, symmetric=True, equation="eq. 9"),
    _v("dem_steps", (), "int64", "", "number of DEM time steps of the solve"),
    _v("seconds", (), "float64", "s", "wall-clock time of the solve"),
    _v("worker", (), "int64", "", "worker (process / MPI rank) that ran the solve"),
    _v("committed", (), "bool", "",
       "true if this solve's end state became the committed state of its Gauss point"),
    _v("used_predictor", (), "bool", "",
       "true if the warm start's learned Newton matrix shaped the iterate this solve "
       "evaluated (the DEM answered it as any other)"),
    *_diagnostics("after the solve"),
    *_diagnostics("at the start of the solve (state before)", "_before", state_only=True),
]

_RVE_HISTORY = [
    _v("axial_strain", (), "float64", "1",
       "axial strain ε_a = -strain[a, a] along the loading axis (root attr axial_axis), "
       "compression positive", finite=True),
    _v("p", (), "float64", "Pa", "mean stress p = -tr(σ)/3, compression positive",
       finite=True, equation="eq. 7"),
    _v("q", (), "float64", "Pa",
       "deviatoric stress q = sqrt(3/2 s:s), s = dev of the symmetric part of σ; >= 0",
       finite=True, equation="eq. 7"),
    _v("volumetric_strain", (), "float64", "1",
       "volumetric strain ε_v = -ΔV/V_0 since the start of the test, compression positive "
       "(= -tr ε to first order)", finite=True, equation="eq. 8"),
    _v("stress", (3, 3), "float64", "Pa", "homogenized Cauchy stress, tension positive",
       finite=True, equation="eq. 6"),
    _v("strain", (3, 3), "float64", "1",
       "accumulated small strain ε = sym(∇u) since the start of the test, tension positive",
       finite=True, symmetric=True, equation="eq. 8"),
    _v("deviator", (), "float64", "Pa",
       "signed deviator σ_a - σ_r = -(σ[a,a] - (σ[b,b] + σ[c,c])/2) along the loading axis a, "
       "compression positive (q with the sign of the loading path, Fig. 13b)",
       required=False),
    _v("dem_steps", (), "int64", "", "DEM time steps since the start of the test",
       required=False),
    *_diagnostics("at the increment"),
]

# coupled_run_results (results.nc): the run's row dims. step_index: one row per committed
# (sub)step, row 0 the initial state; tracked: the Gauss points whose histories are kept;
# output_step: the steps whose fields were written; gauss_point, node: of the mesh.
_STEP = ("step_index",)
_GP = ("step_index", "tracked")
_FIELD = ("output_step", "gauss_point")


def _step_var(name, dtype, units, description, coordinate=False):
    return _v(name, (), dtype, units, description, finite=dtype == "float64",
              file_dims=_STEP, coordinate=coordinate)


def _point_quantities(prefix: str, rows: tuple[str, ...], where: str, required: bool):
    """Stress and its invariants (eqs. 6-8) and the diagnostics, ``prefix`` + name, over
    the row dims ``rows`` (the diagnostics are optional in any case)."""
    base = [
        _v("stress", (3, 3), "float64", "Pa",
           f"Cauchy stress {where}, tension positive", finite=True, equation="eq. 6"),
        _v("p", (), "float64", "Pa", f"mean stress p = -tr(σ)/3 {where}, compression positive",
           finite=True, equation="eq. 7"),
        _v("q", (), "float64", "Pa",
           f"deviatoric stress q = sqrt(3/2 s:s), s = dev sym σ, {where}; >= 0",
           finite=True, equation="eq. 7"),
        _v("eps_v", (), "float64", "1",
           f"volumetric strain ε_v = -tr ε of the accumulated small strain {where}, "
           "compression positive", finite=True, equation="eq. 8"),
        _v("eps_q", (), "float64", "1",
           f"deviatoric strain ε_q = sqrt(2/3 e:e), e = dev ε, {where}; >= 0",
           finite=True, equation="eq. 8"),
    ]
    return [replace(var, name=prefix + var.name, required=required and var.required,
                    file_dims=rows + var.dims)
            for var in base + _diagnostics(where)]


_COUPLED_RUN_RESULTS = [
    _step_var("step", "int64", "",
              "load step of the row (0: the initial state); the sub-steps of a cut step "
              "share it", coordinate=True),
    _step_var("substep", "int64", "", "sub-step within the load step (0 unless it was cut)"),
    _step_var("axial_strain", "float64", "1",
              "nominal axial strain ε_a = -Δh/h_0 of the specimen, compression positive",
              coordinate=True),
    _step_var("axial_stress", "float64", "Pa",
              "nominal axial stress σ_a = top platen force / initial top area, compression "
              "positive (row 0: the confining pressure)"),
    _step_var("axial_stress_current", "float64", "Pa",
              "axial stress = top platen force / current top area, compression positive"),
    _step_var("volumetric_strain", "float64", "1",
              "volumetric strain ε_v = -ΔV/V_0 of the specimen, compression positive"),
    _step_var("confining", "float64", "Pa",
              "confining pressure on the lateral faces, compression positive"),
    _step_var("newton_iterations", "int64", "",
              "material evaluations (Newton trials) of the converged attempt"),
    _step_var("top_force", "float64", "N",
              "axial force of the top platen on the specimen, compression positive"),
    _v("tracked_gauss_point", (), "int64", "",
       "global index of each tracked Gauss point ([outputs].track)", file_dims=("tracked",)),
    *_point_quantities("gp_", _GP, "at the tracked Gauss point", required=True),
    _v("output_step_number", (), "int64", "", "load step of each field output",
       file_dims=("output_step",)),
    _v("node_xyz", (3,), "float64", "m", "mesh node coordinates at the field output",
       finite=True, file_dims=("output_step", "node", "xyz")),
    _v("node_displacement", (3,), "float64", "m",
       "mesh node displacement since the start at the field output", finite=True,
       file_dims=("output_step", "node", "xyz")),
    *_point_quantities("field_", _FIELD, "at every Gauss point at the field output",
                       required=False),
]

_KINDS: dict[str, Kind] = {}


def register_kind(name: str, row_dim: str, layout: str, description: str,
                  variables: list[Variable], **options) -> Kind:
    """Add a record kind (the way the schema grows; a new kind is a minor version).

    ``options``: the optional fields of :class:`Kind` (files, text_attr, invariant_groups).
    """
    if name in _KINDS:
        raise ValueError(f"kind {name!r} is already registered")
    if layout not in ("records", "netcdf"):
        raise ValueError(f"layout must be 'records' or 'netcdf', got {layout!r}")
    names = [v.name for v in variables]
    if len(set(names)) != len(names):
        raise ValueError(f"kind {name!r}: duplicate variable names")
    kind = Kind(name, row_dim, layout, description, {v.name: v for v in variables},
                **options)
    _KINDS[name] = kind
    return kind


register_kind("rve_solve", "record", "records",
              "one row per RVE solve (coupled log rve_log.h5, batch datasets)", _RVE_SOLVE,
              files="rve_log.h5, batch datasets")
register_kind("rve_history", "increment", "netcdf",
              "one row per increment of a pure-DEM element test (rve_test.nc)", _RVE_HISTORY,
              files="rve_test.nc", invariant_groups=("",))
# CF style: the description is the variable's long_name (no CF standard names exist for these)
register_kind("coupled_run_results", "step_index", "netcdf",
              "per committed step, tracked Gauss point and field output of a coupled run "
              "(results.nc)", _COUPLED_RUN_RESULTS, files="results.nc", text_attr="long_name",
              invariant_groups=("gp_", "field_"))


# --------------------------------------------------------------------------- look-ups
def kinds() -> tuple[str, ...]:
    """Names of the registered record kinds."""
    return tuple(_KINDS)


def get_kind(kind: str) -> Kind:
    """The Kind called ``kind``; KeyError naming the known kinds otherwise."""
    try:
        return _KINDS[kind]
    except (KeyError, TypeError):
        raise KeyError(f"unknown kind {kind!r}; known kinds: {', '.join(_KINDS)}") from None


def variable(name: str, kind: str) -> Variable:
    """The Variable ``name`` of ``kind``; KeyError naming the allowed names otherwise."""
    k = get_kind(kind)
    try:
        return k.variables[name]
    except KeyError:
        raise KeyError(f"unknown variable {name!r} for kind {kind!r}; allowed: "
                       f"{', '.join(k.variables)}") from None


def variables(kind: str, required: bool | None = None) -> tuple[Variable, ...]:
    """All variables of ``kind`` (only required / only optional ones if ``required`` given)."""
    vs = get_kind(kind).variables.values()
    return tuple(v for v in vs if required is None or v.required == required)


def optional_names(kind: str) -> tuple[str, ...]:
    """Names of the optional (diagnostic) variables of ``kind``."""
    return tuple(v.name for v in variables(kind, required=False))


def parse_version(version) -> tuple[int, int]:
    """ "1.0" -> (1, 0); ValueError if not "major.minor"."""
    text = version.decode() if isinstance(version, bytes) else str(version)
    parts = text.split(".")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise ValueError(f"schema_version must be 'major.minor', got {text!r}")
    return int(parts[0]), int(parts[1])


def utc_now() -> str:
    """The ``created`` timestamp: ISO 8601, UTC, seconds."""
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def root_attrs(kind: str) -> dict:
    """The root attributes every file of ``kind`` starts with: version, kind, created."""
    get_kind(kind)
    return {"schema_version": SCHEMA_VERSION, "kind": kind, "created": utc_now()}


def version_compatible(version) -> bool:
    """True if a file of schema ``version`` can be read by this code (same major)."""
    return parse_version(version)[0] == parse_version(SCHEMA_VERSION)[0]
