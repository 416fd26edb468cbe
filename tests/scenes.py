"""Scene TOML texts for the tests, built from dicts instead of written out by hand.

``scene_toml(name, **sections)`` writes ``[scene] name = …`` then one ``[section]`` per
keyword, one ``key = value`` line per item (values as ``coupled.scene`` writes them:
bools, strings, numbers, lists). ``le_scene`` and ``dem_scene`` are the two scenes the tests
keep coming back to, taking the parts that differ as arguments.
"""
from __future__ import annotations

from coupled.scene import _toml_value

FIELDS = ("displacement", "eps_q")
TINY_RVE = {"particles": 60, "void_ratio": 0.62, "seed": 4}
QUIET = {"vtk": False, "figures": False, "log": False, "checkpoint_every": 0}
TEST_SOLVER = {"rtol_force": 0.03, "substeps": 1, "iterate_bound": 0.0}
"""[solver] of every test scene, under the keys it gives itself: the setting the machinery tests were written
at (the defaults before 2026-12-24). A 60-300-particle test RVE is not the converged
reference, and whole steps keep the suite's runs short; the defaults themselves are tested
in tests/test_scene.py, the bound in tests/test_fem_newton.py."""
"""[outputs] of a run whose files the test does not read: no VTK, figures, log, checkpoints."""


class Raw(str):
    """A value written as is, e.g. the ``str.format`` placeholder ``Raw("{figures}")``."""


def _value(v) -> str:
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, dict):
        raise TypeError(f"a section value is a scalar or a list, got a table: {v!r}")
    return _toml_value(v)


def scene_toml(name: str, **sections: dict) -> str:
    """TOML text of a scene called ``name`` with these sections (``scene=`` adds keys to
    ``[scene]``), in the order given."""
    sections = {"scene": {"name": name, **sections.pop("scene", {})}, **sections}
    sections["solver"] = {**TEST_SOLVER, **sections.get("solver", {})}
    lines = [""]
    for sec, keys in sections.items():
        lines.append(f"[{sec}]")
        lines += [f"{k} = {_value(v)}" for k, v in keys.items()]
    return "\n".join(lines) + "\n"


def le_scene(name: str, steps: int, *, loading: dict | None = None,
             outputs: dict | None = None, **sections: dict) -> str:
    """A linear-elastic scene (no DEM) of 1x1x2 elements, 1 % axial strain in ``steps``
    steps, fields displacement and eps_q; ``loading``/``outputs`` add keys to theirs,
    ``sections`` add sections (before [outputs])."""
    return scene_toml(name, specimen={"elements": [1, 1, 2]},
                      material={"kind": "linear_elastic"},
                      loading={"axial_strain": 0.01, "steps": steps, **(loading or {})},
                      **sections, outputs={"fields": list(FIELDS), **(outputs or {})})


def dem_scene(name: str, axial_strain: float, steps: int, *, loading: dict | None = None,
              outputs: dict | None = None, fields=FIELDS, size=(0.05, 0.05, 0.05),
              elements=(1, 1, 1), rve: dict = TINY_RVE, parallel: dict | None = None) -> str:
    """A coupled FEM x DEM scene, by default the tiny one: one 5 cm element, 60-particle
    RVEs, serial; ``loading``/``outputs`` add keys to theirs."""
    return scene_toml(name, specimen={"size": list(size), "elements": list(elements)},
                      rve=dict(rve),
                      loading={**(loading or {}), "axial_strain": axial_strain, "steps": steps},
                      parallel=parallel or {"backend": "serial"},
                      outputs={"fields": list(fields), **(outputs or {})})
