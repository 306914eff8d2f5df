"""The independent verifier on hand-built plans that must pass and must fail, plus exactness and speed."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs_planner.geo import Origin
from gcs_planner.planning.trajectories import DroneTrajectory, Plan
from gcs_planner.planning.verify import _segment_box_distance, verify_plan
from gcs_planner.world.allocation import allocate, reference_flight
from gcs_planner.world.scenario import Limits, parse_scenario
from gcs_planner.world.world import build_world

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
SPEED = 5.0
LIMITS = Limits(altitude_min_m=20.0, altitude_max_m=50.0, clearance_m=5.0, separation_m=5.0, deviation_m=3.0,
                max_path_m=1000.0)

# 10 x 10 cells of 2 m, asymmetric: a 30 m block on cell (6, 2) = x [12, 14], y [4, 6]; a 20 m one on (1, 7).
HEIGHTS = np.zeros((10, 10))
HEIGHTS[6, 2] = 30.0
HEIGHTS[1, 7] = 20.0


def drone(did: int, wps: list[tuple[float, float, float]], *, start_s: float = 0.0, speed: float = SPEED,
          presets: list | None = None) -> DroneTrajectory:
    times = [start_s]
    for a, b in zip(wps[:-1], wps[1:], strict=True):
        times.append(times[-1] + math.dist(a, b) / speed)
    return DroneTrajectory(did, (wps[0][0], wps[0][1]), tuple(wps), tuple(times),
                           tuple(presets) if presets is not None else (None,) * len(wps))


def plan(*drones: DroneTrajectory, zones: tuple = (), limits: Limits = LIMITS) -> Plan:
    return Plan("hand", "hand", Origin(52.0, 13.0, 30.0), 2.0, HEIGHTS, limits, SPEED, ((-10.0, -10.0), (30.0, 30.0)),
                zones, tuple(drones))


def out_and_back(did: int, pad: tuple[float, float], via: list[tuple[float, float]], z: float,
                 **kw) -> DroneTrajectory:
    px, py = pad
    return drone(did, [(px, py, 0.0), (px, py, z), *[(x, y, z) for x, y in via], (px, py, z), (px, py, 0.0)], **kw)


def kinds(report) -> set[str]:
    return {v.kind for v in report.violations}


def test_safe_plan_passes() -> None:
    r = verify_plan(plan(out_and_back(0, (-5.0, -5.0), [(25.0, 25.0)], 40.0),
                         out_and_back(1, (25.0, -5.0), [(-5.0, 25.0)], 47.0)))
    assert r.ok, r.violations
    assert r.violations == ()
    assert r.min_separation_m >= 7.0  # their routes cross above (10, 10) at 40 m and 47 m


def test_segment_clipping_a_building_corner_between_safe_waypoints() -> None:
    # a line along (1, 1) passing 3 m south-east of the block's corner (14, 4); both ends are > 7 m away
    p0 = np.array([14.0, 4.0]) + 3.0 * np.array([1.0, -1.0]) / math.sqrt(2)
    a, b = tuple(p0 - 5.0), tuple(p0 + 5.0)
    d = drone(0, [(-5.0, -5.0, 0.0), (-5.0, -5.0, 25.0), (*a, 25.0), (*b, 25.0), (*b, 40.0), (-5.0, -5.0, 40.0),
                  (-5.0, -5.0, 0.0)])
    r = verify_plan(plan(d))
    assert not r.ok
    clip = [v for v in r.violations if v.kind == "clearance"]
    assert [(v.drone_id, v.segment) for v in clip] == [(0, 2)]
    assert clip[0].amount_m == pytest.approx(2.0)
    assert r.min_clearance_m == pytest.approx(3.0)
    # the waypoints themselves are all safe: a waypoint-only check would have passed
    for x, y, z in d.waypoints_m:
        gap = math.hypot(max(12 - x, 0, x - 14), max(4 - y, 0, y - 6))
        assert gap >= 5.0 or z >= 35.0


def test_two_drones_crossing_between_waypoints() -> None:
    east = out_and_back(0, (-8.0, 10.0), [(28.0, 10.0)], 40.0)
    north = out_and_back(1, (10.0, -8.0), [(10.0, 28.0)], 40.0)
    r = verify_plan(plan(east, north))
    seps = [v for v in r.violations if v.kind == "separation"]
    assert seps and kinds(r) == {"separation"}
    assert seps[0].amount_m == pytest.approx(5.0)  # they meet head-on at (10, 10, 40)
    assert "t = 11.60" in seps[0].detail  # 8 s climb to 40 m + 18 m at 5 m/s
    # at every waypoint time they are far apart: only continuous time sees the crossing
    for t in east.times_s:
        pa = np.array([np.interp(t, east.times_s, np.asarray(east.waypoints_m)[:, k]) for k in range(3)])
        pb = np.array([np.interp(t, north.times_s, np.asarray(north.waypoints_m)[:, k]) for k in range(3)])
        assert np.linalg.norm(pa - pb) > 5.0
    # the same routes, one drone starting 40 s later, pass
    late = out_and_back(1, (10.0, -8.0), [(10.0, 28.0)], 40.0, start_s=40.0)
    assert verify_plan(plan(east, late)).ok


def test_drones_wait_on_pads_before_and_after() -> None:
    # drone 1 lands at 21 s; drone 0 later flies 20 m above drone 1's pad; with 25 m separation that is too close
    lim = replace(LIMITS, separation_m=25.0)
    d1 = out_and_back(1, (20.0, -5.0), [(20.0, 0.0)], 20.0)
    d0 = out_and_back(0, (-8.0, -5.0), [(26.0, -5.0)], 20.0, start_s=30.0)
    r = verify_plan(plan(d0, d1, limits=lim))
    assert any(v.kind == "separation" and v.amount_m == pytest.approx(5.0) for v in r.violations)


def test_speed_band_takeoff_deviation_area_path_pad() -> None:
    fast = out_and_back(0, (-5.0, -5.0), [(25.0, -5.0)], 40.0, speed=SPEED * 1.5)
    r = verify_plan(plan(fast))
    assert kinds(r) == {"speed"} and all(v.amount_m == pytest.approx(2.5) for v in r.violations)

    high = out_and_back(0, (-5.0, -5.0), [(25.0, -5.0)], 52.0)
    r = verify_plan(plan(high))
    assert kinds(r) == {"band"} and r.violations[0].amount_m == pytest.approx(2.0)

    diagonal = drone(0, [(-5.0, -5.0, 0.0), (0.0, 0.0, 30.0), (-5.0, -5.0, 30.0), (-5.0, -5.0, 0.0)])
    r = verify_plan(plan(diagonal))
    assert [(v.kind, v.segment) for v in r.violations] == [("band", 0)]

    dev = out_and_back(0, (-5.0, -5.0), [(25.0, -5.0), (25.0, 25.0)], 40.0,
                       presets=[None, None, (25.0, -2.0), (21.0, 25.0), None, None])
    r = verify_plan(plan(dev))
    assert [(v.kind, v.segment, round(v.amount_m, 6)) for v in r.violations] == [("deviation", 3, 1.0)]

    outside = out_and_back(0, (-5.0, -5.0), [(35.0, -5.0)], 40.0)
    r = verify_plan(plan(outside))
    assert kinds(r) == {"area"} and r.violations[0].amount_m == pytest.approx(5.0)

    long = out_and_back(0, (-5.0, -5.0), [(25.0, -5.0)], 40.0)
    r = verify_plan(plan(long, limits=replace(LIMITS, max_path_m=100.0)))
    assert kinds(r) == {"path"} and r.violations[0].amount_m == pytest.approx(60.0 + 80.0 - 100.0)

    off_pad = drone(0, [(-5.0, -5.0, 0.0), (-5.0, -5.0, 30.0), (-4.0, -5.0, 30.0), (-4.0, -5.0, 0.0)])
    off_pad = replace(off_pad, pad_m=(-5.0, -5.0))
    r = verify_plan(plan(off_pad))
    assert [(v.kind, v.segment) for v in r.violations] == [("pad", 3)]


def test_teleport_and_time_travel() -> None:
    d = out_and_back(0, (-5.0, -5.0), [(25.0, -5.0)], 40.0)
    t = list(d.times_s)
    t[3] = t[2]
    r = verify_plan(plan(replace(d, times_s=tuple(t))))
    assert any(v.kind == "speed" and "zero time" in v.detail for v in r.violations)


def test_no_fly_zone_crossed_between_waypoints() -> None:
    zone = ((5.0, 10.0), (9.0, 10.0), (9.0, 20.0), (5.0, 20.0))
    d = out_and_back(0, (-5.0, 15.0), [(25.0, 15.0)], 40.0)
    r = verify_plan(plan(d, zones=(zone,)))
    hits = [v for v in r.violations if v.kind == "no_fly"]
    assert [(v.segment, round(v.amount_m, 6)) for v in hits] == [(1, 4.0), (2, 4.0)]
    along_border = out_and_back(0, (-5.0, 20.0), [(25.0, 20.0)], 40.0)
    border = verify_plan(plan(along_border, zones=(zone,)))
    assert not border.ok and any("touches the border" in v.detail for v in border.violations)
    beside = out_and_back(0, (-5.0, 20.5), [(25.0, 20.5)], 40.0)
    assert verify_plan(plan(beside, zones=(zone,))).ok


def test_flying_exactly_at_clearance_over_a_roof_passes() -> None:
    d = out_and_back(0, (-5.0, 5.0), [(25.0, 5.0)], 35.0)  # over the 30 m roof at exactly 5 m
    r = verify_plan(plan(d))
    assert r.ok and r.min_clearance_m == pytest.approx(5.0)
    lower = out_and_back(0, (-5.0, 5.0), [(25.0, 5.0)], 34.9)
    r = verify_plan(plan(lower))
    assert [(v.kind, v.segment) for v in r.violations] == [("clearance", 1), ("clearance", 2)]  # out and back
    assert r.violations[0].amount_m == pytest.approx(0.1)


def test_segment_box_distance_is_exact_against_dense_sampling() -> None:
    rng = np.random.default_rng(5)
    n = 1500
    a, b = rng.uniform(-6, 6, (n, 3)), rng.uniform(-6, 6, (n, 3))
    b[:150] = a[:150]  # points
    b[150:300, :2] = a[150:300, :2]  # vertical
    b[300:450, 2] = a[300:450, 2]  # horizontal
    lo = rng.uniform(-2, 0, (n, 3))
    hi = lo + rng.uniform(0.1, 3, (n, 3))
    exact = _segment_box_distance(a, b, lo, hi)
    s = np.linspace(0, 1, 4001)
    p = a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]
    gap = np.maximum(np.maximum(lo[:, None, :] - p, p - hi[:, None, :]), 0)
    sampled = np.sqrt((gap ** 2).sum(axis=2)).min(axis=1)
    assert np.all(exact <= sampled + 1e-12)  # never above the true minimum
    assert np.all(sampled - exact <= 12.0 / 4000 + 1e-9)  # and within the sampling resolution of it


def test_the_naive_flight_of_fifty_waypoint_drones_is_refused() -> None:
    # (how long verification takes is measured by `gcs-planner bench`, not asserted here)
    data = tomllib.loads((MISSIONS / "paper-10.toml").read_text())
    data["fleet"]["waypoints"] = 46  # 46 presets + 4 pad points = 50 waypoints per drone
    world = build_world(parse_scenario(data))
    alloc = allocate(world)
    s = world.scenario
    drones = tuple(reference_flight(world, t) for t in alloc.tasks)
    # (a share with fewer flyable spots than that gets fewer presets)
    assert all(len(d.waypoints_m) <= 50 for d in drones) and sum(len(d.waypoints_m) for d in drones) >= 480
    p = Plan(s.name, "reference", s.origin, world.city.cell_m, world.city.heights_m, s.limits, s.fleet.speed_mps,
             s.area_m, s.no_fly_zones, drones)
    r = verify_plan(p)
    assert not r.ok  # the naive flight clips buildings
    assert {v.kind for v in r.violations} >= {"clearance"}


def test_verify_minima_match_dense_sampling_on_random_plans() -> None:
    rng = np.random.default_rng(11)
    ii, jj = np.nonzero(HEIGHTS > 0)
    lo = np.stack([ii * 2.0, jj * 2.0, np.zeros(len(ii))], axis=1)
    hi = np.stack([(ii + 1) * 2.0, (jj + 1) * 2.0, HEIGHTS[ii, jj]], axis=1)
    for _ in range(6):
        drones = []
        for did in range(3):
            pts = [tuple(rng.uniform([-8, -8, 0], [28, 28, 45])) for _ in range(6)]
            drones.append(drone(did, pts, speed=rng.uniform(2.0, 5.0)))
        r = verify_plan(plan(*drones))
        dense_clear, samples = math.inf, []
        t_all = np.linspace(0.0, max(d.times_s[-1] for d in drones), 40001)
        for d in drones:
            w = np.asarray(d.waypoints_m)
            for a, b in zip(w[:-1], w[1:], strict=True):
                p = a + np.linspace(0, 1, 2001)[:, None] * (b - a)
                g = np.maximum(np.maximum(lo[None] - p[:, None], p[:, None] - hi[None]), 0.0)
                dense_clear = min(dense_clear, float(np.sqrt((g ** 2).sum(axis=2)).min()))
            samples.append(np.stack([np.interp(t_all, d.times_s, w[:, k]) for k in range(3)], axis=1))
        dense_sep = min(float(np.linalg.norm(samples[x] - samples[y], axis=1).min())
                        for x in range(3) for y in range(x + 1, 3))
        if math.isfinite(r.min_clearance_m):
            assert r.min_clearance_m <= dense_clear + 1e-9 and dense_clear - r.min_clearance_m < 0.05
        else:
            assert dense_clear >= LIMITS.clearance_m + 2.0 - 1e-9  # nothing within clearance + one cell
        assert r.min_separation_m <= dense_sep + 1e-9 and dense_sep - r.min_separation_m < 0.05
        assert any(v.kind == "clearance" for v in r.violations) == (dense_clear < LIMITS.clearance_m - 0.05) or \
            abs(dense_clear - LIMITS.clearance_m) < 0.05


def test_memoised_single_drone_verdicts_are_the_same_verdicts() -> None:
    """flight.fit verifies variants of one plan with a memo of the single-drone rules: for a safe plan, a variant
    with one drone flown past a block too low and the safe one again, the reports equal the unmemoised ones."""
    good = plan(out_and_back(0, (-5.0, -5.0), [(25.0, 25.0)], 40.0),
                out_and_back(1, (25.0, -5.0), [(-5.0, 25.0)], 47.0))
    hit = replace(good, drones=(out_and_back(0, (-5.0, -5.0), [(13.0, 5.0), (25.0, 25.0)], 25.0), good.drones[1]))
    memo: dict = {}
    for p in (good, hit, good, hit):
        assert verify_plan(p, memo=memo) == verify_plan(p)
    assert verify_plan(good, memo=memo).ok and not verify_plan(hit, memo=memo).ok
    assert "clearance" in kinds(verify_plan(hit, memo=memo))
    assert len(memo) == 3  # drone 1 was checked once, drone 0 once per trajectory
