"""Scenes: every key is checked before any DEM runs; defaults fill what is not given."""
from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from coupled.scene import (SECTIONS, SceneError, bounds, check_value, default, key_spec, load_scene,
                           reference_markdown, scene_from_text, validate_scene)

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
    assert sc.rve.update == "restore"      # `make run` runs the reference scheme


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


def test_docs_scenes_md_is_generated_from_the_table():
    doc = Path(__file__).parents[1] / "docs" / "scenes.md"
    assert doc.read_text() == reference_markdown() + "\n", (
        "docs/scenes.md is stale: .venv/bin/python -m coupled.scene > docs/scenes.md")


BAD_FILES = [  # (what, file content, fragments of the message besides the file name)
    ("empty", b"", ["empty file", "[scene] name", "docs/scenes.md"]),
    ("blank and comments", b"\n  \n# nothing here\n", ["empty file"]),
    ("binary", b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", ["is not a TOML text file"]),
    ("UTF-8 with a NUL", b"[scene]\x00\n", ["is not a TOML text file", "NUL"]),
    ("latin-1", "[scene]\nname = 'caf\u00e9'\n".encode("latin-1"),
     ["is not a TOML text file", "not UTF-8"]),
    ("broken TOML", b"[scene\nname = 1\n", ["is not valid TOML"]),
    ("name climbs out", b"[scene]\nname = '../../x'\n",
     ["[scene].name must be a folder name", "got '../../x'"]),
    ("name with a separator", b"[scene]\nname = 'a/b'\n", ["[scene].name", "got 'a/b'"]),
    ("name is ..", b"[scene]\nname = '..'\n", ["[scene].name", "not starting with '.'"]),
    ("name with a space", b"[scene]\nname = 'my run'\n", ["[scene].name", "got 'my run'"]),
    ("name empty", b"[scene]\nname = ''\n", ["[scene].name", "got ''"]),
    ("name like an option", b"[scene]\nname = '-rf'\n", ["[scene].name", "got '-rf'"]),
    ("name too long", b"[scene]\nname = '" + b"x" * 101 + b"'\n", ["at most 100 characters"]),
    ("too many particles", b"[rve]\nparticles = 200000\n",
     ["[rve].particles must be <= 100000, got 200000"]),
    ("too many min steps", b"[rve]\nmin_steps = 2000000\n", ["[rve].min_steps must be <= 1000000"]),
    ("too many steps per strain", b"[rve]\nsteps_per_strain = 1e9\n",
     ["[rve].steps_per_strain must be <= 100000000"]),
    ("too many iterations", b"[solver]\nmax_iterations = 1000\n",
     ["[solver].max_iterations must be <= 200, got 1000"]),
    ("psd fractions", b"[rve]\ndistribution = 'psd'\npsd = [1e-3, 0.0, 2e-3, 0.5]\n",
     ["[rve].psd fractions must rise from 0 to 1"]),
    ("psd odd", b"[rve]\ndistribution = 'psd'\npsd = [1e-3, 0.0, 2e-3]\n",
     ["[rve].psd must be a flat list"]),
]


@pytest.mark.parametrize("content,words", [c[1:] for c in BAD_FILES], ids=[c[0] for c in BAD_FILES])
def test_bad_scene_files_are_refused_naming_the_file(tmp_path, content, words):
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    with pytest.raises(SceneError) as err:
        load_scene(path)
    assert f"scene {path}:" in str(err.value)
    for w in words:
        assert w in str(err.value)


def test_a_directory_or_a_missing_file_is_refused_by_name(tmp_path):
    with pytest.raises(SceneError, match="is a directory, not a scene file") as err:
        load_scene(tmp_path)
    assert str(tmp_path) in str(err.value)
    with pytest.raises(SceneError, match="scene file not found: .*nope.toml"):
        load_scene(tmp_path / "nope.toml")


def test_an_override_into_a_value_that_is_not_a_table_is_refused(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("rve = 3\n")
    with pytest.raises(SceneError, match=r"\[rve\] must be a table"):
        load_scene(path, {"rve.particles": 100})


# retired keys (coupled.scene.RETIRED): measured and deleted, still read at their old value

DEFAULT_SCENE = Path(__file__).parents[1] / "studies" / "scenes" / "default.toml"


def test_a_retired_key_at_its_old_value_is_dropped():
    plain = validate_scene({"solver": {"rtol_force": 0.02}})
    old = validate_scene({"solver": {"rtol_force": 0.02, "two_pass": False, "stall_cut": False}})
    assert old.data == plain.data and old.to_toml() == plain.to_toml()
    assert "two_pass" not in old.to_toml() and "stall_cut" not in old.to_toml()


@pytest.mark.parametrize("key,text", [("stall_cut", "true"), ("two_pass", "true"),
                                      ("two_pass", "0"), ("secant", "true"),
                                      ("noise_every", "1"), ("trial_rate", "0.3"),
                                      ("criterion", '"disp"'), ("rtol_disp", "0.001"),
                                      ("anderson_noise", "false"), ("rate_correction", "2")])
def test_a_retired_key_at_another_value_is_refused_saying_it_was_deleted(tmp_path, key, text):
    """In a scene file, a --set override and a stored scene's text alike: one line naming
    the key, the date it was deleted, why (the measurement) and what is left."""
    from coupled.scene import RETIRED, stored_scene_from_text
    r = RETIRED[("solver", key)]
    path = tmp_path / "s.toml"
    path.write_text(f"[solver]\n{key} = {text}\n")
    value = tomllib.loads(path.read_text())["solver"][key]
    for read in (lambda: load_scene(path), lambda: scene_from_text(path.read_text()),
                 lambda: stored_scene_from_text(path.read_text()),
                 lambda: load_scene(DEFAULT_SCENE, {f"solver.{key}": value})):
        with pytest.raises(SceneError, match=rf"\[solver\]\.{key} was deleted on "
                                             rf"{r.date}: ") as err:
            read()
        assert r.why in str(err.value) and r.left in str(err.value)
        assert f"got {text}" in str(err.value) and "\n" not in str(err.value)


# the one solver (2026-12-24): the measured variants that never became a default
ONE_SOLVER_KEYS = {"rtol_disp": "0.01", "criterion": '"force"', "secant": "false",
                   "secant_floor": "0.2", "secant_mode": '"committed"', "noise_every": "0",
                   "noise_k": "2.0", "noise_cap": "1.0", "stagnation": "2",
                   "anderson_noise": "true", "anderson_restart": "0.0", "trial_rate": "1.0",
                   "rate_correction": "0"}


def test_the_solver_keeps_twelve_keys():
    assert [k.name for k in SECTIONS["solver"]] == [
        "rtol_force", "max_iterations", "max_cuts", "substeps", "keep_cut", "predictor",
        "perturbation", "perturbation_seed", "iterate_bound", "anderson", "tangent_floor",
        "min_jacobian_ratio"]


@pytest.mark.parametrize("key", ["secant", "noise_every", "trial_rate", "criterion"])
def test_a_stored_scene_with_a_retired_key_at_its_old_value_reads_as_without_it(tmp_path, key):
    """A run folder's scene.toml (beside its run.json) holding the key at the value that
    was the behaviour reads, and is the same Scene as the text without it."""
    import json
    from coupled.scene import RETIRED, stored_scene_from_text
    today = load_scene(DEFAULT_SCENE).to_toml()
    stored = today.replace("[solver]\n", f"[solver]\n{key} = {ONE_SOLVER_KEYS[key]}\n")
    assert stored != today
    run = tmp_path / "run"
    run.mkdir()
    (run / "scene.toml").write_text(stored)
    (run / "run.json").write_text(json.dumps({"scene": stored}))
    got = load_scene(run / "scene.toml")
    assert got.data == stored_scene_from_text(today).data and got.to_toml() == today
    assert scene_from_text(stored).data == scene_from_text(today).data
    assert f"{key} =" not in got.to_toml()
    assert load_scene(DEFAULT_SCENE, {f"solver.{key}": RETIRED[("solver", key)].value}
                      ).data == load_scene(DEFAULT_SCENE).data


def test_a_stored_scene_of_before_the_one_solver_reads_as_todays():
    """The [solver] of every run stored before 2026-12-24 (every retired key at its
    default) reads as today's scene; a float key given as an integer reads too."""
    text = "[solver]\n" + "".join(f"{k} = {v}\n" for k, v in ONE_SOLVER_KEYS.items())
    assert validate_scene(tomllib.loads(text)).data == validate_scene({}).data
    assert validate_scene({"solver": {"trial_rate": 1}}).data == validate_scene({}).data


def test_the_secant_predictor_is_refused_saying_it_was_deleted():
    from coupled.scene import RETIRED_VALUES
    r = RETIRED_VALUES[("solver", "predictor", "secant")]
    for read in (lambda: validate_scene({"solver": {"predictor": "secant"}}),
                 lambda: load_scene(DEFAULT_SCENE, {"solver.predictor": "secant"})):
        with pytest.raises(SceneError, match=r'\[solver\]\.predictor = "secant" was deleted '
                                             r"on 2026-12-24: ") as err:
            read()
        assert r.why in str(err.value) and r.left in str(err.value)
    assert validate_scene({"solver": {"predictor": "tangent"}}).solver.predictor == "tangent"


def test_every_committed_archive_scene_reads():
    """Every stored scene under studies/ensembles and studies/refinement (which hold the
    retired keys at their defaults) reads."""
    from coupled.scene import stored_scene_from_text
    root = Path(__file__).parents[1] / "studies"
    files = sorted([*root.glob("ensembles/**/scene.toml"), *root.glob("refinement/**/scene.toml")])
    assert len(files) > 100
    for f in files:
        sc = stored_scene_from_text(f.read_text())
        assert "secant" not in sc.to_toml(), f


def test_a_stored_scene_with_retired_keys_reads_as_todays():
    """An old run's stored scene has stall_cut = false and two_pass = false: resuming it and
    comparing it with today's scene (the ensemble's same-scene test) find no difference."""
    from coupled.run_folder import read_today, scene_differences
    today = load_scene(DEFAULT_SCENE).to_toml()
    stored = today.replace("[solver]\n", "[solver]\nstall_cut = false\ntwo_pass = false\n")
    assert stored != today and "two_pass = false" in stored
    assert read_today(stored) == today
    assert scene_differences(stored, today) == []


def test_a_stored_scene_without_a_key_whose_default_changed_reads_as_it_ran(tmp_path):
    """solver.keep_cut became true after runs were stored without it: such a run's scene
    (read_today, a run folder's scene.toml, results.nc's text) reads it as false, the run
    went without it, and differs from today's default scene there and only there; a scene a
    user writes takes the new default."""
    import json
    from coupled.run_folder import read_today, scene_differences
    from coupled.scene import CHANGED_DEFAULTS, stored_scene_from_text
    assert CHANGED_DEFAULTS[("solver", "keep_cut")] is False and default("solver", "keep_cut")
    today = load_scene(DEFAULT_SCENE)
    assert today.solver.keep_cut is True
    old = today.to_toml().replace("keep_cut = true\n", "")
    assert "keep_cut" not in old
    assert stored_scene_from_text(old).solver.keep_cut is False
    assert scene_from_text(old).solver.keep_cut is True           # not a stored scene
    assert "keep_cut = false" in read_today(old)
    assert scene_differences(old, today.to_toml()) == ["[solver].keep_cut: False in the run, "
                                                        "True now"]
    assert scene_differences(old, load_scene(DEFAULT_SCENE, {"solver.keep_cut": False})
                             .to_toml()) == []
    run = tmp_path / "run"
    run.mkdir()
    (run / "scene.toml").write_text(old)
    assert load_scene(run / "scene.toml").solver.keep_cut is True  # no run.json: a user's file
    (run / "run.json").write_text(json.dumps({"scene": old}))
    assert load_scene(run / "scene.toml").solver.keep_cut is False
    kept = old.replace("[solver]\n", "[solver]\nkeep_cut = true\n")  # stored with the key
    assert stored_scene_from_text(kept).solver.keep_cut is True


def test_the_reference_lists_the_retired_keys():
    from coupled.scene import RETIRED, RETIRED_VALUES
    md = reference_markdown()
    for (sec, key), r in RETIRED.items():
        assert f"| `[{sec}].{key}` |" in md and f"| `{key}` |" not in md and r.date in md
    for (sec, key, value) in RETIRED_VALUES:
        assert f'| `[{sec}].{key} = "{value}"` |' in md


@pytest.mark.parametrize("name", ["default", "paper-cube_ctc", "run.2", "_x", "A" * 100])
def test_folder_names_are_accepted(name):
    assert scene_from_text(f'[scene]\nname = "{name}"\n').scene.name == name


def test_bounds_defaults_and_checks_come_from_the_table():
    assert bounds("rve", "friction") == (0.0, 1.5)
    assert bounds("rve", "pressure") == (0.0, None)      # positive: 0 itself is refused
    assert bounds("rve", "min_steps") == (1, 1_000_000)
    assert default("solver", "rtol_force") == 1e-2 and default("solver", "max_iterations") == 12
    assert key_spec("solver", "predictor").choices == ("extrapolate", "tangent")
    assert check_value("rve", "friction", 1) == 1.0 and isinstance(check_value("rve", "seed", 3), int)
    with pytest.raises(SceneError, match=r"^contact: rve\.friction must be <= 1\.5, got 1\.6$"):
        check_value("rve", "friction", 1.6, what="contact", label="rve.friction")
    with pytest.raises(SceneError, match=r"^scene: \[rve\]\.pressure must be > 0, got 0$"):
        check_value("rve", "pressure", 0)
    with pytest.raises(SceneError, match=r"must be an integer, got True"):
        check_value("solver", "max_iterations", True)
    with pytest.raises(KeyError, match="no scene key"):
        key_spec("rve", "colour")


@pytest.mark.parametrize("spec_kwargs,rve", [
    (dict(n_particles=5), dict(particles=5)),
    (dict(n_particles=200000), dict(particles=200000)),
    (dict(void_ratio=2.0), dict(void_ratio=2.0)),
    (dict(pressure=-1.0), dict(pressure=-1.0)),
    (dict(seed=-1), dict(seed=-1)),
    (dict(distribution="gaussian"), dict(distribution="gaussian")),
    (dict(void_ratio_tol=0.5), dict(void_ratio_tol=0.5)),
    (dict(radius_min=7e-3), dict(radius_min=7e-3)),
    (dict(distribution="psd", psd=((2e-3, 0.0), (1e-3, 1.0))),
     dict(distribution="psd", psd=[2e-3, 0.0, 1e-3, 1.0])),
    (dict(distribution="psd", psd=((1e-3, 0.0),)), dict(distribution="psd", psd=[1e-3, 0.0])),
])
def test_packing_spec_refuses_with_the_scenes_bounds_and_words(spec_kwargs, rve):
    from rve_sampling.packing import PackingSpec
    with pytest.raises(SceneError) as by_spec:
        PackingSpec(**spec_kwargs)
    with pytest.raises(SceneError) as by_scene:
        validate_scene({"rve": rve})
    assert str(by_spec.value).split("rve.", 1)[1] == str(by_scene.value).split("[rve].", 1)[1]
