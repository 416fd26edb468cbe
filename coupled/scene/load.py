"""Loading: a scene file, a scene text or a run's stored scene read and validated
(:func:`load_scene`, :func:`scene_from_text`, :func:`stored_scene_from_text`,
:func:`validate_scene`) into a :class:`Scene`, its sections read-only namespaces.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from ..fem.newton import load_schedule
from .keys import DIAGNOSTIC_FIELDS, SECTIONS, SceneError, toml_value
from .retired import as_stored, drop_retired
from .validate import cross_check, validate_table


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
                lines.append(f"{k.name} = {toml_value(self.data[sec][k.name])}")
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


def validate_scene(raw: dict, source: str = "", path: str = "", reading: bool = False) -> Scene:
    """Check every section and key of a parsed TOML document; fill defaults. ``reading``:
    a stored run read for its records (a report), never to run: its retired keys are
    dropped whatever their value, a retired value of a kept key reads as the default."""
    what = f"scene {path}" if path else "scene"
    data = validate_table(drop_retired(raw, what, refuse=not reading), SECTIONS, what)
    cross_check(data, what)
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
