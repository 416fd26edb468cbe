"""The refinement study (studies/convergence/): the order and limit estimate on analytic
sequences of known order and limit, the spec's checks, and a tiny real refinement (two levels
of a one-element scene, 2 members, a second packing) through the study and its archive."""
from __future__ import annotations

import numpy as np
import pytest

from coupled.errors import UserError
from scenes import dem_scene
from studies.convergence.limits import limit
from studies.convergence.study import Spec, planned


@pytest.mark.parametrize("p, q_star, C", [(1.0, 300.0, 40.0), (2.0, -1.5, 3.0),
                                          (0.5, 12.0, -2.0)])
def test_the_limit_and_order_of_an_exact_sequence(p, q_star, C):
    h = np.array([0.1, 0.05, 0.02, 0.01, 0.005])
    L = limit(h, q_star + C * h ** p)
    assert L.kind == "monotone"
    assert L.order == pytest.approx(p, abs=0.011)
    assert L.value == pytest.approx(q_star, abs=1e-6 * abs(C) + 1e-3 * abs(C) * 0.005 ** p)


def test_a_noisy_sequence_finds_its_limit_within_its_uncertainty():
    """Levels with known standard errors: the limit is within ~3 of its own σ of the truth
    in nearly every draw, and σ is not absurdly wide."""
    rng = np.random.default_rng(1)
    h = np.array([0.1, 0.05, 0.025, 0.0125])
    hits, widths = 0, []
    for _ in range(40):
        se = np.full(4, 0.2)
        q = 100 + 50 * h + rng.standard_normal(4) * se
        L = limit(h, q, se)
        hits += abs(L.value - 100) <= 3 * L.uncertainty
        widths.append(L.uncertainty)
    assert hits >= 36 and np.median(widths) < 1.5


def test_a_sequence_that_flattens_has_an_uncertainty_reaching_its_finest_level():
    """First order down to 0.02, then the finest two levels equal within their noise (a
    floor): the fitted limit lies beyond the finest level, and its uncertainty covers it."""
    h = np.array([0.1, 0.05, 0.03, 0.02, 0.01, 0.005])
    q = 300 + 500 * h
    q[-2:] = [308.1, 308.2]
    L = limit(h, q, np.full(6, 0.5))
    assert L.kind == "flattening" and L.value < 307
    assert L.value + L.uncertainty >= 308.1


def test_settled_and_non_monotone_sequences_are_said_so():
    flat = limit([0.1, 0.05, 0.02], [9.0, 9.02, 8.99], [0.02, 0.02, 0.02])
    assert flat.kind == "settled" and flat.order is None
    assert flat.value == pytest.approx(9.0033, abs=1e-3)
    # a fast (high-order) approach whose finest levels agree: settled on the fitted limit
    fast = limit([0.1, 0.05, 0.02, 0.01], [10.0, 9.1, 9.005, 9.0], [0.01] * 4)
    assert fast.kind == "settled" and abs(fast.value - 9.0) < 0.02
    zigzag = limit([0.1, 0.05, 0.02], [10.0, 8.0, 9.5], [0.05] * 3)
    assert zigzag.kind == "not monotone" and zigzag.value == 9.5
    assert zigzag.uncertainty == pytest.approx(1.5)


SPEC = """
scene = "scene.toml"
members = 2
archive = "arch"
[held]
"solver.rtol_force" = 0.03
[knobs.rtol_force]
key = "solver.rtol_force"
levels = [0.1, 0.03]
[packings]
seeds = [4, 5]
particles = [60]
"""


def test_a_spec_names_its_bad_key(tmp_path):
    (tmp_path / "scene.toml").write_text(dem_scene("tiny", 0.004, 2))
    bad = {"h = \"log\"": "h = 'log'", '"solver.rtol_force" = 0.05': "is not one of the"}
    for change, said in bad.items():
        text = SPEC.replace('levels = [0.1, 0.03]', 'levels = [0.1, 0.03]\n' + change) \
            if change.startswith("h") else SPEC.replace('"solver.rtol_force" = 0.03', change)
        (tmp_path / "s.toml").write_text(text)
        with pytest.raises(UserError, match=said.replace("(", r"\(")):
            Spec.load(tmp_path / "s.toml")
    (tmp_path / "s.toml").write_text(SPEC)
    with pytest.raises(UserError, match="not a knob"):
        planned(Spec.load(tmp_path / "s.toml"), knobs=["rate"])


def test_the_plan_runs_the_held_point_once_member_zero_first(tmp_path):
    (tmp_path / "scene.toml").write_text(dem_scene("tiny", 0.004, 2))
    text = SPEC + '[knobs.load_step]\nkey = "solver.substeps"\nlevels = [1, 2]\nh = "inverse"\n'
    (tmp_path / "s.toml").write_text(text.replace("[held]", '[held]\n"solver.substeps" = 2'))
    runs = planned(Spec.load(tmp_path / "s.toml"))
    names = [(p.name, k) for p, k in runs]
    assert len(names) == len(set(names))
    levels = [n for n, k in names if "seed" not in n]
    assert len(set(levels)) == 3                     # 2 + 2 levels, the held point shared
    assert all(k == 0 for _, k in names[:3]) and names[3][0].endswith("seed=5_particles=60")


@pytest.mark.requires_yade
@pytest.mark.slow
def test_a_tiny_real_refinement_goes_through_the_study_and_its_archive(tmp_path, packing_cache):
    from conftest import femx
    (tmp_path / "scene.toml").write_text(
        dem_scene("tiny", 0.006, 3, outputs={"figures": False, "vtk": False}))
    (tmp_path / "spec.toml").write_text(SPEC)
    r = femx("convergence", tmp_path / "spec.toml", "--out", tmp_path / "out")
    assert "[5/5]" in r.stdout and "ETA" in r.stdout, r.stdout
    md = (tmp_path / "out" / "convergence.md").read_text()
    assert "### rtol_force (`solver.rtol_force`)" in md and "packing σ" in md
    rows = [ln for ln in md.splitlines() if ln.startswith(("| 0.1 |", "| 0.03 |"))]
    assert len(rows) == 2 and all("| 2 |" in ln for ln in rows), rows
    assert (tmp_path / "out" / "convergence_spec_rtol_force.png").stat().st_size > 5000
    arch = tmp_path / "arch"
    records = sorted(p.parent.relative_to(arch).as_posix() for p in arch.rglob("summary.json"))
    assert len(records) == 5 and not list(arch.rglob("rve_log.h5")), records
    # another machine: the archive seeds an empty folder, nothing runs, the same report
    r = femx("convergence", tmp_path / "spec.toml", "--out", tmp_path / "elsewhere")
    assert "5 finished run(s) taken from the archive" in r.stdout, r.stdout
    assert "running" not in r.stdout and "resuming" not in r.stdout, r.stdout
    assert (tmp_path / "elsewhere" / "convergence.md").read_text() == md
