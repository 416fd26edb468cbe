"""The reference page docs/scenes.md, generated from the key table and the retired-key
tables (:func:`reference_markdown`; ``python -m coupled.scene > docs/scenes.md``).
"""
from __future__ import annotations

from .keys import SECTION_NOTES, SECTIONS, Key, toml_value
from .retired import RETIRED, RETIRED_VALUES

REGENERATE = ".venv/bin/python -m coupled.scene > docs/scenes.md"


def _allowed(k: Key) -> str:
    allowed = []
    if k.choices:
        allowed.append(" / ".join(f"`{c}`" for c in k.choices))
    if k.positive:
        allowed.append("> 0")
    if k.above is not None:
        allowed.append(f"> {k.above}")
    if k.lo is not None:
        allowed.append(f">= {k.lo}")
    if k.hi is not None:
        allowed.append(f"<= {k.hi}")
    if k.length:
        allowed.append(f"{' or '.join(map(str, k.length))} entries")
    if k.pattern:
        allowed.append(k.pattern[1])
    return ", ".join(allowed)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")  # |e - e0| and max|∇Δu| would split the table row


def reference_markdown() -> str:
    """docs/scenes.md: every section and key with type, default and allowed values."""
    out = ["# Scene reference", "",
           "Generated from the tables of `coupled/scene/` (the keys: `keys.py`; the retired "
           f"keys: `retired.py`) by `{REGENERATE}`: do not edit by hand "
           "(`tests/test_scene.py` fails when the two differ).", "",
           "A scene is a TOML file; every key is optional (defaults below), but an empty file "
           "is refused. Unknown sections or keys, wrong types and values outside the allowed "
           "range are refused before any DEM runs, with a message naming `[section].key`, "
           "what is allowed and what was given.", ""]
    for sec, keys in SECTIONS.items():
        out += [f"## [{sec}]", ""] + ([SECTION_NOTES[sec], ""] if sec in SECTION_NOTES else [])
        out += ["| key | type | default | allowed | meaning |", "|---|---|---|---|---|"]
        out += [f"| `{k.name}` | {k.kind} | `{toml_value(k.default)}` | {_allowed(k)} | "
                f"{_cell(k.doc)} |" for k in keys]
        out.append("")
    out += ["## Retired keys", "",
            "Measured and deleted. A scene may still give one at its old value (stored scenes "
            "of older runs do), which changes nothing and is ignored; any other value is "
            "refused, with the date, the measurement and what is left.", "",
            "| key | accepted value | deleted | why | what is left |", "|---|---|---|---|---|"]
    out += [f"| `[{sec}].{key}` | `{toml_value(r.value)}` | {r.date} | {_cell(r.why)} | "
            f"{_cell(r.left)} |" for (sec, key), r in RETIRED.items()]
    out += ["", "Retired values of kept keys (refused):", "",
            "| key = value | deleted | why | what is left |", "|---|---|---|---|"]
    out += [f"| `[{sec}].{key} = {toml_value(v)}` | {r.date} | {_cell(r.why)} | "
            f"{_cell(r.left)} |" for (sec, key, v), r in RETIRED_VALUES.items()]
    out.append("")
    return "\n".join(out)
