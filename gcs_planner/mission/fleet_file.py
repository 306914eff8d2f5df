"""`fleet.json`: which file goes to which vehicle / system id, each pad and home, origin, limits, firmware.

Format (see the common brief)::

    {"scenario", "firmware": "ardupilot"|"px4", "origin": {"lat", "lon", "alt_amsl_m"},
     "limits": {altitude_min_m, altitude_max_m, clearance_m, separation_m, deviation_m, max_path_m, speed_mps},
     "area": [[x_min, y_min], [x_max, y_max]], "no_fly_zones": [[[x, y], ...]], "max_items": int | null,
     "vehicles": [{"id", "sysid", "plan_file", "waypoints_file", "pad_m": [x, y],
                   "home": {"lat", "lon", "alt_amsl_m"}}]}
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs_planner.errors import FileFormatError
from gcs_planner.files import read_json_file, write_json_atomic
from gcs_planner.geo import Origin
from gcs_planner.mission.items import Firmware
from gcs_planner.planning.trajectories import read_area_and_zones
from gcs_planner.world.scenario import Limits, altitude_problem, limits_problem, xy_problem

Point2 = tuple[float, float]
FLEET_FILE = "fleet.json"


def plan_file_name(vehicle_id: int) -> str:
    return f"vehicle-{vehicle_id}.plan"


def waypoints_file_name(vehicle_id: int) -> str:
    return f"vehicle-{vehicle_id}.waypoints"


@dataclass(frozen=True)
class VehicleEntry:
    """One vehicle: its plan id, MAVLink system id, files, pad (local m) and home (lat_deg, lon_deg, alt_amsl_m)."""

    id: int
    sysid: int
    plan_file: str
    waypoints_file: str
    pad_m: Point2
    home: tuple[float, float, float]

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "sysid": self.sysid, "plan_file": self.plan_file,
                "waypoints_file": self.waypoints_file, "pad_m": list(self.pad_m),
                "home": {"lat": self.home[0], "lon": self.home[1], "alt_amsl_m": self.home[2]}}


@dataclass(frozen=True)
class FleetFile:
    """Everything `check` and `upload` need besides the per-vehicle files."""

    scenario: str
    firmware: str
    origin: Origin
    limits: Limits
    speed_mps: float
    area_m: tuple[Point2, Point2]
    no_fly_zones: tuple[tuple[Point2, ...], ...]
    max_items: int | None
    vehicles: tuple[VehicleEntry, ...]

    def vehicle(self, vehicle_id: int) -> VehicleEntry:
        """The entry of `vehicle_id`; FileFormatError when there is none."""
        for v in self.vehicles:
            if v.id == vehicle_id:
                return v
        raise FileFormatError(f"fleet.json has no vehicle {vehicle_id} "
                              f"(vehicles: {', '.join(str(v.id) for v in self.vehicles)})")

    def to_json(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "firmware": self.firmware, "origin": self.origin.to_json(),
                "limits": self.limits.to_json(self.speed_mps),
                "area": [list(self.area_m[0]), list(self.area_m[1])],
                "no_fly_zones": [[list(p) for p in z] for z in self.no_fly_zones],
                "max_items": self.max_items, "vehicles": [v.to_json() for v in self.vehicles]}


def write_fleet(path: Path, fleet: FleetFile) -> None:
    """Write fleet.json atomically."""
    write_json_atomic(Path(path), fleet.to_json())


def _is_finite(v: float) -> bool:
    """math.isfinite, but False (not OverflowError) for an integer beyond float range (JSON/TOML allow them)."""
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def _num(obj: Any, key: str, where: str, *, allow_none: bool = False) -> float:
    if not isinstance(obj, dict):
        raise FileFormatError(f"{where} must be an object")
    if key not in obj:
        raise FileFormatError(f"missing field {where}.{key}")
    v = obj[key]
    if v is None and allow_none:
        return None  # type: ignore[return-value]
    if isinstance(v, bool) or not isinstance(v, int | float) or not _is_finite(v):
        raise FileFormatError(f"{where}.{key} must be a finite number, got {v!r}")
    return float(v)


def _point(v: Any, where: str) -> Point2:
    if (not isinstance(v, list) or len(v) != 2
            or any(isinstance(c, bool) or not isinstance(c, int | float) or not _is_finite(c) for c in v)):
        raise FileFormatError(f"{where} must be [x, y] with finite numbers, got {v!r}")
    far = xy_problem((float(v[0]), float(v[1])))
    if far:
        raise FileFormatError(f"{where} {far}")
    return (float(v[0]), float(v[1]))


def _geo(obj: Any, where: str) -> tuple[float, float, float]:
    lat, lon = _num(obj, "lat", where), _num(obj, "lon", where)
    alt = _num(obj, "alt_amsl_m", where)
    if not (-90.0 <= lat <= 90.0):
        raise FileFormatError(f"{where}.lat {lat} is outside -90..90")
    if not (-180.0 <= lon <= 180.0):
        raise FileFormatError(f"{where}.lon {lon} is outside -180..180")
    if altitude_problem(alt):
        raise FileFormatError(f"{where}.alt_amsl_m {altitude_problem(alt)}")
    return lat, lon, alt


def fleet_from_json(data: Any) -> FleetFile:
    """Validate a decoded fleet.json; FileFormatError names the field."""
    if not isinstance(data, dict):
        raise FileFormatError("top level must be an object")
    firmware = data.get("firmware")
    if firmware not in Firmware.ALL:
        raise FileFormatError(f"firmware must be one of {', '.join(Firmware.ALL)}, got {firmware!r}")
    if "origin" not in data:
        raise FileFormatError("missing field origin")
    origin = Origin(*_geo(data["origin"], "origin"))
    if "limits" not in data:
        raise FileFormatError("missing field limits")
    lim = data["limits"]
    limits = Limits(altitude_min_m=_num(lim, "altitude_min_m", "limits"),
                    altitude_max_m=_num(lim, "altitude_max_m", "limits"),
                    clearance_m=_num(lim, "clearance_m", "limits"),
                    separation_m=_num(lim, "separation_m", "limits"),
                    deviation_m=_num(lim, "deviation_m", "limits"),
                    max_path_m=_num(lim, "max_path_m", "limits", allow_none=True) if "max_path_m" in lim else None)
    speed = _num(lim, "speed_mps", "limits")
    if speed <= 0:
        raise FileFormatError(f"limits.speed_mps must be > 0, got {speed}")
    if limits.altitude_min_m >= limits.altitude_max_m:
        raise FileFormatError("limits.altitude_min_m must be below limits.altitude_max_m")
    problem = limits_problem(limits, speed)
    if problem:
        raise FileFormatError(problem)
    (a0, a1), zones = read_area_and_zones(data.get("area"), data.get("no_fly_zones", []), _point)
    max_items = data.get("max_items")
    if max_items is not None and (isinstance(max_items, bool) or not isinstance(max_items, int) or max_items < 1):
        raise FileFormatError(f"max_items must be a positive integer or null, got {max_items!r}")
    vraw = data.get("vehicles")
    if not isinstance(vraw, list) or not vraw:
        raise FileFormatError("vehicles must be a non-empty list")
    vehicles = []
    ids: set[int] = set()
    sysids: set[int] = set()
    for k, v in enumerate(vraw):
        where = f"vehicles[{k}]"
        if not isinstance(v, dict):
            raise FileFormatError(f"{where} must be an object")
        vid = v.get("id")
        if isinstance(vid, bool) or not isinstance(vid, int) or vid < 0:
            raise FileFormatError(f"{where}.id must be a non-negative integer, got {vid!r}")
        sysid = v.get("sysid", vid + 1)
        if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255:
            raise FileFormatError(f"{where}.sysid must be an integer 1..255, got {sysid!r}")
        if vid in ids:
            raise FileFormatError(f"{where}.id {vid} is used twice")
        if sysid in sysids:
            raise FileFormatError(f"{where}.sysid {sysid} is used twice")
        ids.add(vid)
        sysids.add(sysid)
        plan_file = v.get("plan_file", plan_file_name(vid))
        wp_file = v.get("waypoints_file", waypoints_file_name(vid))
        for key, name in (("plan_file", plan_file), ("waypoints_file", wp_file)):
            if not isinstance(name, str) or not name or "/" in name or "\\" in name or name.startswith("."):
                raise FileFormatError(f"{where}.{key} must be a plain file name, got {name!r}")
        if "pad_m" not in v:
            raise FileFormatError(f"missing field {where}.pad_m")
        if "home" not in v:
            raise FileFormatError(f"missing field {where}.home")
        vehicles.append(VehicleEntry(id=vid, sysid=sysid, plan_file=plan_file, waypoints_file=wp_file,
                                     pad_m=_point(v["pad_m"], f"{where}.pad_m"),
                                     home=_geo(v["home"], f"{where}.home")))
    return FleetFile(scenario=str(data.get("scenario", "")), firmware=firmware, origin=origin, limits=limits,
                     speed_mps=speed, area_m=(a0, a1), no_fly_zones=zones, max_items=max_items,
                     vehicles=tuple(vehicles))


def read_fleet(path: str | Path) -> FleetFile:
    """Read and validate fleet.json; FileFormatError names the file and the field."""
    return read_json_file(path, fleet_from_json)
