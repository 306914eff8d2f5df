"""Encoding: trajectory -> mission items (takeoff, nadir mount, speeds that keep the plan's timing, land)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_planner.errors import EncodingError
from gcs_planner.geo import geodetic_to_enu
from gcs_planner.mission.encode import (
    CLIMB_MPS,
    MIN_SPEED_MPS,
    SYNC_MIN_HOLD_S,
    encode_plan,
    encode_vehicle,
    home_item,
    mission_for_firmware,
    pad_home,
    strip_home,
    sync_shift_s,
)
from gcs_planner.mission.items import Command, Frame, MissionType, items_equal
from gcs_planner.mission.samples import sample_plan
from gcs_planner.planning.trajectories import DroneTrajectory


def local(plan, item):
    x, y, _ = geodetic_to_enu(plan.origin, item.x / 1e7, item.y / 1e7, plan.origin.alt_amsl_m)
    return x, y


INSTANT = 1e9  # accel_mps2 for a vehicle that changes speed instantly: no stop costs, exact timing


def simulate(plan, items, climb_mps=CLIMB_MPS):
    """Fly the items from the common start as a vehicle with instant speed changes would: takeoff at climb_mps,
    the short sync climb free, legs at the commanded speed along the 3-D leg, holds.
    -> [(arrival s, xyz, timing slack s)] per NAV_WAYPOINT, the sync waypoint first."""
    speed = math.nan
    t = slack = 0.0
    pos = None
    out = []
    for it in items:
        if it.command == Command.DO_CHANGE_SPEED:
            speed = it.param2
        elif it.command == Command.NAV_TAKEOFF:
            pos = (*local(plan, it), it.z)
            t += it.z / climb_mps
        elif it.command == Command.NAV_WAYPOINT:
            new = (*local(plan, it), it.z)
            if math.isfinite(speed):
                t += math.dist(pos, new) / speed
                slack += 0.03 / speed  # 1e-7 deg coordinates move each end by up to ~1.5 cm
            out.append((t, new, slack))
            t += it.param1
            pos = new
    return out


def test_sample_mission_structure():
    plan = sample_plan(2)
    drone = plan.drones[0]
    vm = encode_vehicle(plan, drone)
    cmds = [it.command for it in vm.mission]
    assert cmds[0] == Command.NAV_TAKEOFF and cmds[-1] == Command.NAV_LAND
    assert cmds[1] == Command.DO_MOUNT_CONTROL and vm.mission[1].param1 == -90.0
    assert Command.NAV_RETURN_TO_LAUNCH not in cmds
    assert [it.seq for it in vm.mission] == list(range(len(vm.mission)))
    assert all(it.mission_type == MissionType.MISSION for it in vm.mission)
    # takeoff at the pad to 1 m below the first airborne altitude, then the sync waypoint at it; land at the pad
    to, sync, land = vm.mission[0], vm.mission[2], vm.mission[-1]
    assert to.frame == Frame.GLOBAL_RELATIVE_ALT_INT and to.z == 24.0
    assert sync.command == Command.NAV_WAYPOINT and sync.z == 25.0 and sync.param1 >= SYNC_MIN_HOLD_S
    for it in (to, sync, land):
        x, y = local(plan, it)
        assert math.hypot(x - drone.pad_m[0], y - drone.pad_m[1]) < 0.02
    # a DO_CHANGE_SPEED before the first timed leg, ground speed, throttle unchanged
    assert cmds[3] == Command.DO_CHANGE_SPEED
    speeds = [it for it in vm.mission if it.command == Command.DO_CHANGE_SPEED]
    assert all(s.param1 == 1.0 and s.param3 == -1.0 for s in speeds)
    # the 2.5 s wait: a whole-second hold on the waypoint where the drone waits, minus the stop's cost
    holds = [it.param1 for it in vm.mission[3:] if it.command == Command.NAV_WAYPOINT and it.param1 > 0]
    assert holds == [1.0]  # 2.5 s - (4 + 4 m/s) / (2 * 3 m/s2) = 1.17 s -> 1 s
    exact = encode_vehicle(plan, drone, accel_mps2=INSTANT)
    assert [it.param1 for it in exact.mission[3:] if it.command == Command.NAV_WAYPOINT and it.param1 > 0] == [2.0]


def test_low_first_waypoint_syncs_above_it():
    """A first airborne waypoint at altitude_min_m: takeoff to it, sync waypoint 1 m above (band kept)."""
    plan = sample_plan(1)
    d = _drone([(5, 0, 0), (5, 0, 20), (5, 20, 20), (5, 0, 20), (5, 0, 0)], [0, 5, 10, 15, 20])
    vm = encode_vehicle(plan, d)
    assert vm.mission[0].z == 20.0 and vm.mission[2].z == 21.0


def test_fleet_starts_in_step():
    """Drones climbing to different altitudes at the vehicles' rate (not the plan's) all start their timed legs
    at plan time + one common shift: every waypoint is reached at times_s + sync_shift_s."""
    plan = sample_plan(4)
    shift = sync_shift_s(plan, accel_mps2=INSTANT)
    assert shift > SYNC_MIN_HOLD_S  # the plan's climb (4 m/s) is faster than CLIMB_MPS
    for drone in plan.drones:
        vm = encode_vehicle(plan, drone, accel_mps2=INSTANT)
        arrivals = simulate(plan, vm.mission)[1:]  # after the sync waypoint
        assert len(arrivals) == 4
        for t, pos, _ in arrivals:
            match = [tt for w, tt in zip(drone.waypoints_m, drone.times_s, strict=True)
                     if np.allclose(w, pos, atol=0.02)]
            assert match
            # a waited-at waypoint is reached at its first time; positions visited twice match one of their times
            assert min(abs(t - (m + shift)) for m in match) < 0.01


def test_stub_point_mass_keeps_the_fleet_in_step():
    """sitl_stub's point-mass model (climb 2.5 m/s, accel 3 m/s2) flies the encoded missions: at each waypoint
    every drone has the same lag behind plan + shift, so the fleet keeps the plan's relative timing."""
    flight = pytest.importorskip("sitl_stub.flight")
    plan = sample_plan(4)
    shift = sync_shift_s(plan)
    lags: list[list[float]] = []
    assert len({d.waypoints_m[1][2] for d in plan.drones}) == 4
    for drone in plan.drones:
        vm = encode_vehicle(plan, drone)
        steps = []
        for it in vm.mission:
            if it.command in (Command.NAV_TAKEOFF, Command.NAV_WAYPOINT, Command.NAV_LAND):
                kind = {22: "takeoff", 16: "waypoint", 21: "land"}[int(it.command)]
                steps.append(flight.NavStep(it.seq, kind, (*local(plan, it), it.z),
                                            hold_s=it.param1 if kind == "waypoint" else 0.0))
            elif it.command == Command.DO_CHANGE_SPEED:
                steps.append(flight.NavStep(it.seq, "speed", speed_mps=it.param2))
            else:
                steps.append(flight.NavStep(it.seq, "other"))
        f = flight.Flight((drone.pad_m[0], drone.pad_m[1], 0.0))
        f.armed = True
        f.start(steps)
        t, reached = 0.0, {}
        while t < 200 and f.phase not in ("ground", "done"):
            for kind, seq in f.step(0.02):
                if kind == "reached":
                    reached[seq] = t
            t += 0.02
        wps = [(it.seq, (*local(plan, it), it.z)) for it in vm.mission[3:] if it.command == Command.NAV_WAYPOINT]
        k, mine = 0, []
        for seq, pos in wps:  # the plan's waypoint each item stands for, in order
            while math.dist(drone.waypoints_m[k], pos) > 0.03:
                k += 1
            mine.append(reached[seq] - shift - drone.times_s[k])
        lags.append(mine)
    # the same waypoint is reached with the same lag by every drone, although they climb to different heights
    for column in zip(*lags, strict=True):
        assert max(column) - min(column) < 0.3, lags
    assert max(abs(v) for row in lags for v in row) < 2.0, lags


def test_positions_by_pymap3d_round_trip():
    plan = sample_plan(1)
    vm = encode_vehicle(plan, plan.drones[0])
    wps = [it for it in vm.mission if it.command == Command.NAV_WAYPOINT]
    planned = {tuple(w) for w in plan.drones[0].waypoints_m}
    for it in wps:
        x, y = local(plan, it)
        assert min(math.dist((x, y, it.z), p) for p in planned) < 0.012  # 1e-7 deg is ~1.1 cm


def test_firmware_profiles_and_strip_home():
    plan = sample_plan(1)
    d = plan.drones[0]
    vm = encode_vehicle(plan, d)
    home = pad_home(plan, d)
    px4 = mission_for_firmware(vm, "px4", home)
    ap = mission_for_firmware(vm, "ardupilot", home)
    assert px4 == vm.mission and px4[0].command == Command.NAV_TAKEOFF and px4[0].seq == 0
    assert len(ap) == len(px4) + 1
    assert items_equal(ap[0], home_item(home)) and ap[0].frame == Frame.GLOBAL and ap[0].seq == 0
    assert abs(ap[0].z - plan.origin.alt_amsl_m) < 0.01
    assert ap[1].command == Command.NAV_TAKEOFF and ap[1].seq == 1
    assert not any(math.isnan(v) for it in ap for v in (it.param1, it.param2, it.param3, it.param4, it.z))
    assert any(math.isnan(it.param4) for it in px4)  # PX4: NaN yaw = keep the yaw mode
    assert strip_home(px4, "px4") == px4
    back = strip_home(ap, "ardupilot")
    assert [it.seq for it in back] == list(range(len(px4)))
    assert all(a.command == b.command and a.x == b.x and a.z == b.z for a, b in zip(back, px4, strict=True))
    with pytest.raises(EncodingError, match="unknown firmware"):
        mission_for_firmware(vm, "inav", home)


def test_fence_and_rally():
    zone = ((20.0, 20.0), (30.0, 20.0), (30.0, 30.0), (20.0, 30.0), (20.0, 20.0))  # closed ring
    plan = sample_plan(1, no_fly_zones=(zone,))
    vm = encode_vehicle(plan, plan.drones[0], return_point=True)
    inc = [it for it in vm.fence if it.command == Command.FENCE_POLYGON_VERTEX_INCLUSION]
    exc = [it for it in vm.fence if it.command == Command.FENCE_POLYGON_VERTEX_EXCLUSION]
    assert len(inc) == 4 and all(it.param1 == 4 for it in inc)
    assert len(exc) == 4 and all(it.param1 == 4 for it in exc)  # repeated closing vertex dropped
    assert all(it.frame == Frame.GLOBAL and it.mission_type == MissionType.FENCE for it in inc + exc)
    corners = sorted(tuple(round(c, 2) for c in local(plan, it)) for it in inc)
    (x0, y0), (x1, y1) = plan.area_m
    assert corners == sorted([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
    assert [it.command for it in vm.fence][-1] == Command.FENCE_RETURN_POINT
    assert [it.seq for it in vm.fence] == list(range(len(vm.fence)))
    (rally,) = vm.rally
    assert rally.command == Command.NAV_RALLY_POINT and rally.mission_type == MissionType.RALLY
    assert rally.z == plan.limits.altitude_min_m


def _drone(wps, times):
    return DroneTrajectory(id=7, pad_m=(wps[0][0], wps[0][1]), waypoints_m=tuple(wps), times_s=tuple(times),
                           presets_m=tuple(None for _ in wps))


def test_encoding_errors():
    plan = sample_plan(1)
    ground = _drone([(0, 0, 0), (1, 0, 0)], [0, 1])
    with pytest.raises(EncodingError, match="drone 7: no waypoint above the ground"):
        encode_vehicle(plan, ground)
    relanding = _drone([(0, 0, 0), (0, 0, 30), (5, 0, 0), (5, 5, 30), (0, 0, 0)], [0, 1, 2, 3, 4])
    with pytest.raises(EncodingError, match="waypoint 2 is on the ground"):
        encode_vehicle(plan, relanding)
    no_time = _drone([(0, 0, 0), (0, 0, 30), (5, 0, 30), (0, 0, 30), (0, 0, 0)], [0, 1, 1, 2, 3])
    with pytest.raises(EncodingError, match="leg to waypoint 2 is 5.00 m long but has no time"):
        encode_vehicle(plan, no_time)
    off_pad = DroneTrajectory(id=3, pad_m=(9.0, 9.0), waypoints_m=((0, 0, 0), (0, 0, 30), (0, 0, 0)),
                              times_s=(0, 1, 2), presets_m=(None, None, None))
    with pytest.raises(EncodingError, match="not on the pad"):
        encode_vehicle(plan, off_pad)


def test_diagonal_climb_and_descent():
    """First airborne waypoint not above the pad: takeoff straight up to its altitude, then fly to it."""
    plan = sample_plan(1)
    d = _drone([(0, 0, 0), (10, 0, 30), (10, 10, 30), (0, 0, 0)], [0, 10, 15, 30])
    vm = encode_vehicle(plan, d)
    cmds = [it.command for it in vm.mission]
    assert cmds.count(Command.NAV_WAYPOINT) == 3 and cmds[-1] == Command.NAV_LAND  # sync + 2
    assert vm.mission[0].z == 29.0 and vm.mission[2].z == 30.0
    speeds = [it.param2 for it in vm.mission if it.command == Command.DO_CHANGE_SPEED]
    # the first leg also absorbs the sub-second part of the sync hold
    assert speeds[0] == pytest.approx(10 / 10, rel=0.1) and speeds[1] == pytest.approx(10 / 5)


def test_speed_is_along_the_3d_leg():
    """A climbing leg: speed = 3-D leg length / time (the planner's and the verifier's speed)."""
    plan = sample_plan(1)
    d = _drone([(0, 0, 0), (0, 0, 20), (30, 40, 45), (0, 0, 45), (0, 0, 0)], [0, 5, 15, 25, 35])
    vm = encode_vehicle(plan, d)
    speeds = [it.param2 for it in vm.mission if it.command == Command.DO_CHANGE_SPEED]
    assert speeds[0] == pytest.approx(math.dist((0, 0, 21), (30, 40, 45)) / 10, rel=0.1)
    assert speeds[1:] == [pytest.approx(50 / 10)]


def test_encode_plan_all_drones():
    plan = sample_plan(4)
    out = encode_plan(plan)
    assert [vm.vehicle_id for vm in out] == [0, 1, 2, 3]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(20, 50), st.floats(0.2, 8.0),
                          st.booleans()), min_size=1, max_size=8),
       st.floats(20, 50))
def test_timing_property(legs, climb_z):
    """Random flights with waits: every emitted waypoint is reached at its planned time."""
    wps = [(0.0, 0.0, 0.0), (0.0, 0.0, climb_z)]
    times = [0.0, climb_z / 3.0]
    for dx, dy, z, dt, wait in legs:
        last = wps[-1]
        nxt = (last[0] + dx, last[1] + dy, z)
        if math.dist(nxt, last) < 0.1 or math.dist(nxt, last) / dt < 0.5:
            continue  # too slow a leg is flown at MIN_SPEED_MPS and waited out: its own test
        wps.append(nxt)
        times.append(times[-1] + dt)
        if wait:
            wps.append(nxt)
            times.append(times[-1] + dt)
    back = math.hypot(*wps[-1][:2])
    wps += [(0.0, 0.0, wps[-1][2]) if back > 0.1 else wps[-1], (0.0, 0.0, 0.0)]
    times += [times[-1] + max(back, 0.1) / 2.0, times[-1] + max(back, 0.1) / 2.0 + 10.0]  # back at 2 m/s
    if math.dist(wps[-3], wps[-2]) < 1e-9:
        del wps[-2], times[-2]
    d = _drone(wps, times)
    plan = replace(sample_plan(1), drones=(d,))
    vm = encode_vehicle(plan, d, accel_mps2=INSTANT)
    shift = sync_shift_s(plan, accel_mps2=INSTANT)
    for t, pos, slack in simulate(plan, vm.mission)[1:]:
        cands = [tt for w, tt in zip(wps, times, strict=True) if math.dist(w, pos) < 0.03]
        assert cands
        assert min(abs(t - shift - c) for c in cands) < 1e-3 * max(1.0, t) + slack


def test_too_slow_plan_leg_is_refused_by_encoder_and_verifier():
    """1 m in 10 s (0.1 m/s) is slower than a vehicle flies a leg: flown at 0.2 m/s and waited out, the drone
    would be 0.5 m ahead of the verified linear schedule. Both the verifier and the encoder refuse it."""
    from gcs_planner.planning.verify import verify_plan

    plan = sample_plan(1)
    d = _drone([(0, 0, 0), (0, 0, 30), (1, 0, 30), (11, 0, 30), (0, 0, 30), (0, 0, 0)], [0, 8, 18, 20, 25, 35])
    with pytest.raises(EncodingError, match=r"drone 7: leg to waypoint 2 .* slower than the 0.2 m/s a vehicle "
                                            r"flies; flown at that speed it would run 0.50 m ahead"):
        encode_vehicle(plan, d, accel_mps2=INSTANT)
    report = verify_plan(replace(plan, drones=(d,)))
    assert [(v.kind, v.segment, round(v.amount_m, 6)) for v in report.violations] == [("speed", 1, 0.1)]
    assert "slower than the 0.2 m/s a vehicle flies a waypoint leg" in report.violations[0].detail
    # the slow climb above the pad (the vehicle's own rate) and waits shorter than 5 cm are not flagged
    ok = _drone([(0, 0, 0), (0, 0, 30), (0, 0, 30), (0.02, 0, 30), (10, 0, 30), (0, 0, 30), (0, 0, 0)],
                [0, 200, 205, 210, 215, 220, 230])
    assert verify_plan(replace(plan, drones=(ok,))).ok


def test_late_start_is_refused():
    """The encoder starts every climb at the mission start; a trajectory built to start later is refused (the
    trajectories.json reader refuses it too)."""
    plan = sample_plan(1)
    d = _drone([(0, 0, 0), (0, 0, 30), (10, 0, 30), (0, 0, 30), (0, 0, 0)], [5, 13, 17, 21, 29])
    with pytest.raises(EncodingError, match=r"drone 7: times_s\[0\] is 5.0 s; a flight starts at the mission start"):
        encode_vehicle(replace(plan, drones=(d,)), d)


def test_short_leg_after_a_hold_fraction_flies_at_the_minimum_on_schedule():
    """A wait whose sub-second fraction goes to a short next leg can make that leg slower than 0.2 m/s: flown at
    0.2 m/s it runs ahead by at most its length (< FLOOR_AHEAD_TOL_M), and is back on schedule after it."""
    plan = sample_plan(1)
    floor_legs = 0
    for wait_s in np.arange(2.05, 3.0, 0.1):
        d = _drone([(0, 0, 0), (0, 0, 30), (5, 0, 30), (5, 0, 30), (5.06, 0, 30), (10, 0, 30), (0, 0, 30),
                    (0, 0, 0)], [0, 8, 10, 10 + wait_s, 10.05 + wait_s, 12.05 + wait_s, 16.05 + wait_s, 24.05 + wait_s])
        own = replace(plan, drones=(d,))
        vm = encode_vehicle(own, d, accel_mps2=INSTANT)
        speeds = [it.param2 for it in vm.mission if it.command == Command.DO_CHANGE_SPEED]
        floor_legs += any(sp == pytest.approx(MIN_SPEED_MPS) for sp in speeds)
        shift = sync_shift_s(own, accel_mps2=INSTANT)
        arrivals = simulate(own, vm.mission)
        t_next = [t for t, pos, _ in arrivals if math.dist(pos, (10, 0, 30)) < 0.03][0]
        assert t_next - shift == pytest.approx(12.05 + wait_s, abs=0.05)  # on schedule at the next waypoint
    assert floor_legs > 0
