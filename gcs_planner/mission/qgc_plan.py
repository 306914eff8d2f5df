"""QGroundControl `.plan` JSON, one vehicle per file (pure: dict/text in and out, no file writes).

The file keeps home in ``mission.plannedHomePosition`` and has no home item; its items are the ones the firmware
profile sends (ArduPilot: no NaN), with global frames written as the file convention wants them (6 -> 3, 5 -> 0,
11 -> 10) and NaN params as null. Fence and rally follow QGC: ``geoFence.polygons`` / ``circles`` (plus
``breachReturn`` when there is a return point) and ``rallyPoints.points`` = [lat, lon, alt relative to home].
MAVSDK's ``MissionRaw.import_qgroundcontrol_mission_from_string`` reads these files back to the same items.
A top-level ``gcsPlanner`` object carries the vehicle id (other readers ignore it).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gcs_planner.errors import FileFormatError
from gcs_planner.mission.encode import Home, VehicleMissions, mission_for_firmware, strip_home
from gcs_planner.mission.items import (
    Autopilot,
    Command,
    Firmware,
    Frame,
    MissionItem,
    MissionType,
    canonical_frame,
    deg_to_e7,
)
from gcs_planner.world.scenario import altitude_problem

GLOBAL_FRAMES = frozenset({Frame.GLOBAL, Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL_INT, Frame.GLOBAL_RELATIVE_ALT_INT,
                           Frame.GLOBAL_TERRAIN_ALT, Frame.GLOBAL_TERRAIN_ALT_INT})
# File frame -> the frame our items use on the wire (MISSION_ITEM_INT). GLOBAL stays GLOBAL (fence, as QGC sends).
_TO_INT_FRAME = {int(Frame.GLOBAL_RELATIVE_ALT): int(Frame.GLOBAL_RELATIVE_ALT_INT),
                 int(Frame.GLOBAL_TERRAIN_ALT): int(Frame.GLOBAL_TERRAIN_ALT_INT)}
VEHICLE_TYPE_QUADROTOR = 2
FIRMWARE_TYPE = {Firmware.ARDUPILOT: int(Autopilot.ARDUPILOTMEGA), Firmware.PX4: int(Autopilot.PX4)}


def is_global(frame: int) -> bool:
    return frame in GLOBAL_FRAMES


def _null(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def _xy_out(item: MissionItem) -> tuple[float, float]:
    if is_global(item.frame):
        return item.x / 1e7, item.y / 1e7
    return float(item.x), float(item.y)


def _mission_json(items: Sequence[MissionItem]) -> list[dict[str, Any]]:
    out = []
    for k, it in enumerate(items):
        lat, lon = _xy_out(it)
        out.append({"type": "SimpleItem", "autoContinue": bool(it.autocontinue), "command": int(it.command),
                    "doJumpId": k + 1, "frame": canonical_frame(it.frame),
                    "params": [_null(it.param1), _null(it.param2), _null(it.param3), _null(it.param4), lat, lon,
                               _null(it.z)]})
    return out


def _fence_json(fence: Sequence[MissionItem]) -> dict[str, Any]:
    polygons: list[dict[str, Any]] = []
    circles: list[dict[str, Any]] = []
    out: dict[str, Any] = {"version": 2, "polygons": polygons, "circles": circles}
    k = 0
    while k < len(fence):
        it = fence[k]
        if it.command in (Command.FENCE_POLYGON_VERTEX_INCLUSION, Command.FENCE_POLYGON_VERTEX_EXCLUSION):
            n = int(it.param1)
            group = fence[k:k + n]
            if n < 3 or len(group) != n or any(g.command != it.command for g in group):
                raise FileFormatError(f"fence item {k}: polygon of {n} vertices is not followed by {n} vertices")
            polygons.append({"version": 1, "inclusion": it.command == Command.FENCE_POLYGON_VERTEX_INCLUSION,
                             "polygon": [[g.x / 1e7, g.y / 1e7] for g in group]})
            k += n
        elif it.command in (Command.FENCE_CIRCLE_INCLUSION, Command.FENCE_CIRCLE_EXCLUSION):
            circles.append({"version": 1, "inclusion": it.command == Command.FENCE_CIRCLE_INCLUSION,
                            "circle": {"center": [it.x / 1e7, it.y / 1e7], "radius": float(it.param1)}})
            k += 1
        elif it.command == Command.FENCE_RETURN_POINT:
            out["breachReturn"] = [it.x / 1e7, it.y / 1e7, float(it.z)]
            k += 1
        else:
            raise FileFormatError(f"fence item {k}: command {it.command} is not a fence command")
    return out


def plan_to_json(missions: VehicleMissions, home: Home, firmware: str, *, cruise_speed_mps: float = 5.0,
                 hover_speed_mps: float = 5.0, scenario: str = "") -> dict[str, Any]:
    """The .plan document of one vehicle. home = (lat_deg, lon_deg, alt_amsl_m)."""
    body = strip_home(mission_for_firmware(missions, firmware, home), firmware)
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "gcs-planner",
        "gcsPlanner": {"vehicleId": missions.vehicle_id, "scenario": scenario, "firmware": firmware},
        "mission": {
            "version": 2,
            "firmwareType": FIRMWARE_TYPE[firmware],
            "vehicleType": VEHICLE_TYPE_QUADROTOR,
            "cruiseSpeed": float(cruise_speed_mps),
            "hoverSpeed": float(hover_speed_mps),
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [float(home[0]), float(home[1]), float(home[2])],
            "items": _mission_json(body),
        },
        "geoFence": _fence_json(missions.fence),
        "rallyPoints": {"version": 2, "points": [[r.x / 1e7, r.y / 1e7, float(r.z)] for r in missions.rally]},
    }


def plan_to_text(missions: VehicleMissions, home: Home, firmware: str, **kwargs: Any) -> str:
    """plan_to_json as text (JSON, NaN never written: it is null)."""
    return json.dumps(plan_to_json(missions, home, firmware, **kwargs), indent=1, allow_nan=False) + "\n"


# --- reading -------------------------------------------------------------------------------------------


def _obj(v: Any, where: str) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise FileFormatError(f"{where} must be an object, got {type(v).__name__}")
    return v


def _list(v: Any, where: str) -> list[Any]:
    if not isinstance(v, list):
        raise FileFormatError(f"{where} must be a list, got {type(v).__name__}")
    return v


def _num(v: Any, where: str, *, nullable: bool = False) -> float:
    if v is None and nullable:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise FileFormatError(f"{where} must be a number, got {v!r}")
    try:
        return float(v)
    except OverflowError:  # a JSON integer beyond float range
        raise FileFormatError(f"{where} is too large to be a number") from None


def _int(v: Any, where: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise FileFormatError(f"{where} must be an integer, got {v!r}")
    return v


def _e7(deg: float, where: str) -> int:
    if not math.isfinite(deg) or abs(deg) * 1e7 >= 2**31:
        raise FileFormatError(f"{where} = {deg!r} cannot be a coordinate (degrees * 1e7 must fit in int32)")
    return deg_to_e7(deg)


def _raw_int(v: float, where: str) -> int:
    if not math.isfinite(v) or abs(v) >= 2**31:
        raise FileFormatError(f"{where} = {v!r} does not fit in int32")
    return int(round(v))


def _latlon(v: Any, where: str) -> tuple[int, int]:
    pt = _list(v, where)
    if len(pt) < 2:
        raise FileFormatError(f"{where} must be [lat, lon], got {pt!r}")
    return _e7(_num(pt[0], f"{where}[0]"), f"{where}[0]"), _e7(_num(pt[1], f"{where}[1]"), f"{where}[1]")


def _read_items(items: list[Any]) -> list[MissionItem]:
    out = []
    for k, raw in enumerate(items):
        where = f"mission.items[{k}]"
        it = _obj(raw, where)
        kind = it.get("type", "SimpleItem")
        if kind != "SimpleItem":
            raise FileFormatError(f"{where}.type {kind!r} is not supported (only SimpleItem)")
        for key in ("command", "frame", "params"):
            if key not in it:
                raise FileFormatError(f"missing field {where}.{key}")
        params = _list(it["params"], f"{where}.params")
        if len(params) != 7:
            raise FileFormatError(f"{where}.params must have 7 values, got {len(params)}")
        p = [_num(v, f"{where}.params[{m}]", nullable=True) for m, v in enumerate(params)]
        frame = _int(it["frame"], f"{where}.frame")
        if is_global(frame):
            x, y = _e7(p[4], f"{where}.params[4]"), _e7(p[5], f"{where}.params[5]")
        else:
            x = 0 if math.isnan(p[4]) else _raw_int(p[4], f"{where}.params[4]")
            y = 0 if math.isnan(p[5]) else _raw_int(p[5], f"{where}.params[5]")
        auto = it.get("autoContinue", True)
        if not isinstance(auto, bool | int):
            raise FileFormatError(f"{where}.autoContinue must be true or false, got {auto!r}")
        out.append(MissionItem(seq=k, frame=_TO_INT_FRAME.get(frame, frame), command=_int(it["command"],
                               f"{where}.command"), param1=p[0], param2=p[1], param3=p[2], param4=p[3], x=x, y=y,
                               z=p[6], autocontinue=int(bool(auto))))
    return out


def _read_fence(fence: dict[str, Any]) -> list[MissionItem]:
    out: list[MissionItem] = []
    for k, raw in enumerate(_list(fence.get("polygons", []), "geoFence.polygons")):
        where = f"geoFence.polygons[{k}]"
        poly = _obj(raw, where)
        inclusion = poly.get("inclusion", True)
        if not isinstance(inclusion, bool):
            raise FileFormatError(f"{where}.inclusion must be true or false, got {inclusion!r}")
        if "polygon" not in poly:
            raise FileFormatError(f"missing field {where}.polygon")
        pts = _list(poly["polygon"], f"{where}.polygon")
        if len(pts) < 3:
            raise FileFormatError(f"{where}.polygon needs at least 3 vertices, has {len(pts)}")
        cmd = Command.FENCE_POLYGON_VERTEX_INCLUSION if inclusion else Command.FENCE_POLYGON_VERTEX_EXCLUSION
        for m, pt in enumerate(pts):
            lat, lon = _latlon(pt, f"{where}.polygon[{m}]")
            out.append(MissionItem(seq=0, frame=Frame.GLOBAL, command=cmd, param1=float(len(pts)), x=lat, y=lon,
                                   autocontinue=0, mission_type=MissionType.FENCE))
    for k, raw in enumerate(_list(fence.get("circles", []), "geoFence.circles")):
        where = f"geoFence.circles[{k}]"
        circ = _obj(raw, where)
        inclusion = circ.get("inclusion", True)
        c = _obj(circ.get("circle"), f"{where}.circle")
        lat, lon = _latlon(c.get("center"), f"{where}.circle.center")
        radius = _num(c.get("radius"), f"{where}.circle.radius")
        cmd = Command.FENCE_CIRCLE_INCLUSION if inclusion else Command.FENCE_CIRCLE_EXCLUSION
        out.append(MissionItem(seq=0, frame=Frame.GLOBAL, command=cmd, param1=radius, x=lat, y=lon, autocontinue=0,
                               mission_type=MissionType.FENCE))
    if fence.get("breachReturn") is not None:
        br = _list(fence["breachReturn"], "geoFence.breachReturn")
        lat, lon = _latlon(br, "geoFence.breachReturn")
        alt = _num(br[2], "geoFence.breachReturn[2]") if len(br) > 2 else 0.0
        out.append(MissionItem(seq=0, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=Command.FENCE_RETURN_POINT,
                               x=lat, y=lon, z=alt, autocontinue=0, mission_type=MissionType.FENCE))
    return [it.with_seq(k) for k, it in enumerate(out)]


def _read_rally(rally: dict[str, Any]) -> list[MissionItem]:
    out = []
    for k, raw in enumerate(_list(rally.get("points", []), "rallyPoints.points")):
        where = f"rallyPoints.points[{k}]"
        pt = _list(raw, where)
        if len(pt) != 3:
            raise FileFormatError(f"{where} must be [lat, lon, alt], got {pt!r}")
        lat, lon = _latlon(pt, where)
        out.append(MissionItem(seq=k, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=Command.NAV_RALLY_POINT, x=lat,
                               y=lon, z=_num(pt[2], f"{where}[2]"), autocontinue=0, mission_type=MissionType.RALLY))
    return out


def plan_from_json(data: Any, *, vehicle_id: int | None = None) -> tuple[VehicleMissions, Home, str]:
    """Decode a .plan document -> (missions as in the file, home, firmware profile). Items keep the file's
    firmware view: for an ArduPilot file they are what is sent after the home item."""
    doc = _obj(data, "top level")
    if doc.get("fileType") != "Plan":
        raise FileFormatError(f"fileType must be 'Plan', got {doc.get('fileType')!r}")
    if "mission" not in doc:
        raise FileFormatError("missing field mission")
    mission = _obj(doc["mission"], "mission")
    fw_type = mission.get("firmwareType", int(Autopilot.PX4))
    if isinstance(fw_type, bool) or not isinstance(fw_type, int):
        raise FileFormatError(f"mission.firmwareType must be an integer, got {fw_type!r}")
    firmware = Firmware.from_autopilot(fw_type)
    if "plannedHomePosition" not in mission:
        raise FileFormatError("missing field mission.plannedHomePosition")
    hp = _list(mission["plannedHomePosition"], "mission.plannedHomePosition")
    if len(hp) != 3:
        raise FileFormatError(f"mission.plannedHomePosition must be [lat, lon, alt_amsl], got {hp!r}")
    home = tuple(_num(v, f"mission.plannedHomePosition[{k}]") for k, v in enumerate(hp))
    if not all(math.isfinite(v) for v in home):
        raise FileFormatError(f"mission.plannedHomePosition {hp!r} must be finite")
    if not (-90.0 <= home[0] <= 90.0 and -180.0 <= home[1] <= 180.0):
        raise FileFormatError(f"mission.plannedHomePosition {hp!r}: lat/lon out of range")
    if altitude_problem(home[2]):
        raise FileFormatError(f"mission.plannedHomePosition[2] (alt_amsl) {altitude_problem(home[2])}")
    items = _read_items(_list(mission.get("items", []), "mission.items"))
    fence = _read_fence(_obj(doc.get("geoFence", {}), "geoFence"))
    rally = _read_rally(_obj(doc.get("rallyPoints", {}), "rallyPoints"))
    if vehicle_id is None:
        meta = doc.get("gcsPlanner")
        vid = meta.get("vehicleId") if isinstance(meta, dict) else None
        vehicle_id = vid if isinstance(vid, int) and not isinstance(vid, bool) else 0
    return (VehicleMissions(vehicle_id=vehicle_id, mission=tuple(items), fence=tuple(fence), rally=tuple(rally)),
            home, firmware)  # type: ignore[return-value]


def read_qgc_plan_full(source: str | Path, *, vehicle_id: int | None = None) -> tuple[VehicleMissions, Home, str]:
    """A .plan from a path (Path, or str not starting with '{') or from JSON text -> (missions, home, firmware).
    FileFormatError names the file and the field."""
    name = "<text>"
    if isinstance(source, Path) or not source.lstrip().startswith("{"):
        name = str(source)
        try:
            text = Path(source).read_text(encoding="utf-8")
        except OSError as exc:
            raise FileFormatError(f"{name}: cannot read: {exc.strerror or exc}") from None
        except UnicodeDecodeError as exc:
            raise FileFormatError(f"{name}: not UTF-8 text: {exc}") from None
    else:
        text = source
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, too deep nesting, too long int literals
        raise FileFormatError(f"{name}: not valid JSON: {exc}") from None
    try:
        return plan_from_json(data, vehicle_id=vehicle_id)
    except FileFormatError as exc:
        raise FileFormatError(f"{name}: {exc}") from None


def read_qgc_plan(source: str | Path, *, vehicle_id: int | None = None) -> tuple[VehicleMissions, Home]:
    """A .plan (path or JSON text) -> (missions as in the file, home). See read_qgc_plan_full."""
    missions, home, _ = read_qgc_plan_full(source, vehicle_id=vehicle_id)
    return missions, home
