"""A refinement study of the reference's numerical knobs (docs/convergence.md): its spec (a
TOML file), the runs it makes, and where they go.

The spec names a scene and the overrides that make the study's scene (``[set]``, ``steps``),
the **held** value of every knob (its fine level, kept while another knob is refined), and per
knob its ``key`` and ``levels`` with how a level's discretization size h follows from its value
(``h = "value"``: a tolerance; ``"inverse"``: sub-steps per load step, DEM steps per unit
strain). Each level is run as ``members`` perturbed members (the ensemble's recipe,
studies.ensemble.member_overrides), so that a trend is told apart from path scatter. Beside
the knobs, not mixed with them, ``[packings]`` runs the held setting on other packings
(``seeds``: the physical scatter, the yardstick) and other RVE sizes (``particles``: the
modelling choice of the paper's Fig. 3).

A level that appears in several knobs' sequences (the held point is in every one) is one set
of runs. Every run is resumable (run_one), and with ``archive`` its record is copied there
when it finishes and taken from there on another machine, as for ensembles.
"""
from __future__ import annotations

import statistics
import time
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from coupled.errors import UserError

H_RULES = ("value", "inverse")


@dataclass(frozen=True)
class Knob:
    name: str
    key: str                 # section.key of the scene
    levels: tuple            # coarse to fine
    h: str                   # how a level's size follows from its value (H_RULES)

    def size(self, value) -> float:
        return float(value) if self.h == "value" else 1.0 / float(value)


@dataclass(frozen=True)
class Point:
    """One setting of every knob: a level of one or more sequences, run as members."""

    values: tuple            # ((key, value), ...) in the spec's knob order
    extra: tuple = ()        # ((key, value), ...) of a packing run (seed, particles)
    variant: str = ""        # a [variants] entry's name: the held point with its changes

    @property
    def name(self) -> str:
        if self.variant:
            return self.variant
        short = lambda k: k.split(".")[-1]   # noqa: E731
        return "_".join(f"{short(k)}={_fmt(v)}" for k, v in self.values + self.extra)

    def overrides(self) -> dict:
        return dict(self.values + self.extra)


def _fmt(v) -> str:
    if isinstance(v, float) and v >= 1e4:
        return f"{v:.0e}".replace("+0", "").replace("+", "")
    return f"{v:g}" if isinstance(v, float) else str(v)


@dataclass
class Spec:
    """A refinement study as its TOML file gives it."""

    path: Path
    scene: Path
    steps: int
    members: int
    set: dict
    held: dict
    knobs: list[Knob]
    seeds: tuple = ()
    particles: tuple = ()
    archive: Path | None = None
    variants: dict = field(default_factory=dict)   # name: overrides of the held point

    @classmethod
    def load(cls, path) -> "Spec":
        path = Path(path)
        try:
            raw = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise UserError(f"{path}: {e}", "give a refinement study's TOML file "
                            "(studies/refinement/*.toml)") from None
        where = path.parent

        def need(d, key, what):
            if key not in d:
                raise UserError(f"{path}: {what} has no '{key}'", "see studies/refinement/"
                                "default.toml for the keys a study needs")
            return d[key]

        knobs = []
        for name, k in need(raw, "knobs", "the study").items():
            levels = tuple(need(k, "levels", f"[knobs.{name}]"))
            rule = k.get("h", "value")
            if rule not in H_RULES:
                raise UserError(f"{path}: [knobs.{name}] h = {rule!r}",
                                f"allowed: {', '.join(H_RULES)}")
            if len(levels) < 2:
                raise UserError(f"{path}: [knobs.{name}] levels has {len(levels)} level(s)",
                                "a sequence needs at least 2 levels (3 for an order)")
            knobs.append(Knob(name, need(k, "key", f"[knobs.{name}]"), levels, rule))
        held = dict(need(raw, "held", "the study"))
        for kn in knobs:
            if kn.key not in held:
                raise UserError(f"{path}: [held] has no value for {kn.key} (knob {kn.name})",
                                "every knob needs the fine value it is held at")
            hv = held[kn.key]
            if hv not in kn.levels:
                raise UserError(f"{path}: [held] {kn.key} = {hv!r} is not one of the "
                                f"[knobs.{kn.name}] levels {list(kn.levels)}",
                                "hold each knob at one of its levels (its fine one)")
        members = int(raw.get("members", 3))
        if members < 2:
            raise UserError(f"{path}: members = {members}", "at least 2 members per level "
                            "(3 or more tell a trend from path scatter)")
        pk = raw.get("packings", {})
        archive = raw.get("archive")
        return cls(path, (where / need(raw, "scene", "the study")).resolve(),
                   int(raw.get("steps", 0)), members, dict(raw.get("set", {})), held, knobs,
                   tuple(pk.get("seeds", ())), tuple(pk.get("particles", ())),
                   (where / archive).resolve() if archive else None,
                   {str(k): dict(v) for k, v in raw.get("variants", {}).items()})

    # ---- the study's points ---------------------------------------------------------
    def point(self, **change) -> Point:
        values = tuple((kn.key, change.get(kn.key, self.held[kn.key])) for kn in self.knobs)
        rest = tuple((k, v) for k, v in self.held.items() if k not in dict(values))
        return Point(values + rest)

    def sequence(self, knob: Knob) -> list[Point]:
        """The knob's levels, coarse to fine, the other knobs held."""
        return [self.point(**{knob.key: v}) for v in knob.levels]

    def variant_points(self) -> list[Point]:
        """The held point with each [variants] entry's changes (a solver variant judged
        beside the sequences: its cost and its distance to the limits)."""
        out = []
        for name, change in self.variants.items():
            base = dict(self.point().values)
            base.update(change)
            out.append(Point(tuple(base.items()), variant=name))
        return out

    def packing_points(self) -> list[Point]:
        """The held setting at other packings and RVE sizes (the first seed and size are the
        held point itself)."""
        base = self.point()
        out = []
        for n in self.particles or ():
            for s in self.seeds or ():
                extra = (("rve.seed", s), ("rve.particles", n))
                out.append(Point(base.values, extra))
        return out

    @cached_property
    def held_particles(self) -> int:
        """The RVE size of the study's scene (the held point's)."""
        from coupled.scene import load_scene
        return int(load_scene(self.scene, self.set).rve.particles)

    def is_held(self, point: Point) -> bool:
        """A packing point that is the held point itself (its first seed, the scene's size)."""
        return (point.extra[0][1] == self.seeds[0]
                and point.extra[1][1] == self.held_particles)

    def base_overrides(self) -> dict:
        """The study's scene: [set] and the first ``steps`` load steps, no figures or VTK,
        checkpoints every 5 steps (a member resumes after a stop)."""
        from coupled.scene import load_scene
        from studies.ensemble import first_steps
        over = dict(self.set)
        if self.steps:
            over.update(first_steps(load_scene(self.scene, over), self.steps))
        over["outputs.checkpoint_every"] = 5
        return over


def point_folder(root: Path, point: Point) -> Path:
    kind = "variants" if point.variant else "packings" if point.extra else "levels"
    return Path(root) / kind / point.name


def planned(spec: Spec, knobs: list[str] | None = None, packings: bool = True,
            members: int | None = None) -> list[tuple[Point, int]]:
    """Every (point, member) the study runs, without repeats: the knobs' sequences level by
    level (member 0 of every level first, so that a stopped study has each level's
    unperturbed run), then the packings."""
    unknown = sorted(set(knobs or ()) - {k.name for k in spec.knobs})
    if unknown:
        raise UserError(f"--knob {', '.join(unknown)} is not a knob of {spec.path}",
                        f"allowed: {', '.join(k.name for k in spec.knobs)}")
    m = members or spec.members
    seen, points = set(), []
    for kn in spec.knobs:
        if knobs and kn.name not in knobs:
            continue
        for p in spec.sequence(kn):
            if p.name not in seen:
                seen.add(p.name)
                points.append(p)
    runs = [(p, 0) for p in points]
    others = ([p for p in spec.packing_points() if not spec.is_held(p)]
              if packings and not knobs else [])
    # the yardstick (other packings at the held RVE size) right after each level's first
    # run: the first results a stopped study can be read against
    first = [p for p in others if p.extra[1][1] == spec.held_particles]
    variants = spec.variant_points() if not knobs else []
    return (runs + [(p, 0) for p in first] + [(p, k) for k in range(1, m) for p in points]
            + [(p, k) for k in range(m) for p in variants]
            + [(p, 0) for p in others if p not in first])


def run_study(spec: Spec, out, knobs=None, packings: bool = True, members: int | None = None,
              archive=None, log=print, dry_run: bool = False) -> list[Path]:
    """Run (resumably) every planned run of the study into ``out``; their folders. Prints
    progress: run i of N, the point, its wall time, and an ETA from the finished runs'
    median wall time."""
    from studies.ensemble import member_name, member_overrides, run_one, seed_from_archive
    from coupled.scene import load_scene
    out = Path(out)
    archive = Path(archive) if archive else spec.archive
    runs = planned(spec, knobs, packings, members)
    base = spec.base_overrides()
    scene = load_scene(spec.scene, base)   # bad overrides are refused before any DEM runs
    for p, _ in runs:
        load_scene(spec.scene, {**base, **p.overrides()})
    if dry_run:
        for i, (p, k) in enumerate(runs, 1):
            log(f"[{i}/{len(runs)}] {p.name} {member_name(k)}")
        return []
    out.mkdir(parents=True, exist_ok=True)
    if archive:
        seed_from_archive(archive, out, log=log)
    walls, folders = [], []
    for i, (p, k) in enumerate(runs, 1):
        rel = point_folder(Path("."), p) / member_name(k)
        over = {**base, **p.overrides(), **member_overrides(scene, k)}
        left = len(runs) - i + 1
        eta = f", ETA {left * statistics.median(walls) / 60:.0f} min" if walls else ""
        log(f"[{i}/{len(runs)}] {p.name} {member_name(k)}{eta}")
        t0 = time.perf_counter()
        f = run_one(spec.scene, out / rel, over, log=log, label=f"{p.name} {member_name(k)}",
                    archive=archive and archive / rel)
        dt = time.perf_counter() - t0
        if dt > 5:                     # a kept run costs nothing: not a sample of the wall
            walls.append(dt)
        folders.append(f)
    return folders
