"""Scenes: every key is checked before any DEM runs; defaults fill what is not given."""
from __future__ import annotations

import pytest

from coupled.scene import SECTIONS, SceneError, reference_markdown, scene_from_text, validate_scene

BAD = {"float": "fast", "int": 1.5, "bool": "yes", "str": 3, "floats": "x", "ints": [1.5],
       "strs": [7], "gauss": "middle"}


def test_defaults_are_valid_and_complete():
    sc = validate_scene({})
    for sec, keys in SECTIONS.items():
        for k in keys:
            assert getattr(getattr(sc, sec), k.name) == k.default


@pytest.mark.parametrize("section,key", [(s, k.name) for s, ks in SECTIONS.items() for k in ks])
def test_every_key_refuses_a_wrong_value_naming_it(section, key):
    kind = next(k for k in SECTIONS[section] if k.name == key).kind
    with pytest.raises(SceneError, match=rf"\[{section}\]\.{key}"):
        validate_scene({section: {key: BAD[kind]}})


@pytest.mark.parametrize("raw,words", [
    ({"loading": {"test": "ctx"}}, r"\[loading\]\.test must be one of \['ctc', 'cte', 'pbc'\]"),
    ({"loading": {"steps": 0}}, r"\[loading\]\.steps must be >= 1"),
    ({"loading": {"axial_strain": -0.1}}, r"\[loading\]\.axial_strain must be > 0"),
    ({"rve": {"particles": 5}}, r"\[rve\]\.particles must be >= 10"),
    ({"rve": {"void_ratio": 2.0}}, r"\[rve\]\.void_ratio must be <= 1.2"),
    ({"rve": {"radius_min": 7e-3}}, r"\[rve\]\.radius_min .* must be <= rve.radius_max"),
    ({"specimen": {"size": [0.05, 0.1]}}, r"\[specimen\]\.size must have 3 entries"),
    ({"specimen": {"shape": "cylinder", "size": [0.05, 0.1]}, "loading": {"test": "pbc"}}, r"\[loading\]\.test 'pbc' needs the cube"),
    ({"specimen": {"elements": [2, 2]}}, r"\[specimen\]\.elements must have 3 entries"),
    ({"weak_zone": {"rows": [9]}}, r"\[weak_zone\]\.rows must be element layers in \[0, 3\]"),
    ({"effects": {"random_field": True}}, r"\[rve\]\.realizations must be >= 2"),
    ({"effects": {"magnetism": True}}, r"unknown key\(s\) \['magnetism'\] in \[effects\]"),
    ({"physics": {}}, r"unknown section\(s\) \['physics'\]"),
    ({"material": {"kind": "linear_elastic"}}, r"\[outputs\]\.fields .* need material.kind = 'dem'"),
    ({"parallel": {"backend": "gpu"}}, r"\[parallel\]\.backend must be one of"),
    ({"outputs": {"fields": ["eps_q", "temperature"]}}, r"\[outputs\]\.fields entries must be among"),
])
def test_clear_messages(raw, words):
    with pytest.raises(SceneError, match=words):
        validate_scene(raw)


def test_round_trip_through_toml():
    sc = scene_from_text('[loading]\ntest = "cte"\nsteps = 7\n[rve]\nparticles = 120\n')
    again = scene_from_text(sc.to_toml())
    assert again.data == sc.data and again.loading.test == "cte" and again.rve.particles == 120


def test_reference_lists_every_key():
    md = reference_markdown()
    for sec, keys in SECTIONS.items():
        assert f"## [{sec}]" in md
        for k in keys:
            assert f"| `{k.name}` |" in md


def test_default_scene_file_is_valid():
    from pathlib import Path
    from coupled.scene import load_scene
    sc = load_scene(Path(__file__).parents[1] / "studies" / "scenes" / "default.toml")
    assert sc.loading.test == "ctc" and sc.material.kind == "dem"


@pytest.mark.parametrize("variant", ["paper", "small"])
def test_study_scenes_are_valid_and_differ_only_in_numbers(variant):
    from pathlib import Path
    from coupled.scene import load_scene
    folder = Path(__file__).parents[1] / "studies" / "scenes"
    names = sorted(p.name for p in (folder / variant).glob("*.toml"))
    assert len(names) == 8
    for name in names:
        a = load_scene(folder / variant / name)
        b = load_scene(folder / ("small" if variant == "paper" else "paper") / name)
        assert a.loading.test == b.loading.test and a.specimen.shape == b.specimen.shape
        assert bool(a.weak_zone.rows) == bool(b.weak_zone.rows)
    if variant == "paper":
        from coupled.run import build_specimen
        for name in ("cube_ctc.toml", "cylinder_ctc.toml"):
            assert build_specimen(load_scene(folder / variant / name)).n_elements == 1024
