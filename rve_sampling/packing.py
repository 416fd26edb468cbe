"""Prepared RVE packings: isotropic consolidation to (p₀, e₀), cached on disk.

A packing is defined by a :class:`PackingSpec` (particles, size distribution, contact model,
targets, seed). :func:`prepare_packing` returns a cached :class:`Packing` when one exists for
the same spec, otherwise it consolidates (``coupled.dem.consolidation.consolidate``), searching the
consolidation friction that gives e₀ (frictionless → densest; frictional → looser), checks the
acceptance criteria and stores the result atomically. When even the frictionless packing is
looser than e₀ + tol, it is densified by strain cycling (``coupled.dem.consolidation.densify``)
and stored under its own key (:func:`densified_key`).
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import math
import os
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from coupled.dem.consolidation import consolidate, densify
from coupled.dem.contact_model import ContactModel
from coupled.scene import SceneError, check_value, psd_problem, radius_order_problem

PACKING_FORMAT = 1  # bump when the consolidation procedure changes what a spec produces
DENSIFY_FORMAT = 1  # bump when the densification changes what a densified spec produces


@dataclass(frozen=True)
class PackingSpec:
    """Everything that determines a prepared packing (section 3, Table 1)."""

    n_particles: int = 300
    void_ratio: float = 0.528          # target e₀
    pressure: float = 1.0e5            # target p₀, Pa
    seed: int = 1
    distribution: str = "uniform"      # radii uniform in [radius_min, radius_max], or "psd"
    radius_min: float = 2.0e-3         # m
    radius_max: float = 6.0e-3         # m
    psd: tuple = ()                    # for "psd": ((radius, cumulative fraction by number), ...)
    contact: ContactModel = field(default_factory=ContactModel)
    void_ratio_tol: float = 0.01       # accept |e − e₀| ≤ tol
    pressure_tol: float = 0.02         # accept |p − p₀| ≤ tol·p₀
    unbalanced_tol: float = 0.01       # accept unbalanced force ratio ≤ tol
    strain_rate: float = 0.2           # consolidation strain rate of the cell, 1/s

    def __post_init__(self):
        # the [rve] keys' own checks (coupled.scene), with the scene's words and bounds
        for field_name, key in _SCENE_KEYS.items():
            _check_rve_key(key, getattr(self, field_name))
        if self.distribution == "uniform":
            _check_rve_key("radius_min", self.radius_min)
            _check_rve_key("radius_max", self.radius_max)
            _refuse("radius_min", radius_order_problem(self.radius_min, self.radius_max))
        else:
            _refuse("psd", psd_problem(self.psd))
        for name in ("pressure_tol", "unbalanced_tol", "strain_rate"):  # not scene keys
            _positive(f"rve.{name}", getattr(self, name))

    def radii(self) -> np.ndarray:
        """The particle radii, drawn from the size distribution with the spec's seed."""
        rng = np.random.default_rng([self.seed, 1])
        u = rng.uniform(0.0, 1.0, size=self.n_particles)
        if self.distribution == "uniform":
            return self.radius_min + (self.radius_max - self.radius_min) * u
        pts = np.asarray(self.psd, float)
        return np.interp(u, pts[:, 1], pts[:, 0])

    def key(self) -> str:
        """Content hash of the spec: the cache file name."""
        d = asdict(self)
        d["contact"] = self.contact.key_fields()
        d["format"] = PACKING_FORMAT
        blob = json.dumps(d, sort_keys=True, default=list).encode()
        return hashlib.sha256(blob).hexdigest()[:20]


# PackingSpec field -> the [rve] scene key that declares its type and bounds
_SCENE_KEYS = {"n_particles": "particles", "void_ratio": "void_ratio", "pressure": "pressure",
               "seed": "seed", "distribution": "distribution", "void_ratio_tol": "void_ratio_tol"}


def _check_rve_key(key, value):
    check_value("rve", key, value, what="packing", label=f"rve.{key}")


def _refuse(key, problem):
    if problem:
        raise SceneError(f"packing: rve.{key} {problem}")


def _positive(name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class Packing:
    """A prepared packing on disk and what its consolidation achieved."""

    path: Path
    spec: PackingSpec
    void_ratio: float
    pressure: float
    unbalanced_force: float
    consolidation_friction: float
    dem_steps: int
    seconds: float
    from_cache: bool
    method: str = "friction"  # "friction": friction control alone; "densified": then strain cycles
    key: str = ""             # its cache key: spec.key(), or densified_key(spec)

    @property
    def id(self) -> str:
        return self.key or self.spec.key()

    def metadata(self) -> dict:
        """Its cache metadata (JSON next to the packing file): what the preparation reached
        and cost; for a densified packing also what friction control alone reached."""
        return json.loads(self.path.with_name(f"{self.id}.json").read_text())


def densified_key(spec: PackingSpec) -> str:
    """The cache key of a densified packing of ``spec``: not spec.key(), which names what friction
    control alone produces (for such a spec it produced nothing: a failed preparation caches
    nothing), so that the two procedures never share a key, and DENSIFY_FORMAT can change
    densified packings without touching the others."""
    return hashlib.sha256(f"{spec.key()}/densified/{DENSIFY_FORMAT}".encode()).hexdigest()[:20]


def cached_packing(spec: PackingSpec, cache_dir: str | os.PathLike | None = None) -> Packing | None:
    """The cached packing of ``spec`` (friction control or densified), or None: no DEM."""
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    for key, method in ((spec.key(), "friction"), (densified_key(spec), "densified")):
        target, meta = cache / f"{key}.yade.gz", cache / f"{key}.json"
        if target.exists() and meta.exists():
            m = json.loads(meta.read_text())
            return Packing(target, spec, m["void_ratio"], m["pressure"], m["unbalanced_force"],
                           m["consolidation_friction"], m["dem_steps"], m["seconds"], True,
                           m.get("method", method), key)
    return None


class UnreachableTarget(ValueError):
    """The consolidation could not produce the requested void ratio."""


def default_cache_dir() -> Path:
    env = os.environ.get("FEMXDEM_CACHE")
    base = Path(env) if env else Path.home() / ".cache" / "femxdem"
    return base / "packings"


def prepare_packing(spec: PackingSpec, cache_dir: str | os.PathLike | None = None,
                    log=None, max_trials: int = 8) -> Packing:
    """The consolidated packing of ``spec``: from the cache, or made now and cached.

    First try (friction control): the friction used during consolidation is searched by
    bisection on √f over [0, f_max] (e(f) rises steeply at small f); each trial starts from the
    same seeded cloud, so the result depends only on the spec. When every trial is looser than
    e₀ + tol (e₀ below what frictionless compression reaches), the frictionless trial is
    densified by strain cycling (``densify``) and, if that reaches e₀, stored under
    :func:`densified_key`. A packing that friction control reaches is made exactly as before.
    """
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    key = spec.key()
    with open(cache / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # two workers asking for one packing make it once
        hit = cached_packing(spec, cache)
        if hit is not None:
            return hit
        radii = spec.radii()
        f_max = 0.6
        trials: list[tuple[float, object, Path]] = []
        scratch: list[Path] = []

        def tmp_file() -> Path:
            fd, tmp = tempfile.mkstemp(suffix=".yade.gz", dir=cache)
            os.close(fd)
            scratch.append(Path(tmp))
            return Path(tmp)

        def trial(f: float):
            tmp = tmp_file()
            r = consolidate(tmp, radii=radii, seed=spec.seed,
                            pressure=spec.pressure, consolidation_friction=f, model=spec.contact,
                            strain_rate=spec.strain_rate, unbalanced_tol=spec.unbalanced_tol * 0.5,
                            log=log)
            if log:
                log(f"packing {key}: consolidation friction {f:.4f} -> e={r.void_ratio:.4f}, "
                    f"p={r.pressure:.0f} Pa, {r.dem_steps} DEM steps, {r.seconds:.1f} s")
            trials.append((f, r, tmp))
            return r.void_ratio - spec.void_ratio

        def accepted(r) -> bool:
            return (abs(r.void_ratio - spec.void_ratio) <= spec.void_ratio_tol
                    and abs(r.pressure - spec.pressure) <= spec.pressure_tol * spec.pressure
                    and r.unbalanced_force <= spec.unbalanced_tol)

        try:
            lo, hi = 0.0, math.sqrt(f_max)
            # a loose target is usually met near the top of the friction range: try it first
            ends = (hi, lo) if spec.void_ratio >= 0.62 else (lo, hi)
            d = {ends[0]: trial(ends[0] ** 2)}
            if not accepted(trials[-1][1]):
                d[ends[1]] = trial(ends[1] ** 2)
            while (not accepted(trials[-1][1]) and d[lo] < 0 < d[hi]
                   and len(trials) < max_trials):
                mid = 0.5 * (lo + hi)
                d[mid] = trial(mid ** 2)
                lo, hi = (mid, hi) if d[mid] < 0 else (lo, mid)
            best = min(trials, key=lambda t: abs(t[1].void_ratio - spec.void_ratio))
            first = dict(void_ratios=[t[1].void_ratio for t in trials],
                         frictions=[t[0] for t in trials],
                         dem_steps=sum(t[1].dem_steps for t in trials),
                         seconds=sum(t[1].seconds for t in trials))
            if accepted(best[1]):
                f, r, tmp = best
                return _store(cache, key, tmp, spec, r, f, first["dem_steps"], first["seconds"])
            es = list(first["void_ratios"])
            frictionless = [t for t in trials if t[0] == 0.0]
            dense_txt = ""
            if frictionless and min(es) > spec.void_ratio + spec.void_ratio_tol:
                # too loose even without friction: densify the frictionless packing
                if log:
                    log(f"packing {key}: friction control reached e >= {min(es):.4f} > e0 + tol; "
                        f"densifying the frictionless packing by strain cycles")
                tmp = tmp_file()
                r = densify(tmp, start_file=frictionless[0][2], radii=radii,
                            pressure=spec.pressure, void_ratio_target=spec.void_ratio,
                            model=spec.contact, strain_rate=spec.strain_rate,
                            unbalanced_tol=spec.unbalanced_tol * 0.5, log=log)
                if log:
                    log(f"packing {key}: densified by {r.cycles} strain cycles -> "
                        f"e={r.void_ratio:.4f}, p={r.pressure:.0f} Pa, {r.dem_steps} DEM steps, "
                        f"{r.seconds:.1f} s")
                if accepted(r):
                    dkey = densified_key(spec)
                    return _store(cache, dkey, tmp, spec, r, 0.0,
                                  first["dem_steps"] + r.dem_steps, first["seconds"] + r.seconds,
                                  method="densified", first_try=first,
                                  densification=dict(cycles=r.cycles, dem_steps=r.dem_steps,
                                                     seconds=r.seconds, format=DENSIFY_FORMAT))
                es.append(r.void_ratio)
                dense_txt = f"; then {r.cycles} frictionless strain cycles: e={r.void_ratio:.4f}"
            raise UnreachableTarget(
                f"rve.void_ratio={spec.void_ratio} is not reachable for this packing "
                f"(n_particles={spec.n_particles}, seed={spec.seed}): consolidation reached "
                f"e in [{min(es):.4f}, {max(es):.4f}] (friction {[round(t[0], 4) for t in trials]}"
                f"{dense_txt}); tolerance ±{spec.void_ratio_tol}")
        finally:
            for tmp in scratch:
                if tmp.exists():
                    tmp.unlink()


def _store(cache: Path, key: str, tmp: Path, spec: PackingSpec, r, friction: float,
           dem_steps: int, seconds: float, method: str = "friction", **extra) -> Packing:
    """Move the packing file ``tmp`` into the cache under ``key`` and write its metadata
    (atomically: a reader sees the packing and its metadata, or neither)."""
    target, meta = cache / f"{key}.yade.gz", cache / f"{key}.json"
    os.replace(tmp, target)
    m = dict(void_ratio=r.void_ratio, pressure=r.pressure,
             unbalanced_force=r.unbalanced_force, consolidation_friction=friction,
             dem_steps=dem_steps, seconds=seconds,
             shear_stress_ratio=r.shear_stress_ratio, spec=asdict(spec),
             format=PACKING_FORMAT, method=method, key=key, **extra)
    tmp_meta = meta.with_suffix(".json.tmp")
    tmp_meta.write_text(json.dumps(m, indent=1, default=list))
    os.replace(tmp_meta, meta)
    return Packing(target, spec, r.void_ratio, r.pressure, r.unbalanced_force, friction,
                   dem_steps, seconds, False, method, key)


def spec_from_section(rve, void_ratio: float, seed: int, effects=None) -> PackingSpec:
    """The PackingSpec of a scene's (or dataset spec's) [rve] section, at e₀ and seed (and the
    contact-level effects a scene's [effects] names: rolling resistance)."""
    rolling = {} if effects is None else dict(rolling_friction=effects.rolling_resistance,
                                              rolling_stiffness=effects.rolling_stiffness)
    return PackingSpec(
        n_particles=rve.particles, void_ratio=void_ratio, pressure=rve.pressure, seed=seed,
        distribution=rve.distribution, radius_min=rve.radius_min, radius_max=rve.radius_max,
        psd=tuple(zip(rve.psd[0::2], rve.psd[1::2])), void_ratio_tol=rve.void_ratio_tol,
        contact=ContactModel(young=rve.young, poisson=rve.poisson, friction=rve.friction,
                             density=rve.density, damping=rve.damping, **rolling))


def packing_provider(log=print):
    """A run's packing provider: (scene, request) -> (path, packing id), prepared and cached."""
    def provide(scene, request):
        p = prepare_packing(spec_from_section(scene.rve, request.void_ratio, request.seed,
                                              scene.effects), log=log)
        log(f"packing {p.id}: e0={p.void_ratio:.4f} p0={p.pressure:.0f} Pa, {p.method} "
            f"({'cache' if p.from_cache else f'prepared in {p.seconds:.0f} s'})")
        return str(p.path), p.id
    return provide
