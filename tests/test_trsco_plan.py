"""trsco on hand-built worlds: tall buildings flown around, segment clearance, crossing drones, solver cross-check."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from trsco_helpers import random_airspace, synthetic_world

from gcs_planner.planning.qp import solve
from gcs_planner.planning.trajectories import Plan
from gcs_planner.planning.trsco import plan
from gcs_planner.planning.trsco.airspace import Airspace, build_airspace
from gcs_planner.planning.trsco.region import RegionSettings, trust_region
from gcs_planner.planning.trsco.scp import build_subproblem, make_fleet, solve_step, violation
from gcs_planner.planning.verify import verify_plan
from gcs_planner.world.allocation import Allocation, DroneTask
from gcs_planner.world.world import World

N = 30


def _plan(world: World, tasks: list[DroneTask]) -> tuple[Plan, object]:
    result = plan(world, Allocation(tuple(tasks), int(world.street_mask.sum())))
    s = world.scenario
    p = Plan(s.name, "trsco", s.origin, world.city.cell_m, world.city.heights_m, s.limits, s.fleet.speed_mps,
             s.area_m, s.no_fly_zones, result.drones)
    return p, result


def test_tall_building_between_pad_and_presets_is_flown_around(tmp_path: Path) -> None:
    h = np.zeros((N, N))
    h[12:15, 4:26] = 48.0  # a wall taller than altitude_max - clearance = 45 m, x 12..15, y 4..26
    world = synthetic_world(tmp_path, h, 1, [[-5.0, 15.0]])
    presets = tuple((x, y, 30.0) for x, y in [(22.0, 12.0), (25.0, 15.0), (22.0, 18.0), (26.0, 21.0)])
    p, result = _plan(world, [DroneTask(0, (-5.0, 15.0), (), presets)])
    report = verify_plan(p)
    assert report.ok, report.violations[:3]
    w = np.asarray(p.drones[0].waypoints_m)
    assert w[:, 2].max() <= 50.0 + 1e-9
    assert (w[:, 1] < 4.0 - 5.0 + 1e-6).any() or (w[:, 1] > 26.0 + 5.0 - 1e-6).any()  # around an end of the wall
    assert result.status != "no_safe_plan"


def test_segment_clipping_a_corner_is_caught_and_repaired(tmp_path: Path) -> None:
    h = np.zeros((N, N))
    h[10:13, 10:13] = 30.0
    world = synthetic_world(tmp_path, h, 1, [[-5.0, 5.0]])
    air = build_airspace(world)
    a, b = np.array([4.0, 13.0, 25.0]), np.array([13.0, 4.0, 25.0])
    # both waypoints are 6 m from the building, but the straight segment passes 2.1 m from its corner
    assert world.is_flyable(*a) and world.is_flyable(*b)
    assert not air.clear(a, b)
    assert air.exact_distance(a, b) == pytest.approx(3.0 / math.sqrt(2.0), abs=1e-6)
    p, _ = _plan(world, [DroneTask(0, (-5.0, 5.0), (), (tuple(a), tuple(b)))])
    report = verify_plan(p)
    assert report.ok, report.violations[:3]
    assert report.min_clearance_m >= 5.0 - 1e-6


def test_raster_deficits_match_the_scalar_test_and_are_conservative(tmp_path: Path) -> None:
    rng, air = random_airspace(tmp_path, 5, 0.25, N)
    a = np.column_stack([rng.uniform(-15.0, 45.0, (400, 2)), rng.uniform(15.0, 55.0, 400)])
    b = np.column_stack([a[:, :2] + rng.uniform(-15.0, 15.0, (400, 2)), rng.uniform(15.0, 55.0, 400)])
    b[:40, :2] = a[:40, :2]  # vertical legs
    b[40:80, 1] = a[40:80, 1]  # axis-parallel legs
    a[80:120, :2] = np.round(a[80:120, :2] * 2.0) / 2.0  # end points on grid lines (h = 0.5 m)
    b[80:120, :2] = np.round(b[80:120, :2] * 2.0) / 2.0
    batched = air.deficits(a, b)
    scalar = np.array([air.segment_deficit(p, q, raster=air.floor_m) for p, q in zip(a, b, strict=True)])
    finite = np.isfinite(scalar)
    assert np.array_equal(np.isfinite(batched), finite)
    np.testing.assert_allclose(batched[finite], scalar[finite], rtol=0, atol=1e-9)
    clear = batched <= 0.0
    assert 20 < clear.sum() < len(clear) - 20
    # conservative: whatever the raster calls clear is clear by the exact segment-to-building distance
    assert (air.exact_distances(a[clear], b[clear]) >= air.clearance_m - 1e-9).all()


def test_box_floors_from_the_sparse_table_equal_the_brute_force_max(tmp_path: Path) -> None:
    rng, air = random_airspace(tmp_path, 7, 0.25, N)
    lo = rng.uniform(-12.0, 42.0, (300, 2))
    hi = lo + rng.uniform(0.0, 20.0, (300, 2)) * (rng.random((300, 1)) < 0.9)  # some boxes are points
    got = air.box_floors(lo, hi)
    want = np.array([air.box_floor(a[0], a[1], b[0], b[1]) for a, b in zip(lo, hi, strict=True)])
    assert np.array_equal(got, want)
    assert np.isinf(want).any() and np.isfinite(want).sum() > 100  # boxes off the raster and on it


def test_building_boxes_cover_every_built_cell_once_at_its_height() -> None:
    from gcs_planner.world.floors import building_boxes

    rng = np.random.default_rng(11)
    h = np.where(rng.random((40, 35)) < 0.3, rng.choice([12.0, 30.0, 47.0], (40, 35)), 0.0)
    h[5:12, 3:9] = 30.0  # a block of one height: one rectangle
    lo, hi = building_boxes(h, 2.0)
    count = np.zeros(h.shape, int)
    for a, b in zip(lo, hi, strict=True):
        i0, j0, i1, j1 = (int(round(v / 2.0)) for v in (a[0], a[1], b[0], b[1]))
        assert a[2] == 0.0 and (h[i0:i1, j0:j1] == b[2]).all()
        count[i0:i1, j0:j1] += 1
    assert np.array_equal(count, (h > 0).astype(int))
    assert len(lo) < (h > 0).sum()  # merged, not one box per cell


def test_batched_clearance_tests_agree_with_the_single_ones(tmp_path: Path) -> None:
    rng, air = random_airspace(tmp_path, 3, 0.2, N)
    a = np.column_stack([rng.uniform(-5.0, 35.0, (200, 2)), rng.uniform(20.0, 50.0, 200)])
    b = np.column_stack([a[:, :2] + rng.uniform(-12.0, 12.0, (200, 2)), rng.uniform(20.0, 50.0, 200)])
    single = np.array([air.exact_distance(p, q) for p, q in zip(a, b, strict=True)])
    np.testing.assert_allclose(air.exact_distances(a, b), single, rtol=0, atol=1e-9)
    clear = air.clear_many(a, b)
    assert clear.tolist() == [air.clear(p, q) for p, q in zip(a, b, strict=True)]
    assert 0 < clear.sum() < len(clear)  # both answers occur, so the comparison means something


def test_a_drone_with_no_way_home_on_the_raster_flies_back_the_way_it_came(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import gcs_planner.planning.trsco.build as build

    h = np.zeros((N, N))
    h[12:15, 4:26] = 30.0
    world = synthetic_world(tmp_path, h, 1, [[-5.0, 15.0]])
    real = build._connect

    def no_way_home(air, a, b, drone, what, *args, **kwargs):  # type: ignore[no-untyped-def]
        if what == "transit back to the pad":
            raise build.NoSafePoint("cut off")
        return real(air, a, b, drone, what, *args, **kwargs)

    monkeypatch.setattr(build, "_connect", no_way_home)
    monkeypatch.setattr(build, "_ridge", lambda *args: None)  # else the pad leg climbs over the wall itself
    presets = tuple((x, y, 30.0) for x, y in [(22.0, 12.0), (25.0, 15.0), (22.0, 18.0)])
    path = build.build_path(build_airspace(world), 0, (-5.0, 15.0), presets, 3.0, 1.0)
    pts = path.points_m
    first = next(i for i, m in enumerate(path.presets_m) if m is not None)
    last = max(i for i, m in enumerate(path.presets_m) if m is not None)
    # after the last preset: outbound points in reverse order (those the final shortcut pass keeps), down to the
    # climb column, then the pad; every leg of it clear
    back, out = pts[last + 1:-1], pts[1:last][::-1]
    k = 0
    for q in back:
        while k < len(out) and not np.allclose(out[k], q):
            k += 1
        assert k < len(out), f"{q} is not an outbound point (in reverse order)"
    np.testing.assert_allclose(back[-1], pts[1])  # the climb column above the pad
    air = build_airspace(world)
    assert air.clear_many(pts[last:-2], pts[last + 1:-1]).all()
    assert path.fixed[-2] and path.fixed[-1] and first >= 2
    np.testing.assert_allclose(pts[-1], [-5.0, 15.0, 0.0])
    p, _ = _plan(world, [DroneTask(0, (-5.0, 15.0), (), presets)])
    assert verify_plan(p).ok


def test_crossing_drones_are_separated(tmp_path: Path) -> None:
    world = synthetic_world(tmp_path, np.zeros((N, N)), 2, [[-5.0, 15.0], [15.0, -5.0]])
    east = tuple((x, 15.0, 30.0) for x in (5.0, 10.0, 15.0, 20.0, 25.0))
    north = tuple((15.0, y, 30.0) for y in (5.0, 10.0, 15.0, 20.0, 25.0))
    p, result = _plan(world, [DroneTask(0, (-5.0, 15.0), (), east), DroneTask(1, (15.0, -5.0), (), north)])
    report = verify_plan(p)
    assert report.ok, report.violations[:3]
    assert report.min_separation_m >= 5.0 - 1e-6
    assert max(result.extra["delays_s"]) > 0.0  # without a delay they meet at (15, 15, 30)


def _crossing_fleet(tmp_path: Path):
    world = synthetic_world(tmp_path, np.zeros((N, N)), 2, [[-5.0, 15.0], [15.0, -5.0]])
    air = build_airspace(world)
    t = np.linspace(0.0, 10.0, 6)
    a = np.column_stack([np.linspace(5, 25, 6), np.full(6, 15.0), np.full(6, 30.0)])
    b = np.column_stack([np.full(6, 15.0), np.linspace(5, 25, 6), np.full(6, 30.0)])
    nan = np.full((6, 2), np.nan)
    fixed = np.zeros(6, bool)
    fleet = make_fleet([t, t.copy()], [nan, nan.copy()], [fixed, fixed.copy()], air, 5.0, 5.0, 3.0)
    return fleet, np.concatenate([a.ravel(), b.ravel()])


def test_scp_recovers_from_an_infeasible_start_through_the_slack(tmp_path: Path) -> None:
    fleet, x0 = _crossing_fleet(tmp_path)
    assert violation(fleet, x0) > 4.0  # they collide at the middle waypoint
    res = trust_region(x0, lambda x, r: solve_step(fleet, x, r), lambda x: 0.0 + 100.0 * violation(fleet, x),
                       lambda x: violation(fleet, x), RegionSettings(radius_m=2.0, max_iterations=6))
    assert violation(fleet, res.x) <= 1e-6
    assert res.accepted >= 1


def test_native_piqp_and_cvxpy_agree_on_a_trsco_subproblem(tmp_path: Path) -> None:
    fleet, x0 = _crossing_fleet(tmp_path)
    sub = build_subproblem(fleet, x0, 1.0)
    assert sub.rows_separation > 0 and sub.rows_speed >= 0
    native = solve(sub.qp, "piqp")
    ref = solve(sub.qp, "cvxpy")
    assert np.allclose(native.x, ref.x, atol=1e-4)
    assert native.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-5)


def test_objective_on_the_fixed_pattern_equals_the_sparse_products(tmp_path: Path) -> None:
    import scipy.sparse as sp

    fleet, x0 = _crossing_fleet(tmp_path)
    x = x0 + np.random.default_rng(3).normal(scale=2.0, size=x0.size)
    p = build_subproblem(fleet, x, 1.0).qp.P[:x.size, :x.size]
    ref = sp.csr_matrix((x.size, x.size))
    for d, weight in ((fleet.d1, fleet.weights.length), (fleet.d2, fleet.weights.smooth)):
        a = np.maximum(np.linalg.norm((d @ x).reshape(-1, 3), axis=1), 1e-2)
        ref = ref + d.T @ sp.diags(np.repeat(weight / a, 3)) @ d
    assert abs(p - ref).max() < 1e-12 and abs(ref).max() > 0.1  # no presets here: no tracking diagonal


@pytest.mark.parametrize(("factor", "pads"), [(2, (20, 20, 20, 20)), (2, (3, 0, 7, 1)), (4, (9, 5, 0, 13))])
def test_floor_dilation_on_the_city_grid_equals_the_fine_grid_form(factor: int, pads: tuple[int, ...]) -> None:
    from gcs_planner.world.floors import dilated_floor, fine_dilation

    rng = np.random.default_rng(factor + sum(pads))
    heights = np.where(rng.random((17, 13)) < 0.3, rng.uniform(10.0, 50.0, (17, 13)), 0.0)
    h = 1.0 / factor if factor == 2 else 5.0 / factor
    fine = np.kron(heights, np.ones((factor, factor)))
    fine = np.pad(np.where(fine > 0, fine, -np.inf), ((pads[0], pads[1]), (pads[2], pads[3])),
                  constant_values=-np.inf)
    direct = fine_dilation(fine, h, 5.0)
    fast = dilated_floor(heights, factor, h, 5.0, pads)
    assert fast.shape == direct.shape and np.array_equal(fast, direct)
    assert np.isfinite(direct).sum() > fine.size // 4  # buildings do reach their surroundings


def test_difference_operators_are_kron_of_per_drone_differences(tmp_path: Path) -> None:
    import scipy.sparse as sp

    from gcs_planner.planning.trsco.scp import _diff_matrix

    world = synthetic_world(tmp_path, np.zeros((N, N)), 3, [[-5.0, 15.0], [15.0, -5.0], [-5.0, -5.0]])
    air = build_airspace(world)
    sizes = (6, 2, 9)
    times = [np.arange(float(n)) for n in sizes]
    fleet = make_fleet(times, [np.full((n, 2), np.nan) for n in sizes], [np.zeros(n, bool) for n in sizes], air,
                       5.0, 5.0, 3.0)
    eye3 = sp.eye(3)
    d1 = sp.kron(sp.block_diag([_diff_matrix(n, 1) for n in sizes]), eye3)
    d2 = sp.kron(sp.block_diag([_diff_matrix(n, 2) if n > 2 else sp.csr_matrix((0, n)) for n in sizes]), eye3)
    assert fleet.d1.shape == d1.shape and abs(fleet.d1 - d1).max() == 0.0
    assert fleet.d2.shape == d2.shape and abs(fleet.d2 - d2).max() == 0.0


def test_position_rows_of_many_drones_interpolate_each_drones_own_times(tmp_path: Path) -> None:
    # the separation rows find every drone's position at the merged breakpoints with one search over all the
    # drones' times: it must give np.interp of each drone's own polyline (held at both ends, exact at breakpoints)
    from gcs_planner.planning.trsco.scp import _position_rows

    world = synthetic_world(tmp_path, np.zeros((N, N)), 3, [[-5.0, 15.0], [15.0, -5.0], [-5.0, -5.0]])
    rng = np.random.default_rng(4)
    sizes = (7, 2, 12)
    times = [np.cumsum(rng.uniform(0.2, 3.0, n)) + rng.uniform(0.0, 20.0) for n in sizes]
    fleet = make_fleet(times, [np.full((n, 2), np.nan) for n in sizes], [np.zeros(n, bool) for n in sizes],
                       build_airspace(world), 5.0, 5.0, 3.0)
    pts = rng.normal(size=(sum(sizes), 3)) * 10.0
    drones = rng.integers(0, 3, 200)
    t = np.concatenate([rng.uniform(-5.0, 60.0, 150), rng.choice(np.concatenate(times), 50)])  # some at waypoints
    i, j, alpha = _position_rows(fleet, drones, t)
    got = (1 - alpha)[:, None] * pts[i] + alpha[:, None] * pts[j]
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    for k in range(200):
        d = drones[k]
        own = pts[first[d]:first[d] + sizes[d]]
        want = [np.interp(t[k], times[d], own[:, c]) for c in range(3)]
        assert np.allclose(got[k], want, atol=1e-9), (k, d, t[k])
        assert first[d] <= i[k] <= j[k] < first[d] + sizes[d]


def test_slow_legs_count_as_violations_and_the_subproblem_keeps_legs_fast(tmp_path: Path) -> None:
    # the verifier refuses a leg of >= 0.05 m flown below 0.2 m/s (vehicles fly it at their floor, early);
    # the SCP used to produce such legs by pulling two waypoints together without changing their times
    from gcs_planner.planning.verify import MIN_SPEED_MPS

    fleet, x0 = _crossing_fleet(tmp_path)  # 6 waypoints per drone, 2 s apart, 4 m legs
    pts = x0.reshape(-1, 3).copy()
    assert violation(fleet, x0) > 4.0  # (the two drones collide in the middle: the baseline violation)
    base = violation(fleet, x0)
    pts[1] = pts[0] + np.array([0.3, 0.0, 0.0])  # drone 0's first leg: 0.3 m in 2 s = 0.15 m/s
    slowed = pts.ravel()
    assert violation(fleet, slowed) == pytest.approx(base + (MIN_SPEED_MPS * 2.0 - 0.3), abs=0.05)
    # a leg the trust box could shrink into the slow regime gets the lower bound on its along row
    pts = x0.reshape(-1, 3).copy()
    pts[1] = pts[0] + np.array([1.0, 0.0, 0.0])  # 1 m in 2 s: fast enough, but r = 1 could shrink it to ~0
    sub = build_subproblem(fleet, pts.ravel(), 1.0)
    assert np.any(np.isclose(sub.qp.g_l, 1.05 * MIN_SPEED_MPS * 2.0))
    x_new, _ = solve_step(fleet, pts.ravel(), 1.0)
    leg = np.linalg.norm(x_new.reshape(-1, 3)[1] - x_new.reshape(-1, 3)[0])
    assert leg >= MIN_SPEED_MPS * 2.0 - 1e-6


def test_separation_is_planned_with_a_tracking_margin() -> None:
    """Vehicles trail a timed plan a little (acceleration, climb rate, acceptance radius): trsco keeps
    separation_m + tracking_margin_m between drones, while the verifier checks separation_m itself."""
    from dataclasses import replace

    from gcs_planner.planning.service import plan_scenario
    from gcs_planner.planning.trsco import TrscoSettings
    from gcs_planner.world.scenario import load_scenario

    scenario = load_scenario(Path(__file__).resolve().parents[1] / "missions" / "paper-10.toml")
    margin = TrscoSettings().tracking_margin_m
    assert margin >= 0.5
    tight = replace(scenario, limits=replace(scenario.limits, separation_m=scenario.limits.separation_m + margin))
    wide = plan_scenario(scenario)
    assert wide.metrics is not None and wide.metrics.verified
    assert wide.metrics.min_separation_m >= scenario.limits.separation_m + margin
    # the margin is planned, not demanded: the same fleet with the margin inside separation_m still plans
    assert plan_scenario(tight).metrics.min_separation_m >= tight.limits.separation_m


def test_the_floor_profile_is_the_raster_under_each_piece_of_the_leg(tmp_path: Path) -> None:
    rng, air = random_airspace(tmp_path, 9, 0.25, N)
    nu, nv = air.shape
    for k in range(300):
        a = rng.uniform(-25.0, 55.0, 2)
        b = a + rng.uniform(-20.0, 20.0, 2)
        if k % 5 == 0:
            b[1] = a[1]  # axis-parallel
        if k % 7 == 0:
            a, b = np.round(a * 2.0) / 2.0, np.round(b * 2.0) / 2.0  # on grid lines (h = 0.5 m)
        t, floors = air.floor_profile(a, b)
        want_t, u, v = air._pieces(a, b)
        inside = (u >= 0) & (v >= 0) & (u < nu) & (v < nv)
        want = np.full(u.size, np.inf)
        want[inside] = air.floor_m[u[inside], v[inside]]
        np.testing.assert_array_equal(t, want_t)
        np.testing.assert_array_equal(floors, want)


def _four_drones(tmp_path: Path, seed: int) -> tuple[Airspace, tuple[int, ...], np.random.Generator,
                                                      list[np.ndarray]]:
    """An open city's airspace, four drones of 6, 2, 9 and 3 waypoints, a generator, and presets on about half
    of their waypoints (NaN elsewhere): fleets whose every drone length the stacked operators must handle."""
    world = synthetic_world(tmp_path, np.zeros((N, N)), 4, [[-5.0, 15.0], [15.0, -5.0], [-5.0, -5.0], [0.0, -5.0]])
    sizes = (6, 2, 9, 3)
    rng = np.random.default_rng(seed)
    presets = [np.where(rng.random((n, 1)) < 0.5, rng.uniform(0.0, 20.0, (n, 2)), np.nan) for n in sizes]
    return build_airspace(world), sizes, rng, presets


def test_objective_bands_equal_the_sparse_products_for_drones_of_every_length(tmp_path: Path) -> None:
    import scipy.sparse as sp

    air, sizes, rng, presets = _four_drones(tmp_path, 4)
    fleet = make_fleet([np.arange(float(n)) for n in sizes], presets, [np.zeros(n, bool) for n in sizes], air,
                       5.0, 5.0, 3.0)
    x = rng.uniform(0.0, 30.0, 3 * sum(sizes))
    p = build_subproblem(fleet, x, 1.0).qp.P[:x.size, :x.size]
    ref = sp.diags(np.column_stack([np.where(np.isnan(np.vstack(presets)), 0.0, 2.0 * fleet.weights.track),
                                    np.zeros(sum(sizes))]).ravel())
    for d, weight in ((fleet.d1, fleet.weights.length), (fleet.d2, fleet.weights.smooth)):
        a = np.maximum(np.linalg.norm((d @ x).reshape(-1, 3), axis=1), 1e-2)
        ref = ref + d.T @ sp.diags(np.repeat(weight / a, 3)) @ d
    assert abs(p - ref).max() < 1e-12
    assert p.nnz == (abs(fleet.d1.T) @ abs(fleet.d1) + abs(fleet.d2.T) @ abs(fleet.d2) + sp.eye(x.size)).nnz


def test_interval_distances_are_the_closest_approach_over_each_interval() -> None:
    from gcs_planner.planning.timed import interval_distances

    rng = np.random.default_rng(8)
    for _ in range(40):
        na, nb = rng.integers(1, 12, 2)
        ta, tb = np.sort(rng.uniform(0.0, 60.0, na)), np.sort(rng.uniform(10.0, 70.0, nb))
        tb[:min(na, nb) // 2] = ta[:min(na, nb) // 2]  # shared breakpoints
        tb.sort()
        pa, pb = rng.uniform(0.0, 30.0, (na, 3)), rng.uniform(0.0, 30.0, (nb, 3))
        t, dist = interval_distances(ta, pa, tb, pb)
        assert np.all(np.diff(t) > 0) and set(t) == set(ta) | set(tb)
        for k in range(len(t) - 1):  # sampled densely: never closer than the interval's minimum, and reaching it
            s = np.linspace(t[k], t[k + 1], 401)
            rel = np.column_stack([np.interp(s, ta, pa[:, c]) - np.interp(s, tb, pb[:, c]) for c in range(3)])
            sampled = np.linalg.norm(rel, axis=1)
            assert sampled.min() >= dist[k] - 1e-9
            assert sampled.min() <= dist[k] + 1e-3 * (1.0 + np.ptp(sampled))


def test_the_self_check_retests_only_moved_segments_of_every_drone_at_once(tmp_path: Path) -> None:
    from gcs_planner.planning.trsco import _building_deficit

    h = np.zeros((N, N))
    h[10:14, 10:14] = 40.0  # a 40 m block: its floor is 45 m
    air = build_airspace(synthetic_world(tmp_path, h, 2, [[-5.0, 2.0], [-5.0, 8.0]]))

    def flight(z: float, y: float) -> np.ndarray:
        return np.array([[-5.0, y, 0.0], [-5.0, y, z], [2.0, y, z], [25.0, 12.0, z], [30.0, 12.0, z],
                         [-5.0, y, z], [-5.0, y, 0.0]])

    high, low = flight(48.0, 2.0), flight(30.0, 8.0)  # the low one crosses the block
    assert _building_deficit(air, [high, low], [high.copy(), low.copy()]) == -1.0  # nothing moved: nothing tested
    moved = low.copy()
    moved[3, 1] += 0.5  # a point of the low flight moved: its legs are tested, and clip the block
    assert _building_deficit(air, [high, moved], [high, low]) == 1.0
    raised = low.copy()
    raised[2:6, 2] = 48.0  # moved, and clear
    assert _building_deficit(air, [high, raised], [high, low]) == -1.0


def test_fleet_objective_and_violation_are_the_sums_of_each_drones_own(tmp_path: Path) -> None:
    from gcs_planner.planning.timed import interval_distances
    from gcs_planner.planning.trsco.scp import objective
    from gcs_planner.planning.verify import MIN_LEG_M, MIN_SPEED_MPS

    air, sizes, rng, presets = _four_drones(tmp_path, 6)
    fixed = [rng.random(n) < 0.3 for n in sizes]
    times = [np.cumsum(rng.uniform(0.5, 3.0, n)) for n in sizes]
    fleet = make_fleet(times, presets, fixed, air, 5.0, 5.0, 3.0, climb_mps=2.5, descent_mps=1.5)
    x = rng.uniform(0.0, 60.0, 3 * sum(sizes))
    w = fleet.weights
    f_ref = v_ref = 0.0
    for pts, t, pre, fx in zip(fleet.split(x), times, presets, fixed, strict=True):
        d1 = np.diff(pts, axis=0)
        length, dt = np.linalg.norm(d1, axis=1), np.diff(t)
        f_ref += w.length * length.sum() + w.smooth * np.linalg.norm(np.diff(d1, axis=0), axis=1).sum()
        m = ~np.isnan(pre[:, 0])
        f_ref += w.track * ((pts[m, :2] - pre[m]) ** 2).sum()
        legs = ~(fx[:-1] & fx[1:])
        slow = (length >= MIN_LEG_M) & legs
        v_ref += np.maximum(length - 5.0 * dt, 0.0).sum()
        v_ref += np.maximum(MIN_SPEED_MPS * dt[slow] - length[slow], 0.0).sum()
        rise, legs_dt = d1[legs, 2], dt[legs]
        v_ref += np.maximum(rise - 2.5 * legs_dt, 0.0).sum() + np.maximum(-rise - 1.5 * legs_dt, 0.0).sum()
        v_ref += np.maximum(np.linalg.norm(pts[m, :2] - pre[m], axis=1) - 3.0, 0.0).sum()
        z = pts[1:-1, 2]
        v_ref += np.maximum(20.0 - z, 0.0).sum() + np.maximum(z - 50.0, 0.0).sum()
    split = fleet.split(x)
    for i in range(len(sizes)):
        for j in range(i + 1, len(sizes)):
            v_ref += np.maximum(5.0 - interval_distances(times[i], split[i], times[j], split[j])[1], 0.0).sum()
    assert objective(fleet, x) == pytest.approx(f_ref, rel=1e-12)
    assert violation(fleet, x) == pytest.approx(v_ref, rel=1e-12) and v_ref > 1.0


def test_raster_tests_on_an_inexact_cell_and_legs_longer_than_the_raster(tmp_path: Path) -> None:
    from gcs_planner.world.city import write_heights_csv
    from gcs_planner.world.scenario import parse_scenario
    from gcs_planner.world.world import build_world

    rng = np.random.default_rng(12)
    heights = np.where(rng.random((12, 10)) < 0.3, rng.uniform(10.0, 50.0, (12, 10)), 0.0)
    (tmp_path / "h.csv").write_text(write_heights_csv(np.pad(heights, ((0, 0), (0, 2)))))
    world = build_world(parse_scenario({
        "name": "inexact", "origin": {"lat": 52.5, "lon": 13.4, "alt_amsl_m": 30.0},
        "city": {"heights_csv": str(tmp_path / "h.csv"), "cell_m": 3.5}, "area": {"margin_m": 10.0},
        "fleet": {"drones": 1, "waypoints": 10, "speed_mps": 5.0, "pads": [[-5.0, 5.0]]},
        "limits": {"altitude_min_m": 20.0, "altitude_max_m": 50.0, "clearance_m": 5.0, "separation_m": 5.0,
                   "deviation_m": 3.0, "max_path_m": 2000.0}}))
    air = build_airspace(world)
    assert air.h_m == pytest.approx(3.5 / 3)  # a cell whose inverse is not exact in binary
    ox, oy = air.origin_m
    a = np.column_stack([rng.uniform(-15.0, 55.0, (300, 2)), rng.uniform(15.0, 55.0, 300)])
    b = np.column_stack([a[:, :2] + rng.uniform(-20.0, 20.0, (300, 2)), rng.uniform(15.0, 55.0, 300)])
    k = rng.integers(0, air.shape[0], 60)
    a[:60, 0] = b[:60, 0] = ox + k * air.h_m  # legs lying on a grid line
    b[60:80] = a[60:80] + np.array([400.0, -300.0, 0.0])  # far off the raster: more lines than it has cells
    batched = air.deficits(a, b)
    scalar = np.array([air.segment_deficit(p, q, raster=air.floor_m) for p, q in zip(a, b, strict=True)])
    assert np.array_equal(np.isfinite(batched), np.isfinite(scalar)) and np.isinf(batched[60:80]).all()
    finite = np.isfinite(scalar)
    np.testing.assert_allclose(batched[finite], scalar[finite], rtol=0, atol=1e-9)
    assert finite.sum() > 50
    for p, q in zip(a[60:65], b[60:65], strict=True):  # every crossing of a long leg is a breakpoint
        t, floors = air.floor_profile(p, q)
        np.testing.assert_array_equal(t, air._pieces(p, q)[0])
        assert np.isinf(floors).any()
    assert np.isinf(air.floor_profile(np.array([np.nan, 1.0]), np.array([3.0, 4.0]))[1]).all()  # NaN: blocked
