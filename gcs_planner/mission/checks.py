"""Pre-upload checks: refuse a mission before anything is sent, with one message per offending item.

Checked for each vehicle (limits from fleet.json): takeoff first, on the vehicle's home (within TAKEOFF_TOL_M:
a copter climbs where it stands, so the first leg really starts at home and is checked from there); NAV_LAND
last; finite values (NaN param4 only where it is
allowed: WAYPOINT / TAKEOFF / LAND, and never for ArduPilot); lat/lon in range; positional items in a global
frame; NAV_WAYPOINT and takeoff altitudes inside [altitude_min_m, altitude_max_m]; every position and every leg
inside the inclusion fence (the area) and outside the no-fly zones (shapely, local metres via geodetic_to_enu);
total path (takeoff climb + legs + landing) <= max_path_m; consecutive positional items >= 0.05 m apart;
DO_CHANGE_SPEED speeds in (0, speed_mps]; item counts within max_items; fence polygons well formed (param1 = vertex
count on every vertex) and holding the area and every no-fly zone of fleet.json; rally points inside the fence
and the altitude band; an inclusion fence present (unless the upload is mission-only); for a plan directory,
each .waypoints file holding the same mission as its .plan.

`seq` in a message is the seq the vehicle sees (ArduPilot: home is seq 0, the takeoff seq 1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shapely.geometry import LineString, Point, Polygon

from gcs_planner.errors import CheckError, FileFormatError
from gcs_planner.geo import geodetic_to_enu
from gcs_planner.mission.encode import MIN_LEG_M, NAV_YAW_COMMANDS, VehicleMissions, mission_for_firmware
from gcs_planner.mission.fleet_file import FLEET_FILE, FleetFile, read_fleet
from gcs_planner.mission.items import Command, Firmware, Frame, MissionItem, MissionType, items_equal
from gcs_planner.mission.qgc_plan import read_qgc_plan_full
from gcs_planner.mission.wpl import read_wpl
from gcs_planner.world.scenario import polygon_problem

FENCE_TOL_M = 0.05  # coordinates are 1e-7 deg (~1.1 cm): allow a little on the fence line
ALT_TOL_M = 1e-3
SPEED_TOL = 1e-4
MAX_HOLD_S = 65535
TAKEOFF_TOL_M = 0.5  # NAV_TAKEOFF lat/lon this close (horizontally) to the vehicle's home
RELATIVE_FRAMES = frozenset({Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL_RELATIVE_ALT_INT})
AMSL_FRAMES = frozenset({Frame.GLOBAL, Frame.GLOBAL_INT})
NAV_POINTS = frozenset({Command.NAV_TAKEOFF, Command.NAV_WAYPOINT, Command.NAV_LAND})
_TYPE_WORD = {MissionType.MISSION: "", MissionType.FENCE: "fence ", MissionType.RALLY: "rally "}


def command_name(command: int) -> str:
    try:
        return Command(command).name
    except ValueError:
        return f"command {command}"


@dataclass(frozen=True)
class CheckProblem:
    """One thing wrong with one item (seq None: the mission as a whole)."""

    vehicle_id: int
    seq: int | None
    command: str
    message: str
    mission_type: int = MissionType.MISSION

    @property
    def text(self) -> str:
        where = f"vehicle {self.vehicle_id}"
        if self.seq is not None:
            where += f" {_TYPE_WORD.get(self.mission_type, '')}seq {self.seq}"
        if self.command:
            where += f" {self.command}"
        return f"{where}: {self.message}"

    def __str__(self) -> str:
        return self.text

    def to_json(self) -> dict[str, Any]:
        return {"vehicle_id": self.vehicle_id, "seq": self.seq, "command": self.command,
                "mission_type": int(self.mission_type), "message": self.message, "text": self.text}


@dataclass(frozen=True)
class VehicleCheck:
    vehicle_id: int
    firmware: str
    mission_items: int
    fence_items: int
    rally_items: int
    path_m: float
    problems: tuple[CheckProblem, ...]

    @property
    def ok(self) -> bool:
        return not self.problems


@dataclass(frozen=True)
class CheckReport:
    """The result of checking a plan directory (or one .plan)."""

    path: str
    vehicles: tuple[VehicleCheck, ...]

    @property
    def problems(self) -> tuple[CheckProblem, ...]:
        return tuple(p for v in self.vehicles for p in v.problems)

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_json(self) -> dict[str, Any]:
        return {"path": self.path, "ok": self.ok,
                "vehicles": [{"vehicle_id": v.vehicle_id, "firmware": v.firmware, "ok": v.ok,
                              "mission_items": v.mission_items, "fence_items": v.fence_items,
                              "rally_items": v.rally_items, "path_m": round(v.path_m, 3),
                              "problems": [p.to_json() for p in v.problems]} for v in self.vehicles],
                "problems": [p.to_json() for p in self.problems]}


class _Geometry:
    """The fleet's fence in local metres."""

    def __init__(self, fleet: FleetFile) -> None:
        (x0, y0), (x1, y1) = fleet.area_m
        self.inclusion = Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
        self.inclusion_tol = self.inclusion.buffer(FENCE_TOL_M)
        self.zones = [Polygon(z) for z in fleet.no_fly_zones]
        # no-fly zones are closed and grown by the coordinate tolerance: on the border counts as inside (PX4 does)
        self.zones_tol = [z.buffer(FENCE_TOL_M) for z in self.zones]
        self.origin = fleet.origin

    def local(self, item: MissionItem) -> tuple[float, float]:
        x, y, _ = geodetic_to_enu(self.origin, item.x / 1e7, item.y / 1e7, self.origin.alt_amsl_m)
        return x, y

    def point_problems(self, xy: tuple[float, float]) -> list[str]:
        out = []
        pt = Point(xy)
        if not self.inclusion_tol.covers(pt):
            out.append(f"position ({xy[0]:.1f}, {xy[1]:.1f}) m is outside the inclusion fence by "
                       f"{self.inclusion.exterior.distance(pt):.1f} m")
        for k, (zone, grown) in enumerate(zip(self.zones, self.zones_tol, strict=True)):
            if grown.intersects(pt):
                where = (f"inside no-fly zone {k} by {zone.exterior.distance(pt):.2f} m" if zone.contains(pt)
                         else f"on the border of no-fly zone {k} (within {FENCE_TOL_M} m)")
                out.append(f"position ({xy[0]:.1f}, {xy[1]:.1f}) m is {where}")
        return out

    def leg_problems(self, a: tuple[float, float], b: tuple[float, float], from_seq: int) -> list[str]:
        if math.dist(a, b) < 1e-9:
            return []
        line = LineString([a, b])
        out = []
        if not self.inclusion_tol.covers(line):
            out.append(f"leg from seq {from_seq} leaves the inclusion fence for "
                       f"{line.difference(self.inclusion).length:.1f} m")
        for k, (zone, grown) in enumerate(zip(self.zones, self.zones_tol, strict=True)):
            if line.intersects(grown):
                out.append(f"leg from seq {from_seq} crosses no-fly zone {k} for "
                           f"{line.intersection(zone).length:.1f} m")
        return out


def _altitude_rel(item: MissionItem, fleet: FleetFile) -> float:
    if item.frame in AMSL_FRAMES:
        return item.z - fleet.origin.alt_amsl_m
    return item.z


def _band_problem(alt: float, fleet: FleetFile, what: str = "altitude") -> str | None:
    lim = fleet.limits
    if alt > lim.altitude_max_m + ALT_TOL_M:
        return (f"{what} {alt:.1f} m above altitude_max_m {lim.altitude_max_m:.1f} by "
                f"{alt - lim.altitude_max_m:.1f} m")
    if alt < lim.altitude_min_m - ALT_TOL_M:
        return (f"{what} {alt:.1f} m below altitude_min_m {lim.altitude_min_m:.1f} by "
                f"{lim.altitude_min_m - alt:.1f} m")
    return None


def _value_problems(it: MissionItem, firmware: str) -> list[str]:
    out = []
    for k, v in enumerate((it.param1, it.param2, it.param3, it.param4), start=1):
        if math.isnan(v):
            if k == 4 and it.command in NAV_YAW_COMMANDS and firmware == Firmware.PX4:
                continue
            out.append(f"param{k} is NaN (not allowed here)")
        elif not math.isfinite(v):
            out.append(f"param{k} is {v} (not finite)")
    if not math.isfinite(it.z):
        out.append(f"altitude {it.z} is not finite")
    return out


def _position_problems(it: MissionItem) -> list[str]:
    out = []
    if it.frame not in RELATIVE_FRAMES | AMSL_FRAMES:
        out.append(f"frame {it.frame} is not a supported global frame (use 6 GLOBAL_RELATIVE_ALT_INT)")
    if abs(it.x) > 90 * 10**7:
        out.append(f"latitude {it.x / 1e7:.7f} deg is outside -90..90")
    if abs(it.y) > 180 * 10**7:
        out.append(f"longitude {it.y / 1e7:.7f} deg is outside -180..180")
    return out


def _count_problem(items: Sequence[MissionItem], limit: int | None, vid: int, mtype: int,
                   word: str) -> list[CheckProblem]:
    if limit is None or len(items) <= limit:
        return []
    first_out = items[limit]
    return [CheckProblem(vid, first_out.seq, command_name(first_out.command),
                         f"{word}item count {len(items)} above max_items {limit} by {len(items) - limit}", mtype)]


def _check_fence(fence: Sequence[MissionItem], fleet: FleetFile, geo: _Geometry, vid: int) -> list[CheckProblem]:
    out: list[CheckProblem] = []
    ftype = MissionType.FENCE
    k = 0
    while k < len(fence):
        it = fence[k]
        name = command_name(it.command)
        for msg in _position_problems(it):
            out.append(CheckProblem(vid, it.seq, name, msg, ftype))
        if it.command in (Command.FENCE_POLYGON_VERTEX_INCLUSION, Command.FENCE_POLYGON_VERTEX_EXCLUSION):
            n = int(it.param1) if math.isfinite(it.param1) else 0
            group = list(fence[k:k + max(n, 1)])
            bad = (n < 3 or len(group) != n or any(g.command != it.command or g.param1 != it.param1 for g in group))
            if bad:
                have = 1
                while k + have < len(fence) and fence[k + have].command == it.command:
                    have += 1
                out.append(CheckProblem(vid, it.seq, name, f"vertex count param1 {it.param1:g} but the polygon "
                                        f"has {have} vertices (at least 3, the same count on every vertex)", ftype))
                k += have
                continue
            k += n
        elif it.command in (Command.FENCE_CIRCLE_INCLUSION, Command.FENCE_CIRCLE_EXCLUSION):
            if not (math.isfinite(it.param1) and it.param1 > 0):
                out.append(CheckProblem(vid, it.seq, name, f"radius {it.param1} m must be > 0", ftype))
            k += 1
        elif it.command == Command.FENCE_RETURN_POINT:
            for msg in geo.point_problems(geo.local(it)):
                out.append(CheckProblem(vid, it.seq, name, msg, ftype))
            k += 1
        else:
            out.append(CheckProblem(vid, it.seq, name, "not a fence command", ftype))
            k += 1
    if sum(1 for it in fence if it.command == Command.FENCE_RETURN_POINT) > 1:
        out.append(CheckProblem(vid, None, "", "more than one FENCE_RETURN_POINT", ftype))
    if fence and not out:
        out += _fence_coverage(fence, geo, vid)
    return out


def _fence_polygons(fence: Sequence[MissionItem], geo: _Geometry, command: int) -> list[Polygon]:
    out, k = [], 0
    while k < len(fence):
        it = fence[k]
        if it.command == command:
            n = int(it.param1)
            out.append(Polygon([geo.local(g) for g in fence[k:k + n]]))
            k += n
        else:
            k += 1
    return out


def _fence_coverage(fence: Sequence[MissionItem], geo: _Geometry, vid: int) -> list[CheckProblem]:
    """A fence that is sent must hold the operating area and every no-fly zone of fleet.json (within 0.1 m)."""
    out = []
    inclusions = _fence_polygons(fence, geo, Command.FENCE_POLYGON_VERTEX_INCLUSION)
    exclusions = _fence_polygons(fence, geo, Command.FENCE_POLYGON_VERTEX_EXCLUSION)
    if not any(p.hausdorff_distance(geo.inclusion) <= 0.1 for p in inclusions):
        out.append(CheckProblem(vid, None, "", "fence has no inclusion polygon matching the operating area of "
                                f"{FLEET_FILE}", MissionType.FENCE))
    for k, zone in enumerate(geo.zones):
        if not any(p.hausdorff_distance(zone) <= 0.1 for p in exclusions):
            out.append(CheckProblem(vid, None, "", f"fence has no exclusion polygon for no-fly zone {k} of "
                                    f"{FLEET_FILE}", MissionType.FENCE))
    return out


def _check_rally(rally: Sequence[MissionItem], fleet: FleetFile, geo: _Geometry, vid: int) -> list[CheckProblem]:
    out = []
    for it in rally:
        name = command_name(it.command)
        msgs = _position_problems(it) + _value_problems(it, Firmware.ARDUPILOT)
        if it.command != Command.NAV_RALLY_POINT:
            msgs.append("not a NAV_RALLY_POINT")
        if not msgs:
            band = _band_problem(_altitude_rel(it, fleet), fleet)
            msgs += [band] if band else []
            msgs += geo.point_problems(geo.local(it))
        out += [CheckProblem(vid, it.seq, name, m, MissionType.RALLY) for m in msgs]
    return out


def check_vehicle(missions: VehicleMissions, fleet: FleetFile, *, firmware: str | None = None,
                  max_items: int | None = None, mission_only: bool = False) -> VehicleCheck:
    """All checks of one vehicle. `firmware` defaults to fleet.firmware; `max_items` to fleet.max_items;
    `mission_only` (an upload that sends no fence) lifts the requirement of an inclusion fence."""
    firmware = firmware or fleet.firmware
    vid = missions.vehicle_id
    limit = max_items if max_items is not None else fleet.max_items
    try:
        entry = fleet.vehicle(vid)
    except FileFormatError as exc:
        return VehicleCheck(vid, firmware, len(missions.mission), len(missions.fence), len(missions.rally), 0.0,
                            (CheckProblem(vid, None, "", str(exc)),))
    sent = mission_for_firmware(missions, firmware, entry.home)
    body = sent[1:] if firmware == Firmware.ARDUPILOT else sent
    bad_zones = [k for k, z in enumerate(fleet.no_fly_zones) if polygon_problem(z)]
    if bad_zones:  # a fleet built in code (read_fleet refuses these): no geometry to check against
        return VehicleCheck(vid, firmware, len(sent), len(missions.fence), len(missions.rally), 0.0,
                            tuple(CheckProblem(vid, None, "", f"no-fly zone {k} of {FLEET_FILE} "
                                               f"{polygon_problem(fleet.no_fly_zones[k])}") for k in bad_zones))
    geo = _Geometry(fleet)
    problems: list[CheckProblem] = []

    def add(item: MissionItem, msg: str) -> None:
        problems.append(CheckProblem(vid, item.seq, command_name(item.command), msg))

    if not body:
        problems.append(CheckProblem(vid, None, "", "mission is empty (it must start with NAV_TAKEOFF)"))
    elif body[0].command != Command.NAV_TAKEOFF:
        add(body[0], "the first item must be NAV_TAKEOFF")
    if body and body[-1].command != Command.NAV_LAND:
        add(body[-1], "the last item must be NAV_LAND (on the pad); a mission that ends elsewhere leaves the "
                      "vehicle hovering there")
    hx, hy, _ = geodetic_to_enu(fleet.origin, entry.home[0], entry.home[1], fleet.origin.alt_amsl_m)
    home_xy = (hx, hy)
    lim = fleet.limits
    path_m = 0.0
    path_reported = False
    prev: tuple[MissionItem, tuple[float, float], float] | None = None  # last nav item, its local xy and alt
    for it in body:
        values = _value_problems(it, firmware)
        for msg in values:
            add(it, msg)
        try:
            Command(it.command)
        except ValueError:
            add(it, f"command {it.command} is not one gcs-planner knows; the vehicle may refuse it")
        if it.command == Command.DO_CHANGE_SPEED and not values:
            speed = it.param2
            if speed > fleet.speed_mps * (1 + SPEED_TOL):
                add(it, f"speed {speed:.2f} m/s above speed_mps {fleet.speed_mps:.2f} by "
                        f"{speed - fleet.speed_mps:.2f} m/s")
            elif speed <= 0 and speed != -1:
                add(it, f"speed {speed:.2f} m/s must be > 0 (or -1 for no change)")
        if it.command not in NAV_POINTS and it.command != Command.NAV_RETURN_TO_LAUNCH:
            continue
        if it.command == Command.NAV_WAYPOINT and not values and not 0 <= it.param1 <= MAX_HOLD_S:
            add(it, f"hold {it.param1:g} s outside 0..{MAX_HOLD_S} (ArduPilot stores whole seconds, uint16)")
        if it.command == Command.NAV_RETURN_TO_LAUNCH:
            add(it, "RTL in the mission ignores the plan (its own altitude, straight home); use NAV_LAND")
            continue
        pos = _position_problems(it)
        for msg in pos:
            add(it, msg)
        if pos or values:
            prev = None
            continue
        xy = geo.local(it)
        alt = _altitude_rel(it, fleet)
        if it.command in (Command.NAV_WAYPOINT, Command.NAV_TAKEOFF):
            band = _band_problem(alt, fleet, "takeoff altitude" if it.command == Command.NAV_TAKEOFF
                                 else "altitude")
            if band:
                add(it, band)
        for msg in geo.point_problems(xy):
            add(it, msg)
        # Path: the takeoff climbs from the ground; the landing flies over the pad, then descends.
        if it.command == Command.NAV_TAKEOFF:
            off = math.dist(xy, home_xy)
            if off > TAKEOFF_TOL_M:
                add(it, f"takeoff at ({xy[0]:.1f}, {xy[1]:.1f}) m is {off:.1f} m from the vehicle's home "
                        f"({home_xy[0]:.1f}, {home_xy[1]:.1f}) m (more than {TAKEOFF_TOL_M} m): the vehicle climbs "
                        "where it stands, so the first leg starts at home")
                for msg in geo.point_problems(home_xy):
                    add(it, f"home: {msg}")
            xy = home_xy  # the climb happens at home: the next leg starts there, whatever lat/lon says
            seg = max(alt, 0.0)
        elif prev is not None:
            p_item, p_xy, p_alt = prev
            for msg in geo.leg_problems(p_xy, xy, p_item.seq):
                add(it, msg)
            if it.command == Command.NAV_LAND:
                seg = math.dist(p_xy, xy) + max(p_alt, 0.0)
            else:
                gap = math.dist((*p_xy, p_alt), (*xy, alt))
                if gap < MIN_LEG_M:
                    add(it, f"only {gap:.3f} m from seq {p_item.seq} (consecutive waypoints must be at least "
                            f"{MIN_LEG_M} m apart)")
                seg = gap
        else:
            seg = 0.0
        path_m += seg
        if lim.max_path_m is not None and not path_reported and path_m > lim.max_path_m + 1e-6:
            add(it, f"total path {path_m:.1f} m (so far) above max_path_m {lim.max_path_m:.1f} by "
                    f"{path_m - lim.max_path_m:.1f} m")
            path_reported = True
        prev = (it, xy, alt)
    if path_reported and problems:
        for k, p in enumerate(problems):  # say the final total, not only where it was first exceeded
            if p.message.startswith("total path "):
                problems[k] = CheckProblem(vid, p.seq, p.command,
                                           f"total path {path_m:.1f} m above max_path_m {lim.max_path_m:.1f} by "
                                           f"{path_m - lim.max_path_m:.1f} m (exceeded at this item)")
    problems += _count_problem(sent, limit, vid, MissionType.MISSION, "")
    if not missions.fence and not mission_only:
        problems.append(CheckProblem(vid, None, "", "no fence: an inclusion fence (the operating area) is required "
                                     "unless the upload is mission-only", MissionType.FENCE))
    problems += _check_fence(missions.fence, fleet, geo, vid)
    problems += _count_problem(missions.fence, limit, vid, MissionType.FENCE, "fence ")
    problems += _check_rally(missions.rally, fleet, geo, vid)
    problems += _count_problem(missions.rally, limit, vid, MissionType.RALLY, "rally ")
    return VehicleCheck(vid, firmware, len(sent), len(missions.fence), len(missions.rally), path_m,
                        tuple(problems))


def check_missions(missions: VehicleMissions, fleet: FleetFile, *, firmware: str | None = None,
                   max_items: int | None = None, mission_only: bool = False) -> list[CheckProblem]:
    """The problems of one vehicle's missions (empty list: fit to send). For the uploader, before sending."""
    return list(check_vehicle(missions, fleet, firmware=firmware, max_items=max_items,
                              mission_only=mission_only).problems)


def raise_if_problems(problems: Sequence[CheckProblem]) -> None:
    """CheckError carrying one line per problem, when there are any."""
    if problems:
        lines = tuple(p.text for p in problems)
        more = f" (and {len(lines) - 1} more)" if len(lines) > 1 else ""
        raise CheckError(f"mission refused before upload: {lines[0]}{more}", lines)


def _waypoints_problems(wpl_path: Path, missions: VehicleMissions, home: tuple[float, float, float],
                        firmware: str) -> list[CheckProblem]:
    """The .waypoints beside a .plan must hold the same mission (a stale file would fly something else)."""
    vid = missions.vehicle_id
    if not wpl_path.exists():
        return [CheckProblem(vid, None, "", f"{wpl_path.name} is missing (listed in {FLEET_FILE})")]
    try:
        rows = read_wpl(wpl_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{wpl_path}: cannot read: {exc}") from None
    except FileFormatError as exc:
        raise FileFormatError(f"{wpl_path}: {exc}") from None
    sent = mission_for_firmware(missions, firmware, home)
    body = list(sent[1:] if firmware == Firmware.ARDUPILOT else sent)
    if len(rows) != len(body) + 1:
        return [CheckProblem(vid, None, "", f"{wpl_path.name} has {len(rows) - 1} items after home, the .plan "
                             f"{len(body)}: the files disagree (export again)")]
    for row, it in zip(rows[1:], body, strict=True):
        if not items_equal(row, it, xy_tol=1):
            return [CheckProblem(vid, it.seq, command_name(it.command), f"{wpl_path.name} row {row.seq} differs "
                                 "from the .plan: the files disagree (export again)")]
    return []


def check_dir(path: str | Path, *, max_items: int | None = None) -> CheckReport:
    """Check a plan directory (fleet.json + every vehicle's .plan) or one .plan with fleet.json beside it.
    Raises FileFormatError when a file is missing or malformed."""
    path = Path(path)
    if path.is_dir():
        fleet = read_fleet(path / FLEET_FILE)
        targets = [(path / v.plan_file, v.id) for v in fleet.vehicles]
    elif path.suffix == ".plan":
        fleet_path = path.parent / FLEET_FILE
        if not fleet_path.exists():
            raise FileFormatError(f"{path}: no {FLEET_FILE} beside it (it carries the limits)")
        fleet = read_fleet(fleet_path)
        match = [v.id for v in fleet.vehicles if v.plan_file == path.name]
        targets = [(path, match[0] if match else None)]
    elif not path.exists():
        raise FileFormatError(f"{path}: no such file or directory")
    else:
        raise FileFormatError(f"{path}: expected a plan directory or a .plan file")
    results = []
    for plan_path, vid in targets:
        if not plan_path.exists():
            raise FileFormatError(f"{plan_path}: missing (listed in {FLEET_FILE})")
        missions, home, file_fw = read_qgc_plan_full(plan_path, vehicle_id=vid)
        vc = check_vehicle(missions, fleet, firmware=file_fw, max_items=max_items)
        extra = []
        if file_fw != fleet.firmware:
            extra.append(CheckProblem(missions.vehicle_id, None, "", f"{plan_path.name} is for {file_fw} but "
                                      f"{FLEET_FILE} says firmware {fleet.firmware}"))
        try:
            entry = fleet.vehicle(missions.vehicle_id)
            hx, hy, hz = geodetic_to_enu(fleet.origin, home[0], home[1], home[2])
            ex, ey, ez = geodetic_to_enu(fleet.origin, *entry.home)
            if math.dist((hx, hy, hz), (ex, ey, ez)) > 0.5:
                extra.append(CheckProblem(missions.vehicle_id, None, "", f"plannedHomePosition is "
                                          f"{math.dist((hx, hy, hz), (ex, ey, ez)):.1f} m from the home in "
                                          f"{FLEET_FILE}"))
        except FileFormatError:
            entry = None  # already reported by check_vehicle
        if entry is not None:
            extra += _waypoints_problems(plan_path.parent / entry.waypoints_file, missions, home, file_fw)
        if extra:
            vc = VehicleCheck(vc.vehicle_id, vc.firmware, vc.mission_items, vc.fence_items, vc.rally_items,
                              vc.path_m, vc.problems + tuple(extra))
        results.append(vc)
    return CheckReport(str(path), tuple(results))
