"""studies.selective_resolve: the share of tail Newton rounds a selective re-solve could skip,
on a synthetic RVE log with a known answer (a linear law plus stress noise)."""
from __future__ import annotations

import numpy as np

import data_schema as S
from studies.selective_resolve import selective_share
from tests.test_schema import solve_rows, symmetric_tangent

POINTS, ROUNDS, NOISE = 40, 5, 1e-3


def write_log(path, still):
    """POINTS points, ROUNDS Newton rounds of one step: σ = σ0 + D:H + noise·|σ0|·ξ. The first
    `still` points keep their increment after round 1; the others move it by 10 % a round."""
    rng = np.random.default_rng(0)
    d = symmetric_tangent(rng, 1)[0] * 10.0
    s0 = -1e5 * np.eye(3)
    h = rng.normal(size=(POINTS, 3, 3)) * 1e-4
    with S.RecordWriter(path, "rve_solve", mode="w") as w:
        for k in range(ROUNDS):
            if k >= 2:
                h[still:] *= 1.1
            stress = (s0 + np.einsum("ijkl,nkl->nij", d, h)
                      + NOISE * 1e5 * rng.normal(size=(POINTS, 3, 3)) / 3)
            rows = solve_rows(POINTS)
            rows.update(iteration=np.full(POINTS, k), gauss_point=np.arange(POINTS),
                        grad_du=h.copy(), stress=stress,
                        tangent=np.broadcast_to(d, (POINTS, 3, 3, 3, 3)))
            w.append(rows)
        w.commit()
    return path


def test_points_whose_increment_stays_are_the_skippable_share(tmp_path):
    s = selective_share(write_log(tmp_path / "rve_log.h5", still=10), tail_from=2)
    assert s["point_rounds"] == POINTS * (ROUNDS - 2)
    assert s["share_below_noise"] == 0.25             # 10 of 40 points stay still
    # the noise floor is the scatter the still points show: ~NOISE of |σ|, not their zero move
    assert 0.3 * NOISE < s["noise"] < 3 * NOISE
    assert s["share_actual_below_noise"] <= 0.3


def test_a_log_where_every_point_moves_has_nothing_to_skip(tmp_path):
    s = selective_share(write_log(tmp_path / "rve_log.h5", still=0), tail_from=2)
    # with no still point the floor is the smallest moves' own change (the lowest decile's
    # median), so about 5 % fall below it: the measure overstates what can be skipped
    assert s["share_below_noise"] < 0.1
