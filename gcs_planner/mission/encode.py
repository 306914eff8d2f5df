"""One drone's trajectory -> MAVLink mission, fence and rally items (pure: no I/O).

Mission, in order (profile-neutral, seq from 0, no home item):

* ``NAV_TAKEOFF`` at the pad, to SYNC_DZ_M (1 m) below the top of the climb: the altitude of the first airborne
  waypoint (waypoints straight above the pad at the start, a vertical climb, are covered by the takeoff: the top
  is the highest of them). When that would be below altitude_min_m, the takeoff goes to the top and the sync
  waypoint 1 m above it.
* ``DO_MOUNT_CONTROL`` pitch -90 deg (thermal camera at nadir), mount mode MAVLINK_TARGETING. Chosen over
  ``DO_GIMBAL_MANAGER_PITCHYAW`` because both ArduPilot (AP_Mission) and PX4 (navigator) accept it in a mission on
  every release still flown; the gimbal-manager command needs ArduPilot >= 4.3 / PX4 >= 1.13.
* a sync ``NAV_WAYPOINT`` above the pad at the top, with a hold (param1, whole seconds): a vehicle climbs at its
  own rate (ArduPilot WPNAV_SPEED_UP 2.5 m/s, PX4 3 m/s), not at the plan's, so each drone would start its timed
  legs late by a different amount and the fleet would fall out of step (measured on sitl_stub: 1.7 m between two
  drones of a plan verified at 5 m). The whole fleet's schedule is shifted by one common sync_shift_s (the climb
  at CLIMB_MPS of the slowest-climbing drone minus its planned climb time) and each drone holds at its sync
  waypoint until its own first timed leg, so all drones start their legs in step.
* per leg, ``DO_CHANGE_SPEED`` (ground speed, m/s = 3-D leg length / leg time, throttle -1) before each
  ``NAV_WAYPOINT`` whose speed differs from the one already commanded, so waypoint t is reached at ``times_s[t]``.
  The 3-D length is what the planner's speed limit and the verifier bound, and how sitl_stub flies a leg. A real
  ArduPilot / PX4 applies it to the horizontal component (the climb runs at up to WPNAV_SPEED_UP/DN or
  MPC_Z_V_AUTO_*), so on a steep leg a real vehicle runs early by the factor 3-D / horizontal length.
  A leg shorter than ``MIN_LEG_M`` is a wait: it becomes hold time (param1) on the waypoint before it. ArduPilot
  stores the hold as whole seconds, so holds are whole seconds and the fraction is added to the next leg's time.
  A hold makes the vehicle stop, which costs v_in / 2a braking and v_out / 2a accelerating (a = ACCEL_MPS2): that
  is taken off the hold; a wait shorter than that is flown as a slower next leg, without stopping. A leg slower
  than MIN_SPEED_MPS (ArduPilot's floor) is flown at that speed and the rest of its time waited at its end, but
  only when that keeps the vehicle within FLOOR_AHEAD_TOL_M (0.2 m) of the plan's linear schedule (a short leg
  given a sub-second hold fraction); a slower leg of the plan itself raises EncodingError (verify flags it too).
* ``NAV_WAYPOINT`` lat/lon = degrees * 1e7 (pymap3d via gcs_planner.geo), alt relative to home = local z.
* ``NAV_LAND`` on the pad (the last item). Waypoints straight above the pad at the end (a vertical descent) are
  covered by the landing. Not RTL: RTL ignores the plan's altitudes and sends every drone home at once.

param4 (yaw) of TAKEOFF / WAYPOINT / LAND is NaN ("keep the vehicle's yaw mode"): PX4's convention. The
``ardupilot`` profile (mission_for_firmware) sends 0 instead, so no NaN ever reaches ArduPilot (it ignores the
yaw of these commands on a copter anyway).

Fence: the operating area as an inclusion polygon (4 vertices, param1 = 4 on each, frame GLOBAL as QGC sends it),
each no-fly zone as an exclusion polygon; optionally a FENCE_RETURN_POINT over the pad at altitude_min_m (off by
default: QGC .plan files and MAVSDK's importer have no place for it). Rally: one NAV_RALLY_POINT over the pad at
altitude_min_m.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from gcs_planner.errors import EncodingError
from gcs_planner.flight.path import shape_of, takeoff_geometry
from gcs_planner.geo import Origin, enu_to_geodetic
from gcs_planner.mission.items import Command, Firmware, Frame, MissionItem, MissionType, deg_to_e7
from gcs_planner.planning.trajectories import DroneFlight, DroneTrajectory, Plan

# The verifier's numbers, so the two agree: legs shorter than MIN_LEG_M (PX4 refuses closer waypoints) are
# encoded as holds; MIN_SPEED_MPS is ArduPilot's floor for a waypoint speed (WPNAV_WP_SPEED_MIN, 20 cm/s).
from gcs_planner.planning.verify import MIN_LEG_M, MIN_SPEED_MPS
from gcs_planner.world.scenario import altitude_problem

CLIMB_MPS = 2.5  # assumed takeoff climb rate: ArduPilot WPNAV_SPEED_UP default, sitl_stub (PX4 default: 3.0)
ACCEL_MPS2 = 3.0  # assumed horizontal acceleration: PX4 MPC_ACC_HOR, sitl_stub (ArduPilot WPNAV_ACCEL: 2.5)
FLOOR_AHEAD_TOL_M = 0.2  # a leg flown at the floor may run this far ahead of the plan (a sub-second hold
# fraction added to a short leg); a plan's own slow leg would run farther: verify refuses it, the encoder too
FENCE_CEILING_MARGIN_M = 1.0  # the fence ceiling is this far above altitude_max_m (a vehicle overshoots a little)
SYNC_MIN_HOLD_S = 1.0  # every drone holds at least this long at its sync waypoint (so every drone stops there)
MOUNT_MODE_MAVLINK_TARGETING = 2
NADIR_PITCH_DEG = -90.0
SPEED_TYPE_GROUND = 1.0
NAV_YAW_COMMANDS = frozenset({Command.NAV_WAYPOINT, Command.NAV_TAKEOFF, Command.NAV_LAND})

Home = tuple[float, float, float]  # (lat_deg, lon_deg, alt_amsl_m)


@dataclass(frozen=True)
class VehicleMissions:
    """What one vehicle gets: mission (profile-neutral, seq 0.., takeoff first), fence and rally items."""

    vehicle_id: int
    mission: tuple[MissionItem, ...]
    fence: tuple[MissionItem, ...]
    rally: tuple[MissionItem, ...]
    ceiling_m: float | None = None  # the fence's altitude ceiling above home (the band's top + a margin)


def pad_home(plan: Plan, drone: DroneTrajectory) -> Home:
    """The vehicle's home: its pad on the ground, (lat_deg, lon_deg, alt_amsl_m)."""
    return enu_to_geodetic(plan.origin, drone.pad_m[0], drone.pad_m[1], 0.0)


def _latlon_e7(origin: Origin, x_m: float, y_m: float, z_m: float = 0.0) -> tuple[int, int]:
    lat, lon, _ = enu_to_geodetic(origin, x_m, y_m, z_m)
    return deg_to_e7(lat), deg_to_e7(lon)


def _nav(command: int, origin: Origin, x_m: float, y_m: float, z_m: float, *, param1: float = 0.0) -> MissionItem:
    lat, lon = _latlon_e7(origin, x_m, y_m, z_m)
    return MissionItem(seq=0, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=command, param1=param1,
                       param4=math.nan, x=lat, y=lon, z=float(z_m))


def _speed_item(speed_mps: float) -> MissionItem:
    return MissionItem(seq=0, frame=Frame.MISSION, command=Command.DO_CHANGE_SPEED, param1=SPEED_TYPE_GROUND,
                       param2=float(speed_mps), param3=-1.0, param4=0.0)


def _mount_item() -> MissionItem:
    return MissionItem(seq=0, frame=Frame.MISSION, command=Command.DO_MOUNT_CONTROL, param1=NADIR_PITCH_DEG,
                       z=float(MOUNT_MODE_MAVLINK_TARGETING))


def _number(items: Sequence[MissionItem], mission_type: int = MissionType.MISSION) -> tuple[MissionItem, ...]:
    return tuple(replace(it, seq=k, mission_type=mission_type) for k, it in enumerate(items))


def _dist(a: Sequence[float], b: Sequence[float]) -> float:
    return math.dist(a[:3], b[:3])


def _floor_ahead_m(length_m: float, leave_s: float, plan_leave_s: float, arrive_s: float) -> float:
    """How far (m, along the leg) a vehicle that leaves at leave_s at MIN_SPEED_MPS and waits at the end gets
    from the plan's linear motion, which leaves at plan_leave_s and arrives at arrive_s. Both are piecewise linear
    in time, so the largest gap is at one of their break points."""
    fly_end_s = leave_s + length_m / MIN_SPEED_MPS
    span_s = max(arrive_s - plan_leave_s, 1e-9)

    def gap(t: float) -> float:
        flown = min(max((t - leave_s) * MIN_SPEED_MPS, 0.0), length_m)
        planned = length_m * min(max((t - plan_leave_s) / span_s, 0.0), 1.0)
        return abs(flown - planned)

    return max(gap(t) for t in (leave_s, plan_leave_s, fly_end_s, arrive_s))


def _check_rates(climb_mps: float, accel_mps2: float) -> None:
    if not (math.isfinite(climb_mps) and climb_mps > 0):
        raise EncodingError(f"climb_mps must be > 0, got {climb_mps}")
    if not (math.isfinite(accel_mps2) and accel_mps2 > 0):
        raise EncodingError(f"accel_mps2 must be > 0, got {accel_mps2}")


def sync_shift_s(plan: Plan, climb_mps: float = CLIMB_MPS, accel_mps2: float = ACCEL_MPS2) -> float:
    """How much later than planned the whole fleet's timed schedule starts (s), so that every drone, climbing at
    climb_mps, holds at least SYNC_MIN_HOLD_S at the top of its climb before its first timed leg (plus the time
    it loses accelerating into that leg). The same for every drone, so the fleet stays in step."""
    _check_rates(climb_mps, accel_mps2)
    needed = max([0.0, *(_needed_shift_s(plan, d, climb_mps) for d in plan.drones)])
    return needed + SYNC_MIN_HOLD_S + plan.speed_mps / (2.0 * accel_mps2)


def _needed_shift_s(plan: Plan, drone: DroneTrajectory, climb_mps: float) -> float:
    sh = shape_of(drone)
    to_z, _ = takeoff_geometry(plan, sh.top_z)
    return to_z / climb_mps - sh.times[sh.start_index]


def encode_mission(plan: Plan, drone: DroneTrajectory, *, climb_mps: float = CLIMB_MPS,
                   accel_mps2: float = ACCEL_MPS2, shift_s: float | None = None) -> tuple[MissionItem, ...]:
    """The mission items of one drone (profile-neutral). `shift_s` (default sync_shift_s(plan, ...)) delays the
    timed schedule of the whole fleet. Raises EncodingError when the flight cannot be flown as a mission:
    never airborne, lands in the middle, not on its pad, non-finite values, or a leg with no time."""
    _check_rates(climb_mps, accel_mps2)
    if altitude_problem(plan.origin.alt_amsl_m):
        raise EncodingError(f"origin.alt_amsl_m {altitude_problem(plan.origin.alt_amsl_m)}")
    sh = shape_of(drone)
    wps, times, pad, where = sh.wps, sh.times, sh.pad, f"drone {drone.id}"
    if shift_s is None:
        shift = sync_shift_s(plan, climb_mps, accel_mps2)
        if all(d.id != drone.id for d in plan.drones):  # a drone encoded against a plan it is not part of
            shift = max(shift, _needed_shift_s(plan, drone, climb_mps) + SYNC_MIN_HOLD_S
                        + plan.speed_mps / (2.0 * accel_mps2))
    else:
        shift = float(shift_s)
    to_z, sync_z = takeoff_geometry(plan, sh.top_z)
    items: list[MissionItem] = [_nav(Command.NAV_TAKEOFF, plan.origin, pad[0], pad[1], to_z), _mount_item()]
    # P: where the drone is; at_s: the plan time at which it gets there. It reaches the sync waypoint after its
    # climb (to_z / climb_mps after the start, i.e. plan time that - shift) and holds there until its schedule.
    # (The constant part of the takeoff, the same for every drone, is left out: it keeps the fleet in step.)
    position: tuple[float, ...] = (pad[0], pad[1], sync_z)
    start_index = sh.start_index
    at_s = min(to_z / climb_mps - shift, times[start_index])
    pending: MissionItem | None = _nav(Command.NAV_WAYPOINT, plan.origin, pad[0], pad[1], sync_z)
    pending_t = start_index  # the trajectory index of the pending waypoint
    sweep = [t for t in range(start_index + 1, sh.descent_start + 1) if drone.presets_m[t] is not None]
    camera = {"on": False, "off": not sweep}
    hold_s = times[start_index] - at_s
    arrive_mps = 0.0  # speed on arrival at P (the stop at the sync waypoint is the same for every drone)
    commanded = math.nan

    def flush(next_len_m: float, next_at_s: float) -> float:
        """Emit the waypoint at P; return the time (s) spent there beyond flying through it at speed. A hold
        makes the vehicle stop: it loses v_in / 2a braking and v_out / 2a accelerating, taken off the hold
        (whole seconds); a wait too short for that is flown as a slower next leg instead of a stop."""
        nonlocal pending
        if pending is None:
            return 0.0
        spent = 0.0
        whole = 0.0
        if hold_s > 0:
            v_out = next_len_m / max(next_at_s - (at_s + hold_s), 1e-3)
            stop_cost = (arrive_mps + min(v_out, plan.speed_mps)) / (2.0 * accel_mps2)
            whole = float(math.floor(hold_s - stop_cost + 1e-6))
            if whole >= 1.0:
                spent = whole + stop_cost
            else:
                whole = 0.0
        items.append(replace(pending, param1=whole))
        capture_after(pending_t)
        pending = None
        return spent

    def capture_after(t: int) -> None:
        """The camera records the sweep: on once its first waypoint is left, off once its last one is."""
        if not camera["on"] and sweep and t >= sweep[0]:
            items.append(_capture_item(Command.VIDEO_START_CAPTURE))
            camera["on"] = True
        if camera["on"] and not camera["off"] and t >= sweep[-1]:
            items.append(_capture_item(Command.VIDEO_STOP_CAPTURE))
            camera["off"] = True

    for t in range(start_index + 1, sh.descent_start + 1):
        target = wps[t]
        length = _dist(position, target)
        if length < MIN_LEG_M:  # a wait at P
            hold_s += times[t] - times[t - 1]
            continue
        spent = flush(length, times[t])
        dt = times[t] - at_s - spent
        if dt <= 1e-9:
            raise EncodingError(f"{where}: leg to waypoint {t} is {length:.2f} m long but has no time "
                                f"(reached at {times[t]} s, leaves the previous point at {at_s + spent} s); "
                                "the plan's timing is broken")
        speed = length / dt  # 3-D, as the planner and the verifier bound it (and as sitl_stub flies it)
        early_s = 0.0
        if speed < MIN_SPEED_MPS:  # slower than a vehicle flies: fly at the minimum, then wait at the target
            ahead_m = _floor_ahead_m(length, at_s + spent, times[t - 1], times[t])
            if ahead_m > FLOOR_AHEAD_TOL_M:
                raise EncodingError(f"{where}: leg to waypoint {t} ({length:.2f} m in {dt:.2f} s) is slower than "
                                    f"the {MIN_SPEED_MPS} m/s a vehicle flies; flown at that speed it would run "
                                    f"{ahead_m:.2f} m ahead of the verified schedule (verify flags such legs)")
            speed = MIN_SPEED_MPS
            early_s = dt - length / speed
        if not (math.isfinite(commanded) and abs(speed - commanded) <= 1e-4 * max(1.0, commanded)):
            items.append(_speed_item(speed))
            commanded = speed
        pending = _nav(Command.NAV_WAYPOINT, plan.origin, target[0], target[1], target[2])
        pending_t = t
        position, at_s, hold_s, arrive_mps = target, times[t] - early_s, early_s, speed
    if pending is not None:  # the last waypoint before the landing: hold what the plan waits there, no stop model
        items.append(replace(pending, param1=float(math.floor(hold_s + 1e-6))))
    capture_after(sh.descent_start)  # a sweep that ends on the last waypoint: off before the landing
    items.append(_nav(Command.NAV_LAND, plan.origin, pad[0], pad[1], 0.0))
    return _number(items)


def _rect(area: tuple[tuple[float, float], tuple[float, float]]) -> list[tuple[float, float]]:
    (x0, y0), (x1, y1) = area
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def _polygon_items(origin: Origin, vertices: Sequence[Sequence[float]], command: int) -> list[MissionItem]:
    pts = [(float(p[0]), float(p[1])) for p in vertices]
    if len(pts) > 3 and math.dist(pts[0], pts[-1]) < 1e-9:
        pts = pts[:-1]  # closed ring written with the first vertex repeated
    if len(pts) < 3:
        raise EncodingError(f"fence polygon {pts} has fewer than 3 vertices")
    out = []
    for x_m, y_m in pts:
        lat, lon = _latlon_e7(origin, x_m, y_m)
        out.append(MissionItem(seq=0, frame=Frame.GLOBAL, command=command, param1=float(len(pts)), x=lat, y=lon,
                               autocontinue=0, mission_type=MissionType.FENCE))
    return out


def polygon_fence(origin: Origin, inclusion: Sequence[Sequence[float]],
                  exclusions: Sequence[Sequence[Sequence[float]]] = ()) -> tuple[MissionItem, ...]:
    """Fence items (numbered) of one inclusion polygon and any exclusion polygons, vertices (x, y) m from origin."""
    items = _polygon_items(origin, inclusion, Command.FENCE_POLYGON_VERTEX_INCLUSION)
    for zone in exclusions:
        items += _polygon_items(origin, zone, Command.FENCE_POLYGON_VERTEX_EXCLUSION)
    return _number(items, MissionType.FENCE)


def rally_points(origin: Origin, points: Sequence[Sequence[float]], alt_m: float) -> tuple[MissionItem, ...]:
    """Rally items (numbered) at (x, y) m from origin, alt_m above home."""
    items = []
    for x_m, y_m in points:
        lat, lon = _latlon_e7(origin, float(x_m), float(y_m), alt_m)
        items.append(MissionItem(seq=0, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=Command.NAV_RALLY_POINT, x=lat,
                                 y=lon, z=float(alt_m), autocontinue=0, mission_type=MissionType.RALLY))
    return _number(items, MissionType.RALLY)


def encode_fence(plan: Plan, drone: DroneTrajectory, *, return_point: bool = False) -> tuple[MissionItem, ...]:
    """Inclusion polygon = operating area, exclusion polygons = no-fly zones, optional return point over the pad."""
    items = list(polygon_fence(plan.origin, _rect(plan.area_m), plan.no_fly_zones))
    if return_point:
        lat, lon = _latlon_e7(plan.origin, drone.pad_m[0], drone.pad_m[1])
        items.append(MissionItem(seq=0, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=Command.FENCE_RETURN_POINT,
                                 x=lat, y=lon, z=float(plan.limits.altitude_min_m), autocontinue=0,
                                 mission_type=MissionType.FENCE))
    return _number(items, MissionType.FENCE)


def encode_rally(plan: Plan, drone: DroneTrajectory) -> tuple[MissionItem, ...]:
    """One rally point over the pad at altitude_min_m (a safe place to go that is not everyone's home)."""
    return rally_points(plan.origin, [drone.pad_m[:2]], float(plan.limits.altitude_min_m))


def _capture_item(command: int) -> MissionItem:
    return MissionItem(seq=0, frame=Frame.MISSION, command=command)  # param1 0: every stream of the camera


def encode_flight_mission(plan: Plan, drone: DroneTrajectory, flight: DroneFlight) -> tuple[MissionItem, ...]:
    """The mission of a drone's fitted flight (gcs_planner.flight.fit), profile-neutral: NAV_TAKEOFF at the pad,
    DO_MOUNT_CONTROL (nadir), DO_CHANGE_SPEED (one cruise speed), the commanded NAV_WAYPOINTs with their holds
    (VIDEO_START_CAPTURE once the sweep's first waypoint is reached, VIDEO_STOP_CAPTURE once its last one is:
    a DO item runs when the waypoint before it completes), NAV_LAND on the pad. Raises EncodingError for a flight
    that does not belong to this drone."""
    if flight.id != drone.id:
        raise EncodingError(f"the flight of drone {flight.id} cannot be encoded for drone {drone.id}")
    if altitude_problem(plan.origin.alt_amsl_m):
        raise EncodingError(f"origin.alt_amsl_m {altitude_problem(plan.origin.alt_amsl_m)}")
    pad = drone.pad_m
    items = [_nav(Command.NAV_TAKEOFF, plan.origin, pad[0], pad[1], flight.takeoff_alt_m), _mount_item(),
             _speed_item(flight.cruise_mps)]
    for k, (w, hold) in enumerate(zip(flight.waypoints_m, flight.holds_s, strict=True)):
        if not (math.isfinite(hold) and hold >= 0 and float(hold).is_integer()):
            raise EncodingError(f"drone {drone.id}: hold {hold!r} s at waypoint {k} is not a whole number of "
                                "seconds (ArduPilot stores holds as whole seconds)")
        items.append(_nav(Command.NAV_WAYPOINT, plan.origin, w[0], w[1], w[2], param1=float(hold)))
        if flight.capture is not None and k == flight.capture[0]:
            items.append(_capture_item(Command.VIDEO_START_CAPTURE))
        if flight.capture is not None and k == flight.capture[1]:
            items.append(_capture_item(Command.VIDEO_STOP_CAPTURE))
    items.append(_nav(Command.NAV_LAND, plan.origin, pad[0], pad[1], 0.0))
    return _number(items)


def encode_vehicle(plan: Plan, drone: DroneTrajectory, *, return_point: bool = False, firmware: str | None = None,
                   climb_mps: float = CLIMB_MPS, accel_mps2: float = ACCEL_MPS2) -> VehicleMissions:
    """Mission, fence and rally of one drone: from its fitted flight when the plan has one for `firmware` (None:
    whichever it has), else from the trajectory itself; raises EncodingError when it cannot be flown."""
    fitted = plan.flight is not None and (firmware is None or plan.flight.firmware == firmware)
    flight = plan.flight.of(drone.id) if fitted and plan.flight is not None else None
    mission = (encode_flight_mission(plan, drone, flight) if flight is not None
               else encode_mission(plan, drone, climb_mps=climb_mps, accel_mps2=accel_mps2))
    return VehicleMissions(vehicle_id=drone.id, mission=mission,
                           fence=encode_fence(plan, drone, return_point=return_point),
                           rally=encode_rally(plan, drone),
                           ceiling_m=plan.limits.altitude_max_m + FENCE_CEILING_MARGIN_M)


def encode_plan(plan: Plan, *, climb_mps: float = CLIMB_MPS) -> tuple[VehicleMissions, ...]:
    """Every drone of the plan, in plan order; raises EncodingError naming the first drone that fails."""
    return tuple(encode_vehicle(plan, d, climb_mps=climb_mps) for d in plan.drones)


def home_item(home: Home) -> MissionItem:
    """ArduPilot's seq 0: NAV_WAYPOINT at home, frame GLOBAL, altitude AMSL."""
    lat, lon, alt = home
    if not math.isfinite(alt) or altitude_problem(alt):
        raise EncodingError(f"home altitude {alt!r} m AMSL cannot be sent (finite, within the altitude range)")
    return MissionItem(seq=0, frame=Frame.GLOBAL, command=Command.NAV_WAYPOINT, x=deg_to_e7(lat), y=deg_to_e7(lon),
                       z=float(alt))


def _check_firmware(firmware: str) -> None:
    if firmware not in Firmware.ALL:
        raise EncodingError(f"unknown firmware profile {firmware!r} (known: {', '.join(Firmware.ALL)})")


def mission_for_firmware(missions: VehicleMissions, firmware: str, home: Home) -> tuple[MissionItem, ...]:
    """The mission items actually sent. ardupilot: home item at seq 0, real items from seq 1, NaN yaw -> 0;
    px4: the profile-neutral items as they are."""
    _check_firmware(firmware)
    if firmware == Firmware.PX4:
        return _number(missions.mission)
    body = [replace(it, param4=0.0) if math.isnan(it.param4) else it for it in missions.mission]
    return _number([home_item(home), *body])


def strip_home(items: Sequence[MissionItem], firmware: str) -> tuple[MissionItem, ...]:
    """Inverse of mission_for_firmware's home handling: drop ArduPilot's seq-0 home item and renumber from 0."""
    _check_firmware(firmware)
    rest = list(items[1:]) if firmware == Firmware.ARDUPILOT and items else list(items)
    return _number(rest)


def fence_and_rally_for_firmware(missions: VehicleMissions, firmware: str) -> tuple[tuple[MissionItem, ...],
                                                                                   tuple[MissionItem, ...]]:
    """Fence and rally items actually sent: the same for both profiles (no home item in either)."""
    _check_firmware(firmware)
    return missions.fence, missions.rally
