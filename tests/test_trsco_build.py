"""trsco construction: detours and lifts that cost least length, each leg still clear of every building."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from trsco_helpers import synthetic_world

from gcs_planner.planning.trsco import build
from gcs_planner.planning.trsco.airspace import Airspace, build_airspace

N = 30


def _legs_clear(air: Airspace, pts: list[np.ndarray] | np.ndarray) -> bool:
    p = np.asarray(pts, float)
    return bool(air.clear_many(p[:-1], p[1:]).all())


def _walled_block(tmp_path: Path) -> Airspace:
    """A 48 m block (keep-out: 48 + 5 > 50) on the leg y = 8.5, with 30 m bars along both sides of it."""
    h = np.zeros((N, N))
    h[14:17, 6:11] = 48.0
    h[8:23, 0:2] = 30.0
    h[8:23, 15:17] = 30.0
    return build_airspace(synthetic_world(tmp_path, h, 1, [[-5.0, 8.5]]))


def test_a_one_corner_detour_climbs_only_as_high_as_its_corner_needs(tmp_path: Path) -> None:
    air = _walled_block(tmp_path)
    a, b = np.array([5.0, 8.5, 25.0]), np.array([25.0, 8.5, 25.0])
    assert not air.clear_many(a[None], b[None])[0]
    found = build._one_corner(air, a, b, 25.0)
    assert found is not None
    _, pts = found
    z = pts[0][2]
    # every corner crosses or passes a 30 m bar: 35 m is needed, not the band top (was: 49.98)
    assert 35.0 <= z <= 37.0
    assert all(p[2] == z for p in pts)
    assert _legs_clear(air, [a, *pts, b])


def test_a_transit_past_a_keep_out_block_is_not_flown_at_the_band_top(tmp_path: Path) -> None:
    air = _walled_block(tmp_path)
    presets = ((25.0, 8.5, 25.0), (25.0, 9.5, 25.0))
    path = build.build_path(air, 0, (-5.0, 8.5), presets, 3.0, 1.0)
    assert path.dropped_presets == 0
    assert path.points_m[:, 2].max() < 40.0
    assert _legs_clear(air, path.points_m[1:-1])


def test_a_preset_exactly_clearance_from_a_wall_is_not_lifted_over_its_roof(tmp_path: Path) -> None:
    h = np.zeros((N, N))
    h[10:20, 10:14] = 40.0  # its north face at y = 14
    air = build_airspace(synthetic_world(tmp_path, h, 1, [[-5.0, 5.0]]))
    assert air.point_floor(15.0, 19.0) > 40.0  # the planner's 2 mm margin puts y = 19 over the roof
    p = build._lift_preset(air, (15.0, 19.0, 25.0), 3.0, 0, 0)
    assert p[2] <= 25.0 + build.MARGIN_M + 1e-9  # a hair north instead of 15 m up
    assert 0.0 < np.hypot(p[0] - 15.0, p[1] - 19.0) <= 0.1
    assert air.point_floor(p[0], p[1]) <= p[2]


def test_the_climb_beside_a_roof_corner_uses_the_exact_test_or_a_sidestep(tmp_path: Path) -> None:
    h = np.zeros((N, N))
    h[7:11, 0:4] = 26.0  # its corner (11, 0) is 5.4 m from the pad, 4.84 m from the straight leg
    air = build_airspace(synthetic_world(tmp_path, h, 1, [[13.0, -5.0]]))
    pad, target = (13.0, -5.0), np.array([18.0, 0.5, 21.0])
    climb, clear = build._climb_point(air, pad, target)
    assert clear and air.clear_many(climb[None], target[None])[0]
    raster_lowest = min(z for z in np.arange(21.0, 50.0, 0.5)
                        if air.deficits(np.array([[*pad, z]]), target[None])[0] <= 0.0)
    assert climb[2] < raster_lowest - 3.0  # the raster alone would climb ~8 m higher
    pts = build._pad_leg(air, pad, target)
    # side-stepping the corner at the target's level is shorter than any climb over it
    assert max(p[2] for p in pts) <= target[2] + 1e-9
    assert np.allclose(pts[0][:2], pad)
    assert _legs_clear(air, [*pts, target])
    length = np.linalg.norm(np.diff(np.array([*pts, target]), axis=0), axis=1).sum()
    assert length < (climb[2] - target[2]) + np.linalg.norm(target - climb)


def test_a_route_gives_up_only_when_it_is_surely_longer_than_the_bound(tmp_path: Path) -> None:
    air = _walled_block(tmp_path)
    start, goal = (5.0, 8.5), (25.0, 8.5)
    full = air.route(start, goal, 40.0)
    assert full is not None and len(full) >= 1
    pts = np.array([start, *full, goal])
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    air._routes.clear()
    assert air.route(start, goal, 40.0, longer_than_m=0.5 * length) is None  # surely longer than half of it
    assert air.route(start, goal, 40.0) == full  # the bounded give-up was not memoised as "no route"
    air._routes.clear()
    assert air.route(start, goal, 40.0, longer_than_m=length + 1.0) == full  # could be shorter: searched


def test_the_search_for_a_preset_spot_is_bounded_whatever_the_deviation(tmp_path: Path) -> None:
    h = np.zeros((N, N))
    h[10:20, 10:14] = 48.0  # keep-out: a preset inside has to move out of it
    air = build_airspace(synthetic_world(tmp_path, h, 1, [[-5.0, 5.0]]))
    moved = build._lift_preset(air, (15.0, 12.0, 25.0), 10.0, 0, 0)
    assert np.hypot(moved[0] - 15.0, moved[1] - 12.0) <= 9.5 and air.point_floor(moved[0], moved[1]) <= moved[2]
    with pytest.raises(build.NoSafePoint, match="on a 396 m grid out to deviation_m 10000"):
        build._lift_preset(air, (15.0, 12.0, 25.0), 1e4, 0, 0)  # a 49 x 49 grid, not 76001 x 76001 spots


def test_a_drone_whose_every_preset_is_unflyable_gets_a_certificate_not_a_crash(tmp_path: Path) -> None:
    h = np.zeros((N, N))
    h[8:22, 8:22] = 48.0  # every spot within deviation_m of (15, 15) is keep-out
    air = build_airspace(synthetic_world(tmp_path, h, 1, [[-5.0, 5.0]]))
    with pytest.raises(build.NoSafePoint, match="none of its 1 presets has a safe point; first: drone 0: preset 0"):
        build.build_path(air, 0, (-5.0, 5.0), ((15.0, 15.0, 25.0),), 3.0, 1.0)


def test_exact_floors_of_finite_points_ignore_a_nan_beside_them(tmp_path: Path) -> None:
    h = np.zeros((N, N))
    h[10:20, 10:14] = 40.0
    air = build_airspace(synthetic_world(tmp_path, h, 1, [[-5.0, 5.0]]))
    both = air.point_floors(np.array([15.0, np.nan]), np.array([16.0, 16.0]))
    assert both[0] == air.point_floor(15.0, 16.0) > 40.0
    assert both[1] == np.inf  # a non-finite point is nowhere flyable


def test_the_lowest_connected_level_is_where_a_walled_yard_opens(tmp_path: Path) -> None:
    h = np.zeros((N, N))
    h[10:20, 10] = h[10:20, 19] = h[10, 10:20] = h[19, 10:20] = 30.0  # a closed 30 m wall round a yard
    air = build_airspace(synthetic_world(tmp_path, h, 1, [[-5.0, 5.0]]))
    start, goal = (2.0, 2.0), (15.0, 15.0)  # outside, and the yard's centre
    level = air.lowest_connected_level(start, goal, 22.0, 49.0)
    assert level is not None and 35.0 <= level <= 37.5  # over the wall: roof + clearance, on the 2.5 m steps
    assert air.route(start, goal, 22.0) is None
    corners = air.route(start, goal, level)
    assert corners is not None
    assert _legs_clear(air, [[*p, level] for p in [start, *corners, goal]])
    assert air.lowest_connected_level(start, goal, 22.0, 30.0) is None  # not below 30 m
    assert air.lowest_connected_level(start, (3.0, 3.0), 22.0, 49.0) == 22.0


def test_the_shortcut_pass_drops_only_unneeded_free_corners(tmp_path: Path) -> None:
    air = _walled_block(tmp_path)  # the 48 m block: x 14..17, y 6..11
    pts = [np.array(p, float) for p in [(-5, 8.5, 0), (-5, 8.5, 45), (5, 8.5, 45), (15.5, 22, 45), (25, 8.5, 45),
                                        (25, 9.5, 45), (25, 9.5, 0)]]
    pre: list[tuple[float, float] | None] = [None, None, None, None, (25.0, 8.5), None, None]
    fixed = [True, True, False, False, False, False, True]
    assert _legs_clear(air, pts[1:-1])
    build._shortcut(air, pts, pre, fixed)
    kept = [tuple(float(c) for c in p) for p in pts]
    assert (5.0, 8.5, 45.0) not in kept  # on the way to the next corner anyway: dropped
    assert (15.5, 22.0, 45.0) in kept  # round the block: the leg without it would cross the keep-out
    assert (25.0, 8.5, 45.0) in kept  # a preset stays
    assert (25.0, 9.5, 45.0) in kept  # the last point before the pinned descent is never dropped
    assert kept[:2] == [(-5.0, 8.5, 0.0), (-5.0, 8.5, 45.0)] and kept[-1] == (25.0, 9.5, 0.0)
    assert len(pts) == len(pre) == len(fixed) == 6
    assert _legs_clear(air, pts[1:-1])


def test_a_leg_along_a_long_low_roof_is_routed_round_it_not_raised_over_it(tmp_path: Path) -> None:
    # a 33 m roof (floor 38 m) 100 m long beside the leg y = 12.5 at 30 m: no single corner within reach clears
    # it, so the first answer is climbing over it (+2 x 8 m); a route hugging its clearance ring adds ~1 m
    h = np.zeros((120, 120))  # (the city grid is square)
    h[10:110, 0:10] = 33.0
    air = build_airspace(synthetic_world(tmp_path, h, 1, [[-5.0, 12.5]]))
    a, b = np.array([4.5, 12.5, 30.0]), np.array([115.5, 12.5, 30.0])
    assert not air.clear(a, b)
    mid = build._connect(air, a, b, 0, "test leg")
    assert a[2] == 30.0 and b[2] == 30.0  # not raised
    path = [a, *mid, b]
    assert mid and _legs_clear(air, path)
    length = sum(float(np.linalg.norm(q - p)) for p, q in zip(path, path[1:], strict=False))
    assert length < 111.0 + 3.0 < 111.0 + 2 * (38.0 - 30.0)


def _length(pts: list[np.ndarray]) -> float:
    return float(np.linalg.norm(np.diff(np.array(pts, float), axis=0), axis=1).sum())


def test_a_ridge_climbs_along_the_leg_only_as_high_as_the_roof_under_it_needs(tmp_path: Path) -> None:
    h = np.zeros((N, N))
    h[13:17, 0:30] = 35.0  # a 35 m bar across the leg y = 15 (floor 40 m), 15 m from each end
    air = build_airspace(synthetic_world(tmp_path, h, 1, [[-5.0, 5.0]]))
    a, b = np.array([0.0, 15.0, 30.0]), np.array([30.0, 15.0, 30.0])
    assert not air.clear(a, b)
    found = build._ridge(air, a, b)
    assert found is not None
    length, pts = found
    assert _legs_clear(air, [a, *pts, b]) and length == pytest.approx(_length([a, *pts, b]))
    assert max(p[2] for p in pts) <= 40.0 + build.MARGIN_M + 1e-6  # over the bar, no higher
    assert all(abs(p[1] - 15.0) < 1e-9 and 0.0 < p[0] < 30.0 for p in pts)  # in the leg's vertical plane
    flown_level = 30.0 + 2 * (40.0 + build.MARGIN_M - 30.0)  # both ends raised to the bar's floor
    assert length < flown_level - 10.0  # two slopes instead of climb + level + descent
    mid = build._connect(air, a.copy(), b.copy(), 0, "test leg")
    assert _length([a, *mid, b]) <= length + 1e-9  # the construction takes it (or something shorter)


def test_a_ridge_is_refused_over_keep_out(tmp_path: Path) -> None:
    air = _walled_block(tmp_path)  # the 48 m block on y = 8.5 cannot be overflown in the band
    assert build._ridge(air, np.array([5.0, 8.5, 25.0]), np.array([25.0, 8.5, 25.0])) is None


def test_a_level_route_draped_over_its_polyline_is_shorter_and_keeps_its_corners(tmp_path: Path) -> None:
    air = _walled_block(tmp_path)
    a, b = np.array([5.0, 8.5, 25.0]), np.array([25.0, 8.5, 25.0])
    corners = air.route((5.0, 8.5), (25.0, 8.5), 45.0)  # round the block, over the 30 m bars, at 45 m
    assert corners
    level = [np.array([5.0, 8.5, 45.0]), *[np.array([x, y, 45.0]) for x, y in corners],
             np.array([25.0, 8.5, 45.0])]
    way = (_length([a, *level, b]), level)
    draped = build._draped(air, a, b, way)
    assert draped[0] < way[0] - 5.0  # no climb to 45 m at one end and descent at the other
    pts = [a, *draped[1], b]
    assert _legs_clear(air, pts)
    xy = {(round(float(p[0]), 6), round(float(p[1]), 6)) for p in draped[1]}
    assert all((round(x, 6), round(y, 6)) in xy for x, y in corners)  # the route's corners stay where they were


def test_a_pad_leg_climbs_on_its_way_instead_of_straight_up(tmp_path: Path) -> None:
    air = build_airspace(synthetic_world(tmp_path, np.zeros((N, N)), 1, [[-5.0, 15.0]]))
    pad, target = (-5.0, 15.0), np.array([25.0, 15.0, 38.0])
    pts = build._pad_leg(air, pad, target)
    low = air.altitude_min_m + build.MARGIN_M
    np.testing.assert_allclose(pts[0], [*pad, low])  # the vertical take-off ends at the band's floor
    flown = _length([np.array([*pad, 0.0]), *pts, target])
    assert flown == pytest.approx(low + float(np.hypot(30.0, 38.0 - low)))
    assert flown < 38.0 + 30.0 - 10.0  # straight up to 38 m, then level: ~12 m longer
    assert _legs_clear(air, [*pts, target])


def test_a_construction_far_over_the_reference_is_built_again_and_the_shorter_kept(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import gcs_planner.planning.trsco as trsco
    from gcs_planner.world.allocation import DroneTask, reference_length_m

    air = build_airspace(synthetic_world(tmp_path, np.zeros((N, N)), 1, [[-5.0, 5.0]]))
    presets = tuple((float(x), 5.0, 21.0) for x in range(2, 26, 2))
    task = DroneTask(0, (-5.0, 5.0), (), presets)
    ref = reference_length_m(task)
    assert ref == pytest.approx(2 * 21.0 + 2 * 29.0)
    lengths = {1.0: 0.0, None: 0.0}
    tried: list[float | None] = []

    def fake(air_, drone, pad, pres, dev, q):  # type: ignore[no-untyped-def]
        tried.append(q)
        pts = np.array([[0.0, 0.0, 0.0], [lengths[q], 0.0, 0.0]])
        return build.Path(drone, pad, pts, (None, None), (True, True))

    monkeypatch.setattr(trsco, "build_path", fake)
    lengths.update({1.0: 1.04 * ref, None: 0.9 * ref})  # the flat one within 5 %: the other is not built
    assert trsco._shortest(air, task, 3.0, (1.0, None)).length_m == pytest.approx(1.04 * ref) and tried == [1.0]
    tried.clear()
    lengths.update({1.0: 1.2 * ref, None: 1.1 * ref})  # beyond: both built, the shorter kept
    assert trsco._shortest(air, task, 3.0, (1.0, None)).length_m == pytest.approx(1.1 * ref)
    assert tried == [1.0, None]
    tried.clear()
    lengths.update({1.0: 1.2 * ref, None: 1.3 * ref})
    assert trsco._shortest(air, task, 3.0, (1.0, None)).length_m == pytest.approx(1.2 * ref)


def test_timing_gives_a_steep_leg_the_time_its_climb_or_descent_needs_but_not_the_pad_columns() -> None:
    pts = np.array([[0, 0, 0], [0, 0, 20], [2, 0, 40], [12, 0, 40], [13, 0, 25], [20, 0, 23], [20, 0, 0]], float)
    _, t = build.timed(pts, 5.0, climb_mps=2.5, descent_mps=1.5)
    dt = np.diff(t)
    assert dt[0] == pytest.approx(20.0 / 5.0) and dt[-1] == pytest.approx(23.0 / 5.0)  # take-off, landing
    assert dt[1] == pytest.approx(20.0 / 2.5)  # 20 m up over 2 m: the climb rate decides
    assert dt[2] == pytest.approx(10.0 / 5.0)  # level
    assert dt[3] == pytest.approx(15.0 / 1.5)  # 15 m down over 1 m: the descent rate decides
    assert dt[4] == pytest.approx(math.hypot(7.0, 2.0) / 5.0)  # shallow: the speed decides
    _, t0 = build.timed(pts, 5.0)
    assert np.diff(t0)[1] == pytest.approx(math.hypot(2.0, 20.0) / 5.0)  # no rates given: speed only


def test_the_routing_grid_graph_has_every_step_between_free_cells_and_no_cut_corner() -> None:
    from gcs_planner.planning.trsco.airspace import _grid_graph

    rng = np.random.default_rng(3)
    free = rng.random((9, 7)) > 0.35
    g = _grid_graph(free, 0.5).tocoo()
    got = {(int(r), int(c)): float(w) for r, c, w in zip(g.row, g.col, g.data, strict=True)}
    want = {}
    nu, nv = free.shape
    for u in range(nu):
        for v in range(nv):
            for du in (-1, 0, 1):
                for dv in (-1, 0, 1):
                    uu, vv = u + du, v + dv
                    if (du or dv) and 0 <= uu < nu and 0 <= vv < nv and free[u, v] and free[uu, vv] \
                            and (not (du and dv) or (free[uu, v] and free[u, vv])):
                        want[(u * nv + v, uu * nv + vv)] = 0.5 * math.hypot(du, dv)
    assert got == pytest.approx(want)
    assert 40 < len(want) < 8 * free.size  # some steps exist, some are refused
