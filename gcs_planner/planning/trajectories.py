"""The plan everyone reads: `trajectories.json`, one trajectory per drone, pad to pad.

Format (keys exactly; more are fine)::

    {"scenario", "method", "origin": {"lat", "lon", "alt_amsl_m"},
     "city": {"cell_m", "heights_m": [[...]]},          # heights_m[i][j] = cell (i, j), i = x index
     "limits": {altitude_min_m, altitude_max_m, clearance_m, separation_m, deviation_m, max_path_m, speed_mps},
     "area": [[x_min, y_min], [x_max, y_max]], "no_fly_zones": [[[x, y], ...]],
     "drones": [{"id", "pad_m": [x, y], "waypoints_m": [[x, y, z], ...], "times_s": [...],
                 "presets_m": [[x, y] or null per waypoint]}],
     "metrics": {path_length_m, smoothness, coverage_m2, coverage_fraction, paper_coverage_m2,
                 solve_time_s, iterations, verified, min_clearance_m, min_separation_m},
     "flight": {...},                                   # optional: how the plan is flown (FlightPlan)
     "footprints": [{"exterior_m": [[x, y], ...], "holes_m": [[[x, y], ...]], "height_m", "min_height_m",
                     "source"}]}                        # optional: the map's buildings (GeoJSON scenarios)

`footprints` (a scenario with map data) are the buildings themselves; `city.heights_m` is their conservative
raster. The verifier checks both.

`flight` (written for the ardupilot profile) holds, per drone, the mission the vehicle is told to fly (take-off
altitude, the waypoints after the climb with their holds, one cruise speed, where the camera records) and the
motion a model of the firmware predicts for it (when each waypoint is reached, the whole track); its own verdict
says whether that modelled flight, not only the trajectories above, keeps every rule of the verifier.

All drones share one mission start: waypoint t of a drone is reached at its times_s[t] (times_s[0] = 0, enforced
by the reader: the encoder starts every drone's climb at the mission start).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from gcs_planner.errors import FileFormatError
from gcs_planner.files import read_json_file, write_json_atomic
from gcs_planner.geo import Origin
from gcs_planner.world.footprints import Footprint
from gcs_planner.world.scenario import (
    MAX_Z_M,
    Limits,
    altitude_problem,
    cell_problem,
    limits_problem,
    polygon_problem,
    xy_problem,
)

Point2 = tuple[float, float]
Point3 = tuple[float, float, float]


@dataclass(frozen=True)
class DroneTrajectory:
    """One drone's whole flight: first and last waypoint on its pad (z = 0)."""

    id: int
    pad_m: Point2
    waypoints_m: tuple[Point3, ...]
    times_s: tuple[float, ...]
    presets_m: tuple[Point2 | None, ...]

    def __post_init__(self) -> None:
        n = len(self.waypoints_m)
        if n < 2:
            raise FileFormatError(f"drone {self.id}: needs at least 2 waypoints, has {n}")
        if len(self.times_s) != n or len(self.presets_m) != n:
            raise FileFormatError(
                f"drone {self.id}: waypoints_m ({n}), times_s ({len(self.times_s)}) and presets_m "
                f"({len(self.presets_m)}) must have the same length")

    def as_array(self) -> np.ndarray:
        return np.asarray(self.waypoints_m, dtype=float)


@dataclass(frozen=True)
class DroneFlight:
    """One drone's mission as flown: commanded waypoints after the take-off (the first above the pad at the top
    of the climb, the last above the pad where the landing starts), their holds (whole seconds), one cruise speed,
    the camera's capture span (on when waypoint capture[0] is left, off when capture[1] is), and the modelled
    motion: when each waypoint is reached, landing start, touch-down, disarm (s from the mission start) and the
    track (times, points)."""

    id: int
    takeoff_alt_m: float
    waypoints_m: tuple[Point3, ...]
    holds_s: tuple[float, ...]
    cruise_mps: float
    capture: tuple[int, int] | None
    reach_s: tuple[float, ...]
    land_start_s: float
    touchdown_s: float
    disarm_s: float
    track_times_s: tuple[float, ...]
    track_m: tuple[Point3, ...]

    def __post_init__(self) -> None:
        n = len(self.waypoints_m)
        if n < 1 or len(self.holds_s) != n or len(self.reach_s) != n:
            raise FileFormatError(f"flight of drone {self.id}: waypoints_m, holds_s and reach_s must have the same "
                                  f"non-zero length ({n}, {len(self.holds_s)}, {len(self.reach_s)})")
        if len(self.track_times_s) != len(self.track_m) or len(self.track_m) < 2:
            raise FileFormatError(f"flight of drone {self.id}: track_times_s and track_m must have the same length "
                                  f">= 2 ({len(self.track_times_s)}, {len(self.track_m)})")
        if self.capture is not None and not 0 <= self.capture[0] <= self.capture[1] < n:
            raise FileFormatError(f"flight of drone {self.id}: capture {self.capture} is not a span of its {n} "
                                  "waypoints")

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "takeoff_alt_m": self.takeoff_alt_m,
                "waypoints_m": [list(w) for w in self.waypoints_m], "holds_s": list(self.holds_s),
                "cruise_mps": self.cruise_mps, "capture": None if self.capture is None else list(self.capture),
                "reach_s": list(self.reach_s), "land_start_s": self.land_start_s, "touchdown_s": self.touchdown_s,
                "disarm_s": self.disarm_s, "track_times_s": list(self.track_times_s),
                "track_m": [list(p) for p in self.track_m]}


@dataclass(frozen=True)
class FlightPlan:
    """The fleet's missions as a firmware flies them, and the verifier's verdict on that modelled flight."""

    firmware: str
    model: str
    motion: dict[str, float]
    drones: tuple[DroneFlight, ...]
    verified: bool
    min_separation_m: float
    min_clearance_m: float
    violations: tuple[str, ...] = ()
    # how late (s, each vehicle's clock) any vehicle may start, relative to the others, with every modelled
    # distance still >= separation_m: how long a lost MISSION_START may be re-sent (0: not at all)
    start_tolerance_s: float = 0.0

    def of(self, drone_id: int) -> DroneFlight | None:
        return next((d for d in self.drones if d.id == drone_id), None)

    @property
    def duration_s(self) -> float:
        """Mission start to the last vehicle disarmed, as modelled (s)."""
        return max((d.disarm_s for d in self.drones), default=0.0)

    def to_json(self) -> dict[str, Any]:
        def fin(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {"firmware": self.firmware, "model": self.model, "motion": dict(self.motion),
                "verified": self.verified, "min_separation_m": fin(self.min_separation_m),
                "min_clearance_m": fin(self.min_clearance_m), "violations": list(self.violations),
                "start_tolerance_s": self.start_tolerance_s, "drones": [d.to_json() for d in self.drones]}


@dataclass(frozen=True)
class Metrics:
    path_length_m: float
    smoothness: float
    coverage_m2: float
    coverage_fraction: float
    paper_coverage_m2: float
    solve_time_s: float
    iterations: int
    verified: bool
    min_clearance_m: float
    min_separation_m: float
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in _METRIC_KEYS}
        out.update(self.extra)
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}


_METRIC_KEYS = ("path_length_m", "smoothness", "coverage_m2", "coverage_fraction", "paper_coverage_m2",
                "solve_time_s", "iterations", "verified", "min_clearance_m", "min_separation_m")


@dataclass(frozen=True, eq=False)
class Plan:
    """A fleet plan with everything needed to check and fly it without the scenario file."""

    scenario: str
    method: str
    origin: Origin
    cell_m: float
    heights_m: np.ndarray
    limits: Limits
    speed_mps: float
    area_m: tuple[Point2, Point2]
    no_fly_zones: tuple[tuple[Point2, ...], ...]
    drones: tuple[DroneTrajectory, ...]
    metrics: Metrics | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    flight: FlightPlan | None = None
    footprints: tuple[Footprint, ...] = ()  # map data: the buildings the grid was rasterised from

    def with_metrics(self, metrics: Metrics) -> Plan:
        return replace(self, metrics=metrics)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "scenario": self.scenario,
            "method": self.method,
            "origin": self.origin.to_json(),
            "city": {"cell_m": self.cell_m, "heights_m": np.asarray(self.heights_m).tolist()},
            "limits": self.limits.to_json(self.speed_mps),
            "area": [list(self.area_m[0]), list(self.area_m[1])],
            "no_fly_zones": [[list(p) for p in zone] for zone in self.no_fly_zones],
            "drones": [
                {
                    "id": d.id,
                    "pad_m": list(d.pad_m),
                    "waypoints_m": [list(w) for w in d.waypoints_m],
                    "times_s": list(d.times_s),
                    "presets_m": [None if p is None else list(p) for p in d.presets_m],
                }
                for d in self.drones
            ],
            "metrics": self.metrics.to_json() if self.metrics is not None else None,
        }
        if self.flight is not None:
            out["flight"] = self.flight.to_json()
        if self.footprints:
            out["footprints"] = [f.to_json() for f in self.footprints]
        out.update(self.extra)
        return out


def write_plan(path: Path, plan: Plan) -> None:
    """Write trajectories.json atomically."""
    write_json_atomic(path, plan.to_json())


def read_plan(path: str | Path) -> Plan:
    """Read and validate a trajectories.json file; errors name the field."""
    return read_json_file(path, plan_from_json)


def _is_finite(v: float) -> bool:
    """math.isfinite, but False (not OverflowError) for an integer beyond float range (JSON/TOML allow them)."""
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def _f(value: Any, where: str, *, allow_none: bool = False) -> float:
    if value is None and allow_none:
        return None  # type: ignore[return-value]
    if isinstance(value, bool) or not isinstance(value, int | float) or not _is_finite(value):
        raise FileFormatError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _get(obj: Any, key: str, where: str) -> Any:
    if not isinstance(obj, dict):
        raise FileFormatError(f"{where} must be an object")
    if key not in obj:
        raise FileFormatError(f"missing field {where}.{key}" if where else f"missing field {key}")
    return obj[key]


def _pt(value: Any, dim: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != dim:
        raise FileFormatError(f"{where} must be a list of {dim} numbers, got {value!r}")
    point = tuple(_f(v, f"{where}[{k}]") for k, v in enumerate(value))
    far = xy_problem(point)
    if far:
        raise FileFormatError(f"{where} {far}")
    return point


def read_area_and_zones(area: Any, zones_raw: Any, point: Callable[[Any, str], Point2],
                        ) -> tuple[tuple[Point2, Point2], tuple[tuple[Point2, ...], ...]]:
    """The `area` and `no_fly_zones` fields of a plan or fleet file, checked (FileFormatError naming the problem).

    point(value, where): the file's own point reader (it names the field in its errors).
    """
    if not isinstance(area, list) or len(area) != 2:
        raise FileFormatError("area must be [[x_min, y_min], [x_max, y_max]]")
    a0, a1 = point(area[0], "area[0]"), point(area[1], "area[1]")
    if not (a0[0] < a1[0] and a0[1] < a1[1]):
        raise FileFormatError(f"area {a0} .. {a1} is empty")
    if not isinstance(zones_raw, list):
        raise FileFormatError("no_fly_zones must be a list of polygons")
    zones = []
    for k, z in enumerate(zones_raw):
        if not isinstance(z, list) or len(z) < 3:
            raise FileFormatError(f"no_fly_zones[{k}] must be a polygon of at least 3 [x, y] points")
        zone = tuple(point(p, f"no_fly_zones[{k}][{m}]") for m, p in enumerate(z))
        problem = polygon_problem(zone)
        if problem:
            raise FileFormatError(f"no_fly_zones[{k}] {problem}")
        zones.append(zone)
    return (a0, a1), tuple(zones)


def plan_from_json(data: Any) -> Plan:
    if not isinstance(data, dict):
        raise FileFormatError("top level must be an object")
    o = _get(data, "origin", "")
    origin = Origin(_f(_get(o, "lat", "origin"), "origin.lat"), _f(_get(o, "lon", "origin"), "origin.lon"),
                    _f(_get(o, "alt_amsl_m", "origin"), "origin.alt_amsl_m"))
    if not (-90 <= origin.lat_deg <= 90 and -180 <= origin.lon_deg <= 180):
        raise FileFormatError(f"origin ({origin.lat_deg}, {origin.lon_deg}) is outside lat/lon range")
    if altitude_problem(origin.alt_amsl_m):
        raise FileFormatError(f"origin.alt_amsl_m {altitude_problem(origin.alt_amsl_m)}")
    city = _get(data, "city", "")
    cell_m = _f(_get(city, "cell_m", "city"), "city.cell_m")
    if cell_problem(cell_m):
        raise FileFormatError(cell_problem(cell_m))
    rows = _get(city, "heights_m", "city")
    if not isinstance(rows, list) or not rows or not all(isinstance(r, list) and len(r) == len(rows) for r in rows):
        raise FileFormatError("city.heights_m must be a square list of lists")
    heights = np.array([[_f(v, f"city.heights_m[{i}][{j}]") for j, v in enumerate(r)] for i, r in enumerate(rows)])
    if np.any(heights < 0) or np.any(heights > MAX_Z_M):
        raise FileFormatError(f"city.heights_m must be within 0..{MAX_Z_M:g} m")
    lim = _get(data, "limits", "")
    limits = Limits(
        altitude_min_m=_f(_get(lim, "altitude_min_m", "limits"), "limits.altitude_min_m"),
        altitude_max_m=_f(_get(lim, "altitude_max_m", "limits"), "limits.altitude_max_m"),
        clearance_m=_f(_get(lim, "clearance_m", "limits"), "limits.clearance_m"),
        separation_m=_f(_get(lim, "separation_m", "limits"), "limits.separation_m"),
        deviation_m=_f(_get(lim, "deviation_m", "limits"), "limits.deviation_m"),
        max_path_m=_f(lim.get("max_path_m"), "limits.max_path_m", allow_none=True),
    )
    if limits.altitude_min_m >= limits.altitude_max_m:
        raise FileFormatError("limits.altitude_min_m must be below limits.altitude_max_m")
    speed = _f(_get(lim, "speed_mps", "limits"), "limits.speed_mps")
    if speed <= 0:
        raise FileFormatError(f"limits.speed_mps must be > 0, got {speed}")
    problem = limits_problem(limits, speed)
    if problem:
        raise FileFormatError(problem)
    (a0, a1), zones = read_area_and_zones(_get(data, "area", ""), _get(data, "no_fly_zones", ""),
                                          lambda v, where: _pt(v, 2, where))  # type: ignore[arg-type,return-value]
    drones_raw = _get(data, "drones", "")
    if not isinstance(drones_raw, list) or not drones_raw:
        raise FileFormatError("drones must be a non-empty list")
    drones = []
    seen: set[int] = set()
    for k, d in enumerate(drones_raw):
        where = f"drones[{k}]"
        did = _get(d, "id", where)
        if isinstance(did, bool) or not isinstance(did, int) or did < 0:
            raise FileFormatError(f"{where}.id must be a non-negative integer, got {did!r}")
        if did in seen:
            raise FileFormatError(f"{where}.id {did} is used twice")
        seen.add(did)
        wps = _get(d, "waypoints_m", where)
        times = _get(d, "times_s", where)
        presets = _get(d, "presets_m", where)
        if not isinstance(wps, list) or not isinstance(times, list) or not isinstance(presets, list):
            raise FileFormatError(f"{where}: waypoints_m, times_s and presets_m must be lists")
        wp = tuple(_pt(w, 3, f"{where}.waypoints_m[{t}]") for t, w in enumerate(wps))
        ts = tuple(_f(t, f"{where}.times_s[{m}]") for m, t in enumerate(times))
        if ts and ts[0] != 0.0:
            raise FileFormatError(f"{where}.times_s[0] must be 0 (the common mission start, when every drone "
                                  f"takes off), got {ts[0]}")
        if any(b < a for a, b in zip(ts, ts[1:], strict=False)):
            raise FileFormatError(f"{where}.times_s must be non-decreasing")
        pr = tuple(None if p is None else _pt(p, 2, f"{where}.presets_m[{t}]") for t, p in enumerate(presets))
        drones.append(DroneTrajectory(did, _pt(_get(d, "pad_m", where), 2, f"{where}.pad_m"), wp, ts, pr))
    metrics = None
    m = data.get("metrics")
    if isinstance(m, dict) and all(k in m for k in _METRIC_KEYS):
        metrics = Metrics(**{k: (float("nan") if m[k] is None else m[k]) for k in _METRIC_KEYS},
                          extra={k: v for k, v in m.items() if k not in _METRIC_KEYS})
    known = {"scenario", "method", "origin", "city", "limits", "area", "no_fly_zones", "drones", "metrics", "flight",
             "footprints"}
    flight = None if data.get("flight") is None else _flight_from_json(data["flight"], {d.id for d in drones})
    footprints = _footprints_from_json(data.get("footprints", []))
    return Plan(
        scenario=str(data.get("scenario", "")),
        method=str(data.get("method", "")),
        origin=origin,
        cell_m=cell_m,
        heights_m=heights,
        limits=limits,
        speed_mps=speed,
        area_m=(a0, a1),
        no_fly_zones=zones,
        drones=tuple(drones),
        metrics=metrics,
        extra={k: v for k, v in data.items() if k not in known},
        flight=flight,
        footprints=footprints,
    )


def _footprints_from_json(raw: Any) -> tuple[Footprint, ...]:
    """The `footprints` field: simple polygons (holes inside), heights within 0..MAX_Z_M, bottom below roof."""
    if not isinstance(raw, list):
        raise FileFormatError("footprints must be a list")
    out = []
    for k, f in enumerate(raw):
        w = f"footprints[{k}]"
        ext_raw, holes_raw = _get(f, "exterior_m", w), f.get("holes_m", [])
        if not isinstance(ext_raw, list) or not isinstance(holes_raw, list):
            raise FileFormatError(f"{w}: exterior_m and holes_m must be lists")
        ext = tuple(_pt(p, 2, f"{w}.exterior_m[{m}]") for m, p in enumerate(ext_raw))
        problem = polygon_problem(ext)  # type: ignore[arg-type]
        if problem:
            raise FileFormatError(f"{w}.exterior_m {problem}")
        holes = []
        for r, ring in enumerate(holes_raw):
            if not isinstance(ring, list):
                raise FileFormatError(f"{w}.holes_m[{r}] must be a list of [x, y]")
            hole = tuple(_pt(p, 2, f"{w}.holes_m[{r}][{m}]") for m, p in enumerate(ring))
            problem = polygon_problem(hole)  # type: ignore[arg-type]
            if problem:
                raise FileFormatError(f"{w}.holes_m[{r}] {problem}")
            holes.append(hole)
        height = _f(_get(f, "height_m", w), f"{w}.height_m")
        low = _f(f.get("min_height_m", 0.0), f"{w}.min_height_m")
        if not 0 <= low < height <= MAX_Z_M:
            raise FileFormatError(f"{w}: min_height_m {low} and height_m {height} must satisfy 0 <= min < height <= "
                                  f"{MAX_Z_M:g}")
        fp = Footprint(ext, tuple(holes), height, low, str(f.get("source", "")))  # type: ignore[arg-type]
        if not fp.polygon().is_valid:
            raise FileFormatError(f"{w}: the holes must lie inside the outline and apart from each other")
        out.append(fp)
    return tuple(out)


def _flight_from_json(raw: Any, drone_ids: set[int]) -> FlightPlan:
    where = "flight"
    if not isinstance(raw, dict):
        raise FileFormatError("flight must be an object")
    motion = _get(raw, "motion", where)
    if not isinstance(motion, dict):
        raise FileFormatError("flight.motion must be an object of numbers")
    motion_f = {str(k): _f(v, f"flight.motion.{k}") for k, v in motion.items()}
    drones_raw = _get(raw, "drones", where)
    if not isinstance(drones_raw, list):
        raise FileFormatError("flight.drones must be a list")
    drones = []
    for k, d in enumerate(drones_raw):
        w = f"flight.drones[{k}]"
        did = _get(d, "id", w)
        if isinstance(did, bool) or not isinstance(did, int) or did not in drone_ids:
            raise FileFormatError(f"{w}.id {did!r} is not a drone of the plan")

        def nums(key: str, w: str = w, d: Any = d) -> tuple[float, ...]:
            vals = _get(d, key, w)
            if not isinstance(vals, list):
                raise FileFormatError(f"{w}.{key} must be a list of numbers")
            return tuple(_f(v, f"{w}.{key}[{m}]") for m, v in enumerate(vals))

        def pts(key: str, w: str = w, d: Any = d) -> tuple[Point3, ...]:
            vals = _get(d, key, w)
            if not isinstance(vals, list):
                raise FileFormatError(f"{w}.{key} must be a list of [x, y, z]")
            return tuple(_pt(p, 3, f"{w}.{key}[{m}]") for m, p in enumerate(vals))  # type: ignore[misc]

        cap = d.get("capture")
        if cap is not None and not (isinstance(cap, list) and len(cap) == 2
                                    and all(isinstance(c, int) and not isinstance(c, bool) for c in cap)):
            raise FileFormatError(f"{w}.capture must be null or [first, last] waypoint indices, got {cap!r}")
        times = nums("track_times_s")
        if any(b < a for a, b in zip(times, times[1:], strict=False)):
            raise FileFormatError(f"{w}.track_times_s must be non-decreasing")
        drones.append(DroneFlight(
            id=did, takeoff_alt_m=_f(_get(d, "takeoff_alt_m", w), f"{w}.takeoff_alt_m"), waypoints_m=pts("waypoints_m"),
            holds_s=nums("holds_s"), cruise_mps=_f(_get(d, "cruise_mps", w), f"{w}.cruise_mps"),
            capture=None if cap is None else (cap[0], cap[1]), reach_s=nums("reach_s"),
            land_start_s=_f(_get(d, "land_start_s", w), f"{w}.land_start_s"),
            touchdown_s=_f(_get(d, "touchdown_s", w), f"{w}.touchdown_s"),
            disarm_s=_f(_get(d, "disarm_s", w), f"{w}.disarm_s"), track_times_s=times, track_m=pts("track_m")))
    if sorted(d.id for d in drones) != sorted(drone_ids):
        raise FileFormatError(f"flight.drones must hold one entry per drone of the plan ({sorted(drone_ids)})")
    viol = raw.get("violations", [])
    if not isinstance(viol, list):
        raise FileFormatError("flight.violations must be a list of strings")
    verified = raw.get("verified")
    if not isinstance(verified, bool):
        raise FileFormatError(f"flight.verified must be true or false, got {verified!r}")
    sep, clear = raw.get("min_separation_m"), raw.get("min_clearance_m")
    tolerance = _f(raw.get("start_tolerance_s", 0.0), "flight.start_tolerance_s")
    if not 0 <= tolerance <= 60:
        raise FileFormatError(f"flight.start_tolerance_s must be 0-60 s, got {tolerance}")
    return FlightPlan(firmware=str(_get(raw, "firmware", where)), model=str(_get(raw, "model", where)),
                      motion=motion_f, drones=tuple(drones), verified=verified,
                      min_separation_m=math.inf if sep is None else _f(sep, "flight.min_separation_m"),
                      min_clearance_m=math.inf if clear is None else _f(clear, "flight.min_clearance_m"),
                      violations=tuple(str(v) for v in viol), start_tolerance_s=tolerance)
