"""The plan everyone reads: `trajectories.json`, one trajectory per drone, pad to pad.

Format (keys exactly; more are fine)::

    {"scenario", "method", "origin": {"lat", "lon", "alt_amsl_m"},
     "city": {"cell_m", "heights_m": [[...]]},          # heights_m[i][j] = cell (i, j), i = x index
     "limits": {altitude_min_m, altitude_max_m, clearance_m, separation_m, deviation_m, max_path_m, speed_mps},
     "area": [[x_min, y_min], [x_max, y_max]], "no_fly_zones": [[[x, y], ...]],
     "drones": [{"id", "pad_m": [x, y], "waypoints_m": [[x, y, z], ...], "times_s": [...],
                 "presets_m": [[x, y] or null per waypoint]}],
     "metrics": {path_length_m, smoothness, coverage_m2, coverage_fraction, paper_coverage_m2,
                 solve_time_s, iterations, verified, min_clearance_m, min_separation_m}}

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
    known = {"scenario", "method", "origin", "city", "limits", "area", "no_fly_zones", "drones", "metrics"}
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
    )
