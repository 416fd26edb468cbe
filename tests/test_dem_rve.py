"""RVE engine on real YADE packings: homogenization against YADE, symmetries, objectivity,
checkpoints, several scenes in one process, consolidation targets (friction control as before,
densification where it misses), input checks."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest
from dem_probe import love_stress_yade, yade_stress_and_tangent_raw

from coupled.dem import homogenization as H
from coupled.dem.consolidation import consolidate, densify
from coupled.dem.increment import steps_for_increment
from coupled.dem.rve import RVE
from data_schema.invariants import deviatoric_stress, mean_stress
from rve_sampling import packing as packing_module
from rve_sampling.packing import PackingSpec, UnreachableTarget, densified_key, prepare_packing

SHEAR = np.array([[0.0, 4e-4, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -6e-4]])
PAIRS = [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]  # YADE's Voigt order


@pytest.fixture
def sheared(dense300):
    """A 300-particle RVE after a shear increment, so contacts carry shear forces."""
    rve = RVE(dense300.path)
    rve.solve(SHEAR)
    yield rve
    rve.close()


def rel(a, b):
    return np.abs(a - b).max() / np.abs(b).max()


def test_love_stress_equals_yade(sheared):
    c = sheared.contacts()
    assert len(c) > 300 and np.abs(c.shear_force).max() > 0
    own = H.love_stress(c, sheared.volume)
    assert rel(own, love_stress_yade(sheared)) < 1e-9
    raw, _ = yade_stress_and_tangent_raw(sheared)
    assert rel(own, raw) < 1e-9


def test_tangent_equals_yade_getStressAndTangent(sheared):
    c = sheared.contacts()
    own = H.homogenized_tangent(c, sheared.volume)
    _, raw6 = yade_stress_and_tangent_raw(sheared)
    # entry by entry against YADE's upper triangle, independent of our 6x6 -> 3x3x3x3 map
    for a, (i, j) in enumerate(PAIRS):
        for b, (k, l) in enumerate(PAIRS):
            if b >= a:
                assert abs(own[i, j, k, l] - raw6[a, b]) <= 1e-9 * np.abs(raw6).max()
    _, full = sheared.stress_and_tangent()
    assert rel(own, full) < 1e-9


def test_tangent_has_major_and_minor_symmetries(sheared):
    _, d = sheared.stress_and_tangent()
    scale = np.abs(d).max()
    assert np.abs(d - d.transpose(2, 3, 0, 1)).max() <= 1e-12 * scale  # major
    assert np.abs(d - d.transpose(1, 0, 2, 3)).max() <= 1e-12 * scale  # minor (ij)
    assert np.abs(d - d.transpose(0, 1, 3, 2)).max() <= 1e-12 * scale  # minor (kl)
    # positive on symmetric strains: the contact springs store energy
    eps = np.array([[1e-4, 2e-5, 0], [2e-5, -3e-4, 1e-5], [0, 1e-5, 2e-4]])
    assert np.einsum("ij,ijkl,kl->", eps, d, eps) > 0


def test_contact_stiffness_follows_eq10(dense300):
    """k_n = E_c r*, r* = 2 r1 r2 / (r1 + r2), k_t = ν_c k_n (eq. 10)."""
    rve = RVE(dense300.path)
    c = rve.contacts()
    r = rve.radii
    rstar = 2 * r[c.ids[:, 0]] * r[c.ids[:, 1]] / (r[c.ids[:, 0]] + r[c.ids[:, 1]])
    np.testing.assert_allclose(c.kn, 6e8 * rstar, rtol=1e-12)
    np.testing.assert_allclose(c.ks, 0.8 * c.kn, rtol=1e-12)
    rve.close()


def test_increment_maps_cell_exactly(dense300):
    """The cell ends at (I + ∇Δu)·h₀ whatever the number of DEM steps."""
    rve = RVE(dense300.path)
    h0 = rve.cell
    g = np.array([[1e-3, 2e-3, 0.0], [-5e-4, 0.0, 1e-3], [0.0, 3e-4, -2e-3]])
    rve.apply_increment(g)
    # to 1e-6 of the increment itself (a plain L = ∇Δu/(ns dt) misses it by ~1/ns)
    err = np.abs(rve.cell - (np.eye(3) + g) @ h0).max() / np.abs(g @ h0).max()
    assert err < 1e-6
    rve.run_steps(3)  # and nothing of the increment leaks into later steps
    assert np.abs(rve.cell - (np.eye(3) + g) @ h0).max() / np.abs(g @ h0).max() < 1e-6
    rve.close()


def test_steps_rule():
    g = np.zeros((3, 3))
    g[2, 2] = -1e-3
    assert steps_for_increment(g, 1e5, 2) == 100
    assert steps_for_increment(g * 1e-3, 1e5, 2) == 2


def test_pure_rotation_keeps_p_and_q(dense300):
    rve = RVE(dense300.path, min_steps=200)
    s0, _ = rve.stress_and_tangent()
    theta = 0.05
    c, s = np.cos(theta), np.sin(theta)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # about y, as in a PBC shear band
    res = rve.solve(rot - np.eye(3))
    p0, q0 = mean_stress(s0), deviatoric_stress(s0)
    p1, q1 = mean_stress(res.stress), deviatoric_stress(res.stress)
    assert abs(p1 - p0) <= 0.01 * p0
    assert abs(q1 - q0) <= 0.01 * p0  # q0 is small (isotropic packing): measure against p0
    # and the stress turned with the cell: σ ≈ R σ0 Rᵀ
    assert rel(res.stress, rot @ s0 @ rot.T) < 0.02
    rve.close()


def test_restore_then_solve_repeats_bit_for_bit(dense300):
    rve = RVE(dense300.path)
    rve.checkpoint()
    first = rve.solve(SHEAR, diagnostics=("void_ratio", "fabric"))
    rve.restore()
    again = rve.solve(SHEAR, diagnostics=("void_ratio", "fabric"))
    assert np.array_equal(first.stress, again.stress)
    assert np.array_equal(first.tangent, again.tangent)
    assert first.diagnostics["void_ratio"] == again.diagnostics["void_ratio"]
    assert np.array_equal(first.diagnostics["fabric"], again.diagnostics["fabric"])
    rve.close()


def test_two_rves_in_one_process_do_not_disturb(dense300, dense100):
    alone = RVE(dense300.path)
    ref = [alone.solve(SHEAR).stress for _ in range(2)]
    alone.close()
    a, b = RVE(dense300.path), RVE(dense100.path)
    out = []
    for _ in range(2):
        b.solve(-SHEAR.T * 3)
        out.append(a.solve(SHEAR).stress)
        b.checkpoint()
        b.solve(SHEAR)
        b.restore()
    assert all(np.array_equal(x, y) for x, y in zip(ref, out))
    assert a.n_particles == 300 and b.n_particles == 100
    a.close()
    b.close()


def test_diagnostics_follow_their_formulas(sheared):
    d = sheared.diagnostics(("void_ratio", "fabric", "fabric_anisotropy", "coordination_number",
                             "mean_rotation"))
    vs = 4 / 3 * np.pi * np.sum(sheared.radii ** 3)
    assert d["void_ratio"] == pytest.approx((sheared.volume - vs) / vs, rel=1e-12)
    assert np.trace(d["fabric"]) == pytest.approx(1.0, abs=1e-12)
    assert 0 <= d["fabric_anisotropy"] < 1.0
    c = sheared.contacts()
    assert d["coordination_number"] == pytest.approx(2 * len(c) / 300, rel=1e-12)
    # YADE's C++ fabric (used in production) is eq. 14 over the same contacts
    np.testing.assert_allclose(d["fabric"], H.fabric_tensor(c.normal), rtol=0, atol=1e-12)
    assert d["mean_rotation"].shape == (3,) and np.all(np.isfinite(d["mean_rotation"]))
    assert sheared.diagnostics(()) == {}
    with pytest.raises(ValueError, match="allowed"):
        sheared.diagnostics(("porosity",))


def test_consolidation_targets_dense_and_loose(packing_cache, monkeypatch):
    for e0, seed in ((0.528, 11), (0.707, 12)):
        spec = PackingSpec(n_particles=150, void_ratio=e0, seed=seed)
        p = prepare_packing(spec, packing_cache)
        assert abs(p.void_ratio - e0) <= 0.01, (e0, p)
        assert abs(p.pressure - 1e5) <= 0.02 * 1e5
        assert p.unbalanced_force <= 0.01
        rve = RVE(p.path)  # what was saved is what the RVE holds
        s, _ = rve.stress_and_tangent()
        assert abs(mean_stress(s) - 1e5) <= 0.02e5
        assert abs(H.void_ratio(rve.volume, rve.radii) - e0) <= 0.01
        rve.close()
        # a second request costs no DEM: it never consolidates (its time: studies/bench/rve.py)
        with monkeypatch.context() as m:
            m.setattr(packing_module, "consolidate", _no_dem)
            again = prepare_packing(spec, packing_cache)
        assert again.from_cache and again.path == p.path
        assert (again.void_ratio, again.pressure) == (p.void_ratio, p.pressure)


def _no_dem(*args, **kwargs):
    raise AssertionError("a cached packing was consolidated again")


def test_unreachable_void_ratio_names_the_range(packing_cache):
    with pytest.raises(UnreachableTarget, match=r"reached e in \[0\.\d+, 0\.\d+\]") as err:
        prepare_packing(PackingSpec(n_particles=60, void_ratio=0.40, seed=5), packing_cache)
    assert "strain cycles" in str(err.value)  # densification was tried too


def state_digest(path) -> str:
    """The packing's state as numbers (radii, positions, cell, contacts and their forces,
    rotations, dt, iteration): equal digests, the same packing bit for bit (the file's bytes
    differ from run to run: YADE writes a time stamp into it)."""
    rve = RVE(path)
    try:
        c = rve.contacts()
        h = hashlib.sha256()
        for a in (rve.radii, rve.positions(), rve.cell, c.ids, c.normal_force, c.shear_force,
                  rve.particle_rotations(), np.array([rve.dt, rve.iteration], float)):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()
    finally:
        rve.close()


# Made by the procedure before densification existed (commit ba13591, Debian's YADE 2023.02a,
# the packings of every scene so far): reached by friction control at f = 0 in one trial, and
# by bisection at f = 0.0375 (6 trials). (spec, state digest, friction, DEM steps)
FRICTION_CONTROL_BEFORE = [
    (dict(n_particles=150, void_ratio=0.528, seed=11), "972570bae2345e73af5f5291", 0.0, 76000),
    (dict(n_particles=100, void_ratio=0.55, seed=3), "e657eb0472238d8c11e9f744", 0.0375, 240000),
]


@pytest.mark.requires_yade
@pytest.mark.parametrize("kwargs, digest, friction, steps", FRICTION_CONTROL_BEFORE)
def test_packing_that_friction_control_reaches_is_made_as_before(tmp_path, kwargs, digest,
                                                                 friction, steps):
    spec = PackingSpec(**kwargs)
    p = prepare_packing(spec, tmp_path)  # an empty cache: made now, by this code
    assert not p.from_cache and p.method == "friction" and p.id == spec.key()
    assert p.consolidation_friction == pytest.approx(friction, abs=1e-12)
    assert p.dem_steps == steps
    assert state_digest(p.path)[:24] == digest


@pytest.mark.requires_yade
def test_densification_reaches_e0_where_friction_control_misses(tmp_path, monkeypatch):
    """100 particles, seed 1: frictionless consolidation stops at e = 0.5525 > 0.528 + 0.01;
    strain cycles bring it to e0 ± tol; the packing is cached under its own key."""
    spec = PackingSpec(n_particles=100, void_ratio=0.528, seed=1)
    lines = []
    p = prepare_packing(spec, tmp_path, log=lines.append)
    first = p.metadata()["first_try"]
    assert min(first["void_ratios"]) > spec.void_ratio + spec.void_ratio_tol  # it misses
    assert 0.0 in first["frictions"]
    assert p.method == "densified" and p.metadata()["densification"]["cycles"] >= 1
    assert abs(p.void_ratio - 0.528) <= 0.01, p
    assert abs(p.pressure - 1e5) <= 0.02e5 and p.unbalanced_force <= 0.01
    assert p.id == densified_key(spec) != spec.key()
    rve = RVE(p.path)  # what was saved is what the RVE holds, with friction back at φ
    s, _ = rve.stress_and_tangent()
    assert abs(mean_stress(s) - 1e5) <= 0.02e5
    assert abs(H.void_ratio(rve.volume, rve.radii) - 0.528) <= 0.01
    assert np.abs(rve.contacts().shear_force).max() > 0
    rve.close()
    # progress lines (issue 15 item 5): no pressure nor unbalanced force before contacts exist
    assert any("no contacts yet" in line for line in lines)
    assert not any("nan" in line or "p=-0" in line for line in lines), lines
    with monkeypatch.context() as m:  # a second request: from the cache, no DEM
        m.setattr(packing_module, "consolidate", _no_dem)
        m.setattr(packing_module, "densify", _no_dem)
        again = prepare_packing(spec, tmp_path)
    assert again.from_cache and again.path == p.path and again.method == "densified"
    assert (again.void_ratio, again.id) == (p.void_ratio, p.id)


@pytest.mark.requires_yade
def test_densification_keeps_the_state_closer_to_e0(tmp_path):
    """A first cycle that overshoots e0 by more than the state before it was above: that state
    (saveTmp before the cycle, loadTmp after) is the one densified and saved."""
    spec = PackingSpec(n_particles=100, seed=1)
    start, out = tmp_path / "start.yade.gz", tmp_path / "out.yade.gz"
    r0 = consolidate(start, radii=spec.radii(), seed=1, pressure=1e5, consolidation_friction=0.0,
                     model=spec.contact, unbalanced_tol=0.005)
    lines = []
    r = densify(out, start_file=start, radii=spec.radii(), pressure=1e5,
                void_ratio_target=r0.void_ratio - 1e-3, model=spec.contact,
                unbalanced_tol=0.005, log=lines.append)
    assert any("back to the state before the last cycle" in line for line in lines), lines
    assert r.method == "densified" and r.cycles == 0
    assert abs(r.void_ratio - r0.void_ratio) < 1e-3 and r.unbalanced_force <= 0.005


@pytest.mark.parametrize("kwargs, field", [
    (dict(n_particles=5), "rve.particles"),
    (dict(radius_min=-1e-3), "rve.radius_min"),
    (dict(radius_min=5e-3, radius_max=4e-3), "rve.radius_min"),
    (dict(void_ratio=2.5), "rve.void_ratio"),
    (dict(void_ratio=float("nan")), "rve.void_ratio"),
    (dict(pressure=-1.0), "rve.pressure"),
    (dict(distribution="gaussian"), "rve.distribution"),
])
def test_bad_packing_input_is_refused_before_any_dem(kwargs, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        PackingSpec(**kwargs)


@pytest.mark.parametrize("g, words", [
    (np.full((3, 3), np.nan), "finite"),
    (np.eye(2), "shape"),
    (-2 * np.eye(3), "inverts"),
])
def test_bad_increment_is_refused(dense100, g, words):
    rve = RVE(dense100.path)
    it = rve.iteration
    with pytest.raises(ValueError, match=words):
        rve.apply_increment(g)
    assert rve.iteration == it  # no DEM step ran
    rve.close()
