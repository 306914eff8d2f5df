"""Scenario files (TOML): the city, the area, the fleet and the limits, validated once when loaded.

Every key is checked: an unknown key, a wrong type, NaN, or an inconsistent value raises ScenarioError
naming the key (``fleet.drones``, ``limits.altitude_min_m`` ...).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shapely.geometry import Polygon as _ShapelyPolygon
from shapely.validation import explain_validity

from gcs_planner.errors import ScenarioError
from gcs_planner.geo import Origin
from gcs_planner.world.footprints import Footprint

Point2 = tuple[float, float]
Polygon = tuple[Point2, ...]


@dataclass(frozen=True)
class CitySpec:
    """How to make the city: generated (size, density, heights, seed), read from a heights CSV, or rasterised from
    building footprints (GeoJSON map data, `footprints`)."""

    size_cells: int
    cell_m: float
    density: float = 0.25
    height_min_m: float = 10.0
    height_max_m: float = 50.0
    footprint_min_cells: int = 2
    footprint_max_cells: int = 6
    seed: int = 0
    heights_csv: Path | None = None
    footprints: tuple[Footprint, ...] | None = None

    @property
    def size_m(self) -> float:
        return self.size_cells * self.cell_m


@dataclass(frozen=True)
class FleetSpec:
    drones: int
    waypoints: int
    speed_mps: float
    pads: tuple[Point2, ...] | None = None


@dataclass(frozen=True)
class Limits:
    altitude_min_m: float
    altitude_max_m: float
    clearance_m: float
    separation_m: float
    deviation_m: float
    max_path_m: float | None = None

    def to_json(self, speed_mps: float) -> dict[str, Any]:
        return {
            "altitude_min_m": self.altitude_min_m,
            "altitude_max_m": self.altitude_max_m,
            "clearance_m": self.clearance_m,
            "separation_m": self.separation_m,
            "deviation_m": self.deviation_m,
            "max_path_m": self.max_path_m,
            "speed_mps": speed_mps,
        }


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Local frame: x east, y north, z up, metres from `origin`."""

    name: str
    origin: Origin
    city: CitySpec
    margin_m: float
    fleet: FleetSpec
    limits: Limits
    no_fly_zones: tuple[Polygon, ...] = ()
    fov_deg: float = 20.0
    area_box_m: tuple[Point2, Point2] | None = None  # map data with an area: the operating area's box

    @property
    def area_m(self) -> tuple[Point2, Point2]:
        """Operating area (and inclusion fence): the city square widened by the margin on every side (or the map's
        area box)."""
        if self.area_box_m is not None:
            return self.area_box_m
        s = self.city.size_m
        return ((-self.margin_m, -self.margin_m), (s + self.margin_m, s + self.margin_m))


# --- parsing -------------------------------------------------------------------------------------------

_SECTIONS: dict[str, set[str]] = {
    "origin": {"lat", "lon", "alt_amsl_m"},
    "city": {
        "size_cells", "cell_m", "density", "height_min_m", "height_max_m",
        "footprint_min_cells", "footprint_max_cells", "seed", "heights_csv",
    },
    "area": {"margin_m"},
    "fleet": {"drones", "waypoints", "speed_mps", "pads"},
    "limits": {"altitude_min_m", "altitude_max_m", "clearance_m", "separation_m", "deviation_m", "max_path_m"},
    "camera": {"fov_deg"},
    "map": {"buildings", "no_fly_zones", "pads", "area", "features", "cell_m", "storey_m", "size_cells"},
}
_TOP = {"name", "no_fly_zones", *_SECTIONS}


# Ranges every reader enforces (scenario, fleet.json, trajectories.json): beyond them no vehicle flies, and the
# verifier's and encoder's arithmetic (cells per clearance radius, degrees * 1e7 in int32) stops being sound.
MAX_XY_M = 1e6  # |x|, |y| of any point, m from the origin
MIN_Z_M, MAX_Z_M = -1e4, 1e5  # waypoint z and altitude limits, m
MAX_DISTANCE_LIMIT_M = 1e4  # clearance_m, separation_m, deviation_m
MAX_PATH_LIMIT_M = 1e8
CELL_M_MIN, CELL_M_MAX = 1e-3, 1e4
MAX_SPEED_MPS = 1e3


def limits_problem(limits: Limits, speed_mps: float | None = None, speed_key: str = "limits.speed_mps") -> str | None:
    """The first limit outside its range ("limits.clearance_m must be within 0..10000 m, got -1.0"), or None."""
    if not 0.0 < limits.altitude_min_m < limits.altitude_max_m <= MAX_Z_M:
        return (f"limits.altitude_min_m ({limits.altitude_min_m}) and limits.altitude_max_m "
                f"({limits.altitude_max_m}) must satisfy 0 < min < max <= {MAX_Z_M:g} m")
    for key in ("clearance_m", "separation_m", "deviation_m"):
        v = getattr(limits, key)
        if not 0.0 <= v <= MAX_DISTANCE_LIMIT_M:
            return f"limits.{key} must be within 0..{MAX_DISTANCE_LIMIT_M:g} m, got {v}"
    if limits.max_path_m is not None and not 0.0 < limits.max_path_m <= MAX_PATH_LIMIT_M:
        return f"limits.max_path_m must be within (0, {MAX_PATH_LIMIT_M:g}] m, got {limits.max_path_m}"
    if speed_mps is not None and not 0.0 < speed_mps <= MAX_SPEED_MPS:
        return f"{speed_key} must be within (0, {MAX_SPEED_MPS:g}] m/s, got {speed_mps}"
    return None


def xy_problem(point: tuple[float, ...]) -> str | None:
    """Why a local point (x, y[, z]) is too far off to fly (|x|, |y| <= MAX_XY_M, z in MIN_Z_M..MAX_Z_M)."""
    if max(abs(point[0]), abs(point[1])) > MAX_XY_M:
        return f"({point[0]:g}, {point[1]:g}) is more than {MAX_XY_M:g} m from the origin"
    if len(point) > 2 and not MIN_Z_M <= point[2] <= MAX_Z_M:
        return f"z {point[2]:g} m is outside {MIN_Z_M:g}..{MAX_Z_M:g} m"
    return None


def altitude_problem(alt_amsl_m: float) -> str | None:
    if not MIN_Z_M <= alt_amsl_m <= MAX_Z_M:
        return f"{alt_amsl_m:g} m is outside {MIN_Z_M:g}..{MAX_Z_M:g} m"
    return None


def cell_problem(cell_m: float, key: str = "city.cell_m") -> str | None:
    if not CELL_M_MIN <= cell_m <= CELL_M_MAX:
        return f"{key} must be within {CELL_M_MIN:g}..{CELL_M_MAX:g} m, got {cell_m}"
    return None


def polygon_problem(points: tuple[Point2, ...]) -> str | None:
    """Why `points` is not a simple polygon with area (self-intersecting "bowtie", collinear, repeated
    vertices only), or None. Every reader refuses such a zone: the fence, the checks and the verifier would
    each read it differently."""
    if len(points) < 3:
        return f"has {len(points)} vertices; a polygon needs at least 3"
    poly = _ShapelyPolygon(points)
    if not poly.is_valid:
        return f"is not a simple polygon ({explain_validity(poly)}); list its vertices in order around it"
    if poly.area <= 0.0:
        return "has no area"
    return None


def _is_finite(v: float) -> bool:
    """math.isfinite, but False (not OverflowError) for an integer beyond float range (JSON/TOML allow them)."""
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def _num(table: dict[str, Any], section: str, key: str, default: float | None = None, *,
         required: bool = True) -> float:
    full = f"{section}.{key}"
    if key not in table:
        if default is not None or not required:
            return default  # type: ignore[return-value]
        raise ScenarioError(f"scenario: missing key {full}")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"scenario: {full} must be a number, got {value!r}")
    if not _is_finite(value):
        raise ScenarioError(f"scenario: {full} must be finite, got {value!r}")
    return float(value)


def _int(table: dict[str, Any], section: str, key: str, default: int | None = None) -> int:
    full = f"{section}.{key}"
    if key not in table:
        if default is not None:
            return default
        raise ScenarioError(f"scenario: missing key {full}")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(f"scenario: {full} must be an integer, got {value!r}")
    return value


def _points(value: Any, key: str) -> tuple[Point2, ...]:
    if not isinstance(value, list):
        raise ScenarioError(f"scenario: {key} must be a list of [x, y] points, got {value!r}")
    out = []
    for k, p in enumerate(value):
        if (not isinstance(p, list) or len(p) != 2
                or any(isinstance(c, bool) or not isinstance(c, int | float) or not _is_finite(c) for c in p)):
            raise ScenarioError(f"scenario: {key}[{k}] must be [x, y] with finite numbers, got {p!r}")
        far = xy_problem((float(p[0]), float(p[1])))
        if far:
            raise ScenarioError(f"scenario: {key}[{k}] {far}")
        out.append((float(p[0]), float(p[1])))
    return tuple(out)


def parse_scenario(data: dict[str, Any], base_dir: Path | None = None) -> Scenario:
    """Validate a decoded TOML document into a Scenario; `base_dir` resolves a relative heights_csv."""
    for key in data:
        if key not in _TOP:
            raise ScenarioError(f"scenario: unknown key {key!r} (known: {', '.join(sorted(_TOP))})")
    for section, keys in _SECTIONS.items():
        table = data.get(section, {})
        if not isinstance(table, dict):
            raise ScenarioError(f"scenario: [{section}] must be a table")
        for key in table:
            if key not in keys:
                raise ScenarioError(f"scenario: unknown key {section}.{key} (known: {', '.join(sorted(keys))})")
    has_map = "map" in data
    if has_map and "city" in data:
        raise ScenarioError("scenario: [city] and [map] cannot both describe the buildings; keep one")
    for section in ("origin", "map" if has_map else "city", "fleet", "limits"):
        if section not in data:
            raise ScenarioError(f"scenario: missing section [{section}]")

    name = data.get("name", "scenario")
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"scenario: name must be a non-empty string, got {name!r}")

    o = data["origin"]
    if has_map and "lat" not in o and "lon" not in o:  # the map data places the origin (its south-west corner)
        origin = Origin(0.0, 0.0, _num(o, "origin", "alt_amsl_m"))
    else:
        origin = Origin(_num(o, "origin", "lat"), _num(o, "origin", "lon"), _num(o, "origin", "alt_amsl_m"))
    if not -90.0 <= origin.lat_deg <= 90.0:
        raise ScenarioError(f"scenario: origin.lat {origin.lat_deg} is outside -90..90")
    if not -180.0 <= origin.lon_deg <= 180.0:
        raise ScenarioError(f"scenario: origin.lon {origin.lon_deg} is outside -180..180")
    if altitude_problem(origin.alt_amsl_m):
        raise ScenarioError(f"scenario: origin.alt_amsl_m {altitude_problem(origin.alt_amsl_m)}")

    area = data.get("area", {})
    margin_m = _num(area, "area", "margin_m", 10.0)
    if margin_m < 0:
        raise ScenarioError(f"scenario: area.margin_m must be >= 0, got {margin_m}")
    map_data = None
    if has_map:
        map_data = _parse_map(data["map"], None if "lat" not in o and "lon" not in o else origin, origin.alt_amsl_m,
                              margin_m, base_dir)
        origin = map_data.origin
        if map_data.area_m is not None:
            if "margin_m" in area:
                raise ScenarioError("scenario: area.margin_m cannot be combined with map.area (the area file is "
                                    "the operating area)")
            margin_m = 0.0
        city = _map_city(map_data)
    else:
        city = _parse_city(data["city"], base_dir)
    if city.size_m + margin_m > MAX_XY_M:
        raise ScenarioError(f"scenario: the operating area (city.size_cells x city.cell_m = {city.size_m:g} m, plus "
                            f"area.margin_m {margin_m:g}) reaches more than {MAX_XY_M:g} m from the origin")

    lim = data["limits"]
    limits = Limits(
        altitude_min_m=_num(lim, "limits", "altitude_min_m"),
        altitude_max_m=_num(lim, "limits", "altitude_max_m"),
        clearance_m=_num(lim, "limits", "clearance_m"),
        separation_m=_num(lim, "limits", "separation_m"),
        deviation_m=_num(lim, "limits", "deviation_m"),
        max_path_m=_num(lim, "limits", "max_path_m", required=False),
    )
    if limits.altitude_min_m <= 0:
        raise ScenarioError(f"scenario: limits.altitude_min_m must be > 0, got {limits.altitude_min_m}")
    if limits.altitude_min_m >= limits.altitude_max_m:
        raise ScenarioError(
            f"scenario: limits.altitude_min_m ({limits.altitude_min_m}) must be below "
            f"limits.altitude_max_m ({limits.altitude_max_m})")
    for key in ("clearance_m", "separation_m", "deviation_m"):
        if getattr(limits, key) < 0:
            raise ScenarioError(f"scenario: limits.{key} must be >= 0, got {getattr(limits, key)}")
    if limits.max_path_m is not None and limits.max_path_m <= 0:
        raise ScenarioError(f"scenario: limits.max_path_m must be > 0, got {limits.max_path_m}")
    problem = limits_problem(limits)
    if problem:
        raise ScenarioError(f"scenario: {problem}")

    f = data["fleet"]
    drones = _int(f, "fleet", "drones")
    waypoints = _int(f, "fleet", "waypoints")
    speed = _num(f, "fleet", "speed_mps")
    if drones < 1:
        raise ScenarioError(f"scenario: fleet.drones must be >= 1, got {drones}")
    if waypoints < 2:
        raise ScenarioError(f"scenario: fleet.waypoints must be >= 2, got {waypoints}")
    if speed <= 0:
        raise ScenarioError(f"scenario: fleet.speed_mps must be > 0, got {speed}")
    problem = limits_problem(limits, speed, "fleet.speed_mps")
    if problem:
        raise ScenarioError(f"scenario: {problem}")
    pads = _points(f["pads"], "fleet.pads") if "pads" in f else None
    if map_data is not None and map_data.pads_m:
        if pads is not None:
            raise ScenarioError("scenario: pads come from map.pads (or kind = \"pad\" features) or from fleet.pads, "
                                "not both")
        pads = map_data.pads_m
    if map_data is not None and map_data.area_m is not None and pads is None:
        raise ScenarioError("scenario: map.area needs pads (map.pads or fleet.pads): default pads sit in a margin "
                            "around the grid, and the area file leaves none")
    (ax0, ay0), (ax1, ay1) = ((-margin_m, -margin_m), (city.size_m + margin_m, city.size_m + margin_m))
    if map_data is not None and map_data.area_m is not None:
        (ax0, ay0), (ax1, ay1) = map_data.area_m
    if pads is not None:
        if len(pads) < drones:
            raise ScenarioError(f"scenario: fleet.pads has {len(pads)} pads for {drones} drones (fleet.drones)")
        for k, (x, y) in enumerate(pads):
            if not (ax0 <= x <= ax1 and ay0 <= y <= ay1):
                raise ScenarioError(f"scenario: fleet.pads[{k}] ({x}, {y}) is outside the operating area")
        for a in range(len(pads)):
            for b in range(a + 1, len(pads)):
                d = math.dist(pads[a], pads[b])
                if d < limits.separation_m:
                    raise ScenarioError(
                        f"scenario: fleet.pads[{a}] and fleet.pads[{b}] are {d:.2f} m apart, "
                        f"closer than limits.separation_m {limits.separation_m}")
    fleet = FleetSpec(drones, waypoints, speed, pads)

    nfz_raw = data.get("no_fly_zones", [])
    if not isinstance(nfz_raw, list):
        raise ScenarioError("scenario: no_fly_zones must be an array of tables ([[no_fly_zones]])")
    zones = []
    for k, zone in enumerate(nfz_raw):
        if not isinstance(zone, dict) or set(zone) != {"polygon"}:
            raise ScenarioError(f"scenario: no_fly_zones[{k}] must be a table with exactly the key 'polygon'")
        poly = _points(zone["polygon"], f"no_fly_zones[{k}].polygon")
        problem = polygon_problem(poly)
        if problem:
            raise ScenarioError(f"scenario: no_fly_zones[{k}].polygon {problem}")
        zones.append(poly)
    if map_data is not None:
        zones += [*map_data.no_fly_zones_m, *map_data.outside_zones_m]

    cam = data.get("camera", {})
    fov = _num(cam, "camera", "fov_deg", 20.0)
    if not 0 < fov < 180:
        raise ScenarioError(f"scenario: camera.fov_deg must be in (0, 180), got {fov}")

    return Scenario(name, origin, city, margin_m, fleet, limits, tuple(zones), fov,
                    map_data.area_m if map_data is not None else None)


def _parse_map(m: dict[str, Any], origin: Origin | None, alt_amsl_m: float, margin_m: float,
               base_dir: Path | None) -> Any:
    """[map]: the GeoJSON files (gcs_planner.world.geojson), read and checked into a MapData."""
    from gcs_planner.world.geojson import DEFAULT_STOREY_M, FILE_KEYS, MapSpec, read_map

    files = []
    for key in (*FILE_KEYS, "features"):
        if key not in m:
            continue
        name = m[key]
        if not isinstance(name, str) or not name:
            raise ScenarioError(f"scenario: map.{key} must be a file name, got {name!r}")
        path = Path(name)
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        files.append((FILE_KEYS.get(key), path, key))
    if not files:
        raise ScenarioError(f"scenario: [map] names no file (keys: {', '.join((*FILE_KEYS, 'features'))})")
    cell_m = _num(m, "map", "cell_m")
    storey_m = _num(m, "map", "storey_m", DEFAULT_STOREY_M)
    if not 0 < storey_m <= 100:
        raise ScenarioError(f"scenario: map.storey_m must be within (0, 100] m, got {storey_m}")
    size = _int(m, "map", "size_cells") if "size_cells" in m else None
    if size is not None and size < 2:
        raise ScenarioError(f"scenario: map.size_cells must be >= 2, got {size}")
    if origin is not None and not (-90.0 <= origin.lat_deg <= 90.0 and -180.0 <= origin.lon_deg <= 180.0):
        raise ScenarioError(f"scenario: origin ({origin.lat_deg}, {origin.lon_deg}) is outside lat/lon range")
    spec = MapSpec(tuple(files), cell_m, storey_m, size)
    return read_map(spec, None if origin is None else (origin.lat_deg, origin.lon_deg), alt_amsl_m, margin_m)


def _map_city(map_data: Any) -> CitySpec:
    hs = [f.height_m for f in map_data.footprints] or [0.0]
    return CitySpec(size_cells=map_data.size_cells, cell_m=map_data.cell_m, density=0.0, height_min_m=min(hs),
                    height_max_m=max(hs), footprints=map_data.footprints)


def _parse_city(c: dict[str, Any], base_dir: Path | None) -> CitySpec:
    if "heights_csv" in c:
        csv = c["heights_csv"]
        if not isinstance(csv, str) or not csv:
            raise ScenarioError(f"scenario: city.heights_csv must be a file name, got {csv!r}")
        for key in ("size_cells", "density", "height_min_m", "height_max_m", "footprint_min_cells",
                    "footprint_max_cells", "seed"):
            if key in c:
                raise ScenarioError(f"scenario: city.{key} cannot be combined with city.heights_csv")
        path = Path(csv)
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        cell_m = _num(c, "city", "cell_m")
        if cell_problem(cell_m):
            raise ScenarioError(f"scenario: {cell_problem(cell_m)}")
        from gcs_planner.world.city import read_heights_csv  # the CSV decides size_cells

        heights = read_heights_csv(path)
        return CitySpec(size_cells=heights.shape[0], cell_m=cell_m, density=0.0,
                        height_min_m=float(heights.min()), height_max_m=float(heights.max()), heights_csv=path)
    spec = CitySpec(
        size_cells=_int(c, "city", "size_cells"),
        cell_m=_num(c, "city", "cell_m"),
        density=_num(c, "city", "density"),
        height_min_m=_num(c, "city", "height_min_m"),
        height_max_m=_num(c, "city", "height_max_m"),
        footprint_min_cells=_int(c, "city", "footprint_min_cells", 2),
        footprint_max_cells=_int(c, "city", "footprint_max_cells", 6),
        seed=_int(c, "city", "seed", 0),
    )
    if spec.size_cells < 2:
        raise ScenarioError(f"scenario: city.size_cells must be >= 2, got {spec.size_cells}")
    if cell_problem(spec.cell_m):
        raise ScenarioError(f"scenario: {cell_problem(spec.cell_m)}")
    if not 0.0 <= spec.density <= 1.0:
        raise ScenarioError(f"scenario: city.density must be within 0..1, got {spec.density}")
    if spec.height_min_m < 0 or spec.height_min_m > spec.height_max_m:
        raise ScenarioError(
            f"scenario: city.height_min_m ({spec.height_min_m}) must be >= 0 and <= city.height_max_m "
            f"({spec.height_max_m})")
    if not 1 <= spec.footprint_min_cells <= spec.footprint_max_cells <= spec.size_cells:
        raise ScenarioError(
            f"scenario: city.footprint_min_cells ({spec.footprint_min_cells}) and city.footprint_max_cells "
            f"({spec.footprint_max_cells}) must satisfy 1 <= min <= max <= city.size_cells")
    return spec


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"scenario: cannot read {path}: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (ValueError, RecursionError) as exc:  # TOMLDecodeError, UnicodeDecodeError, too deep / too long ints
        raise ScenarioError(f"scenario: {path} is not valid TOML: {exc}") from None
    try:
        return parse_scenario(data, path.parent)
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
