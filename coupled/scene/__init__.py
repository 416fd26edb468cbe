"""Scenes: one TOML file says everything a coupled run does; validated before any DEM runs.

:data:`SECTIONS` is the one source of every setting's type, default, bounds and meaning: the
scene validator, docs/scenes.md (:func:`reference_markdown`) and the other consumers of a
setting (:func:`key_spec`, :func:`default`, :func:`bounds`, :func:`check_value`) all read it,
so none can drift from another. A wrong value or an unknown key is refused with a message
naming ``[section].key``, what is allowed and what was given.

The package by job, each module importing only those above it:

- :mod:`.keys`: the key table (:data:`SECTIONS`, :data:`SECTION_NOTES`), :class:`SceneError`;
- :mod:`.retired`: the retired keys and values, the changed defaults, and how a stored scene
  reads (:func:`as_stored`);
- :mod:`.validate`: coercion and the checks of one value and across keys
  (:func:`check_value`, :func:`validate_table`);
- :mod:`.load`: :func:`load_scene` and the other readers, the :class:`Scene`;
- :mod:`.reference`: docs/scenes.md (``python -m coupled.scene > docs/scenes.md``).
"""
from .keys import (DIAGNOSTIC_FIELDS, FIELDS, MAX_LOAD_STEPS, SECTION_NOTES, SECTIONS, Key,
                   SceneError, toml_value)
from .keys import toml_value as _toml_value   # the name tests/scenes.py imports
from .load import (Scene, Section, load_scene, scene_from_text, stored_scene_from_text,
                   validate_scene)
from .reference import REGENERATE, reference_markdown
from .retired import (CHANGED_DEFAULTS, ONE_SOLVER, RETIRED, RETIRED_VALUES, Retired,
                      RetiredValue, as_stored, drop_retired)
from .validate import (bounds, check_value, cross_check, default, key_spec, psd_problem,
                       radius_order_problem, validate_table)

__all__ = ["CHANGED_DEFAULTS", "DIAGNOSTIC_FIELDS", "FIELDS", "MAX_LOAD_STEPS", "ONE_SOLVER",
           "REGENERATE", "RETIRED", "RETIRED_VALUES", "SECTIONS", "SECTION_NOTES", "Key",
           "Retired", "RetiredValue", "Scene", "SceneError", "Section", "as_stored", "bounds",
           "check_value", "cross_check", "default", "drop_retired", "key_spec", "load_scene",
           "psd_problem", "radius_order_problem", "reference_markdown", "scene_from_text",
           "stored_scene_from_text", "toml_value", "validate_scene", "validate_table"]
