"""Pacing in flight (flight.pacing through service.flight): a vehicle that flies slower than it is told is asked
for more speed and keeps closer to the fleet's common schedule. Loopback stub fleet (px4 profile, 5x: pacing
acts only on vehicles whose clock runs at most PACE_MAX_CLOCK_RATE times ours), every wait bounded."""

from __future__ import annotations

import math
import statistics
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from _e2e_plans import LIMITS, ORIGIN

from gcs_planner.flight.fit import RELEASE_EARLY_S, modelled_flights
from gcs_planner.flight.pacing import PacedLeg, Pacer, PacingSettings
from gcs_planner.mission.fleet_file import read_fleet
from gcs_planner.planning.trajectories import DroneTrajectory, Metrics, Plan, read_plan
from gcs_planner.planning.verify import verify_plan
from gcs_planner.service.fly import fly
from gcs_planner.service.results import UploadOptions
from gcs_planner.service.upload import prepare_from

FAST = UploadOptions(timeout_s=0.5, retries=3, feasibility_wait_s=1.0, heartbeat_timeout_s=2.0,
                     capability_timeout_s=1.0, no_space_wait_s=2.0)
STRIP_M = 25.0


def _long_loop(k: int, speed_mps: float = 5.0, alt_m: float = 25.0) -> DroneTrajectory:
    px = 10.0 + STRIP_M * k
    # a zig-zag up the strip and another back: legs of ~13 m (the stub takes a new speed from its next leg on)
    up = [(px + (8.0 if i % 2 else 0.0), 10.0 * i, alt_m) for i in range(6)]
    down = [(px + (4.0 if i % 2 else 12.0), 50.0 - 10.0 * i, alt_m) for i in range(6)]
    pts = [(px, 0.0, 0.0), *up, *down, (px, 0.0, alt_m), (px, 0.0, 0.0)]
    times = [0.0]
    for a, b in zip(pts, pts[1:], strict=False):
        times.append(times[-1] + math.dist(a, b) / speed_mps)
    return DroneTrajectory(k, (px, 0.0), tuple(pts), tuple(times), tuple(None for _ in pts))


def _plan(drones: int, alts_m: tuple[float, ...] = ()) -> Plan:
    alts = alts_m or (25.0,) * drones
    plan = Plan(scenario="long strips", method="hand", origin=ORIGIN, cell_m=1.0, heights_m=np.zeros((4, 4)),
                limits=LIMITS, speed_mps=5.0, area_m=((-10.0, -10.0), (STRIP_M * drones + 10.0, 75.0)),
                no_fly_zones=(), drones=tuple(_long_loop(k, alt_m=alts[k]) for k in range(drones)))
    report = verify_plan(plan)
    return plan.with_metrics(Metrics(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, report.ok, report.min_clearance_m,
                                     report.min_separation_m))


@pytest.mark.parametrize("pace", [False, True])
def test_slow_vehicle_is_paced_back_to_the_fleet(tmp_path: Path, pace: bool) -> None:
    stub = {"no_space_s": 0.3, "overrides": {1: {"speed_factor": 0.85}}}
    rep = fly(plan=_plan(3), out_dir=tmp_path, profile="px4", speedup=5.0, options=replace(FAST, pace=pace),
              stub=stub, flight_timeout_s=60.0)
    assert rep.fleet.all_accepted and rep.fleet.all_completed, rep.fleet.note
    fig = rep.fleet.figures
    assert fig is not None
    spread = fig["max_spread_s"]
    changes = {sv["index"]: sv["counters"]["speed_changes"] for sv in rep.stub_report["vehicles"]}
    if not pace:
        assert "pacing" not in fig and changes == {0: 0, 1: 0, 2: 0}
        assert spread > 2.5  # 0.85 x the speed over ~150 m of legs: seconds behind the others
    else:
        slow = fig["pacing"]["1"]
        assert slow["commands"] >= 1 and changes[1] >= 1
        assert max(s for _t, _rel, s in slow["history"]) > 5.0  # asked to fly faster than the cruise
        assert spread < 2.0, spread


def test_pacer_speeds_up_the_late_slows_the_early_and_hands_back_the_cruise() -> None:
    legs = {k: PacedLeg(10.0, 100.0, 5.0) for k in range(3)}
    p = Pacer(legs, PacingSettings(gain_per_s=0.1, integral_per_s2=1e-9, smoothing=1.0, resend_s=2.0, min_factor=0.7,
                                   max_factor=1.4, outlier_s=10.0))
    for vid, late in ((0, 0.0), (1, 3.0), (2, -2.0)):
        p.observe(vid, 20.0, late, now_s=0.0)
    assert p.common_lateness_s(0.0) == 0.0
    assert p.command(1, 20.0, 0.0) == pytest.approx(6.5)  # 3 s late: 1.3 x cruise
    assert p.command(2, 20.0, 0.0) == pytest.approx(4.0)  # 2 s early: 0.8 x
    assert p.command(0, 20.0, 0.0) is None  # on the common schedule, nothing asked yet: nothing to send
    p.observe(2, 21.0, 9.0, now_s=0.5)  # a far-off measurement (another pass of the track): held back ...
    assert p.command(2, 21.0, 0.5) is None  # ... the 0.8 x asked stays
    p.observe(2, 22.0, -2.0, now_s=0.6)
    assert p.command(1, 20.0, 1.0) is None  # unchanged: not again before resend_s
    assert p.command(1, 20.0, 2.5) == pytest.approx(6.5)  # ... then again, in case it was lost
    p.observe(1, 30.0, 9.0, now_s=3.0)
    p.observe(1, 30.5, 9.0, now_s=3.0)  # confirmed by the next one: believed
    assert p.command(1, 30.5, 3.0) == pytest.approx(5.0 * 1.4)  # capped at max_factor
    assert p.command(1, 101.0, 4.0) == pytest.approx(5.0)  # landing: the plan's speed back
    p.observe(0, 5.0, 0.0, now_s=5.0)  # still climbing: not paced, not counted
    assert p.common_lateness_s(5.0) is None  # 0's lateness dropped and 1's and 2's stale by now (3 s)


def test_pacer_integral_makes_up_a_steady_shortfall() -> None:
    """A vehicle that stays 1 s late (always slower than told) is asked for more and more speed, up to the cap."""
    legs = {k: PacedLeg(0.0, 500.0, 5.0) for k in range(3)}
    p = Pacer(legs, PacingSettings(gain_per_s=0.1, integral_per_s2=0.01, smoothing=1.0, resend_s=0.1,
                                   max_factor=1.4, integral_cap=1.0))
    asked = []
    for step in range(200):
        t = float(step)
        for vid, late in ((0, 0.0), (1, 1.0), (2, 0.0)):
            p.observe(vid, t, late, now_s=t)
        asked.append(p.command(1, t, t))
    speeds = [a for a in asked if a is not None]
    assert speeds[0] == pytest.approx(5.5) and all(b >= a for a, b in zip(speeds, speeds[1:], strict=False))
    assert speeds[-1] == pytest.approx(5.0 * 1.4)  # max_factor, the sum held there (no wind-up past it)
    with pytest.raises(Exception, match="integral_per_s2"):
        PacingSettings(integral_per_s2=float("nan"))


def test_pacer_integral_is_capped() -> None:
    legs = {k: PacedLeg(0.0, 500.0, 5.0) for k in range(3)}
    p = Pacer(legs, PacingSettings(gain_per_s=0.1, integral_per_s2=0.01, smoothing=1.0, resend_s=0.1,
                                   integral_cap=0.1, max_factor=1.4))
    for step in range(200):
        for vid, late in ((0, 0.0), (1, 1.0), (2, 0.0)):
            p.observe(vid, float(step), late, now_s=float(step))
        p.command(1, float(step), float(step))
    last = p.summary()[1]["history"][-1]
    assert last[2] == pytest.approx(5.0 * (1 + 0.1 + 0.1))  # 1 s late: P 0.1, the sum held at its cap 0.1


@pytest.mark.parametrize("pace", [False, True])
def test_late_vehicle_is_released_from_its_sync_waypoint_on_time(tmp_path: Path, pace: bool) -> None:
    """Drone 0 climbs 15 m higher, so the others hold ~8 s at their sync waypoints; vehicle 1 lifts off 3 s late.
    On its own it holds its full hold after arriving and leaves 3 s late; paced, the ground station releases the
    whole fleet (DO_SET_MISSION_CURRENT) RELEASE_EARLY_S (5 s) before the schedule's departure (every PX4 drone
    holds >= 8 s), so it leaves with the others."""
    stub = {"no_space_s": 0.3, "overrides": {1: {"late_takeoff_s": 3.0}}}
    rep = fly(plan=_plan(3, (40.0, 25.0, 25.0)), out_dir=tmp_path, profile="px4", speedup=5.0,
              options=replace(FAST, pace=pace), stub=stub, flight_timeout_s=60.0)
    assert rep.fleet.all_accepted and rep.fleet.all_completed, rep.fleet.note
    fig = rep.fleet.figures
    assert fig is not None
    late = {v["vehicle_id"]: v["lateness_s"] for v in fig["vehicles"]}
    flown = prepare_from(read_plan(tmp_path / "trajectories.json"), read_fleet(tmp_path / "fleet.json")).plan
    depart = {d.id: fl.depart_s[0] for d, fl in zip(flown.drones, modelled_flights(flown), strict=True)}
    assert depart[1] - flown.flight.of(1).reach_s[0] >= 3.0  # its hold is longer than its late take-off
    if not pace:
        assert late[1][0] > 2.0  # 3 s late, and it stays so
        return
    early = []
    for vid in (0, 1, 2):
        released = fig["pacing"][str(vid)]["released_at_s"]
        # RELEASE_EARLY_S early, seen by a pace step every 0.25 s of its clock; a loaded machine (the full suite
        # beside two SITL fleets) has released 0.63 s after that: still well before the departure it would hold for
        due = depart[vid] - RELEASE_EARLY_S
        assert released is not None and due <= released < due + 1.0, (vid, released)
        early.append(released - depart[vid])
    common = fig["common_lateness_s"]
    # released early, the fleet runs early as a whole, by about as much as it was released early (the bound
    # follows the release measured in this run: on a loaded machine it comes up to 0.6 s after its time) ...
    assert common < -1.0 and abs(common - statistics.median(early)) < 0.6, (common, early)
    assert abs(late[1][0] - common) < 0.8, late[1]  # ... vehicle 1 with it
