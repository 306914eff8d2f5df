"""Map data in GeoJSON (RFC 7946): building footprints with heights, no-fly zones, pads and the operating area.

Positions are WGS84 [longitude, latitude] (a third number, an altitude, is ignored: heights come from the
properties, in metres above the flat ground). A scenario's ``[map]`` names one file per kind (``buildings``,
``no_fly_zones``, ``pads``, ``area``) and/or one FeatureCollection (``features``) whose features say their kind in
``properties.kind``. Everything is checked once, and a refusal names the file, the feature index and the
property (``map.buildings b.geojson: features[3].properties.height -4 is negative ...``).

The local frame (x east, y north, metres, gcs_planner.geo) has its origin at ``[origin]`` when it gives lat / lon,
else at the south-west corner of the buildings and the area; the grid square starts at the origin and covers them.
See docs/formats.md, "GeoJSON map data", for the properties read and the limits.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LinearRing, Point, Polygon
from shapely.validation import explain_validity

from gcs_planner.errors import ScenarioError
from gcs_planner.geo import Origin, lonlat_to_xy, xy_to_lonlat
from gcs_planner.world.floors import building_boxes
from gcs_planner.world.footprints import Footprint, footprints_extent_m
from gcs_planner.world.scenario import MAX_XY_M, MAX_Z_M, cell_problem, polygon_problem

Point2 = tuple[float, float]

KINDS = ("building", "no_fly_zone", "pad", "area")
FILE_KEYS = {"buildings": "building", "no_fly_zones": "no_fly_zone", "pads": "pad", "area": "area"}
MAX_FILE_BYTES = 64 * 1024 * 1024  # one map file; a district's OSM export is a few MB
MAX_FEATURES = 50_000  # features per file
MAX_GRID_CELLS = 1000  # grid side, cells: what the planner's rasters take (a 1000 x 1000 grid)
DEFAULT_STOREY_M = 3.0  # building:levels x this when a building has no height
EXPORT_INSET_M = 1e-3  # export_city_geojson draws each box this much inside its cells (see there)
_GEOMETRIES = {"building": ("Polygon", "MultiPolygon"), "no_fly_zone": ("Polygon", "MultiPolygon"),
               "pad": ("Point",), "area": ("Polygon",)}
_THIN_M = 1e-6  # a strip of the grid outside the area thinner than this is not made a zone


@dataclass(frozen=True)
class MapSpec:
    """What a scenario's [map] names: (kind or None for a mixed FeatureCollection, file, scenario key) per file."""

    files: tuple[tuple[str | None, Path, str], ...]
    cell_m: float
    storey_m: float = DEFAULT_STOREY_M
    size_cells: int | None = None


@dataclass(frozen=True)
class MapData:
    """The map in the local frame, checked: grid, footprints, zones (holes filled), pads, operating area.

    `area_m` is the operating area's box; with an area file, `outside_zones_m` are the strips of it outside the
    area rectangle (the grid is a square, the area need not be), made no-fly zones."""

    origin: Origin
    size_cells: int
    cell_m: float
    footprints: tuple[Footprint, ...]
    no_fly_zones_m: tuple[tuple[Point2, ...], ...]
    pads_m: tuple[Point2, ...]
    area_m: tuple[Point2, Point2] | None
    outside_zones_m: tuple[tuple[Point2, ...], ...] = ()


@dataclass(frozen=True)
class _Feature:
    kind: str
    where: str  # "map.buildings /x/b.geojson: features[3]"
    source: str  # "b.geojson features[3]"
    geometry: str
    coords: Any  # Polygon: [ring][pos][2]; MultiPolygon: [poly][ring][pos][2]; Point: [2] (lon, lat)
    properties: dict[str, Any]


# --- reading the files ----------------------------------------------------------------------------------

def _load(path: Path, key: str, kind: str | None) -> list[_Feature]:
    head = f"map.{key} {path}"
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise ScenarioError(f"{head}: cannot read: {exc.strerror or exc}") from None
    if size == 0:
        raise ScenarioError(f"{head}: the file is empty (a GeoJSON FeatureCollection is expected)")
    if size > MAX_FILE_BYTES:
        raise ScenarioError(f"{head}: {size:,} bytes, more than the {MAX_FILE_BYTES:,} bytes a map file may be; cut "
                            "the map to the district")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioError(f"{head}: cannot read: {exc.strerror or exc}") from None
    except (ValueError, RecursionError) as exc:
        raise ScenarioError(f"{head}: not valid JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        raise ScenarioError(f"{head}: must be a GeoJSON FeatureCollection (\"type\": \"FeatureCollection\")")
    if "crs" in data:
        raise ScenarioError(f"{head}: has a 'crs' member: RFC 7946 GeoJSON is WGS84 longitude/latitude only; "
                            "export it as EPSG:4326 without 'crs'")
    feats = data.get("features")
    if not isinstance(feats, list):
        raise ScenarioError(f"{head}: 'features' must be a list")
    if not feats:
        raise ScenarioError(f"{head}: has no features")
    if len(feats) > MAX_FEATURES:
        raise ScenarioError(f"{head}: {len(feats)} features, more than the {MAX_FEATURES} a map file may hold; cut "
                            "the map to the district")
    return [_feature(f, f"{head}: features[{k}]", f"{path.name} features[{k}]", kind) for k, f in enumerate(feats)]


def _feature(f: Any, where: str, source: str, kind: str | None) -> _Feature:
    if not isinstance(f, dict) or f.get("type") != "Feature":
        raise ScenarioError(f"{where} must be a GeoJSON Feature")
    if "crs" in f:
        raise ScenarioError(f"{where}: has a 'crs' member: RFC 7946 GeoJSON is WGS84 longitude/latitude only")
    props = f.get("properties") or {}
    if not isinstance(props, dict):
        raise ScenarioError(f"{where}.properties must be an object or null")
    own = props.get("kind")
    if kind is None:
        if own not in KINDS:
            raise ScenarioError(f"{where}.properties.kind must be one of {', '.join(KINDS)}, got {own!r:.60}")
        kind = own
    elif own is not None and own != kind:
        raise ScenarioError(f"{where}.properties.kind is {own!r:.60} in a file of {kind} features")
    geom = f.get("geometry")
    if not isinstance(geom, dict) or "coordinates" not in geom:
        raise ScenarioError(f"{where}.geometry must be a geometry with coordinates, got {geom!r:.80}")
    gtype = geom.get("type")
    if gtype not in _GEOMETRIES[kind]:
        raise ScenarioError(f"{where}.geometry is a {gtype!r:.40}; a {kind} must be a {' or '.join(_GEOMETRIES[kind])}")
    at = f"{where}.geometry.coordinates"
    c = geom["coordinates"]
    if gtype == "Point":
        coords: Any = _position(c, at)
    elif gtype == "Polygon":
        coords = _polygon(c, at)
    else:
        if not isinstance(c, list) or not c:
            raise ScenarioError(f"{at} must be a non-empty list of polygons")
        coords = [_polygon(p, f"{at}[{k}]") for k, p in enumerate(c)]
    return _Feature(kind, where, source, gtype, coords, props)


def _is_finite(v: float) -> bool:
    """math.isfinite, but False (not OverflowError) for an integer beyond float range (JSON allows them)."""
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def _position(p: Any, at: str) -> tuple[float, float]:
    if (not isinstance(p, list) or len(p) not in (2, 3)
            or any(isinstance(v, bool) or not isinstance(v, int | float) or not _is_finite(v) for v in p)):
        raise ScenarioError(f"{at} must be a position [longitude, latitude] of finite numbers, got {p!r:.60}")
    lon, lat = float(p[0]), float(p[1])
    if not -90.0 <= lat <= 90.0:
        raise ScenarioError(f"{at} [{lon:g}, {lat:g}]: latitude {lat:g} is outside -90..90 (RFC 7946 positions are "
                            "[longitude, latitude]: are they swapped?)")
    if not -180.0 <= lon <= 180.0:
        raise ScenarioError(f"{at} [{lon:g}, {lat:g}]: longitude {lon:g} is outside -180..180")
    return lon, lat


def _polygon(rings: Any, at: str) -> list[list[tuple[float, float]]]:
    if not isinstance(rings, list) or not rings:
        raise ScenarioError(f"{at} must be a list of linear rings (the outline, then holes)")
    out = []
    for r, ring in enumerate(rings):
        if not isinstance(ring, list) or len(ring) < 4:
            raise ScenarioError(f"{at}[{r}] must be a closed ring of at least 4 positions, got {ring!r:.80}")
        pos = [_position(p, f"{at}[{r}][{m}]") for m, p in enumerate(ring)]
        if pos[0] != pos[-1]:
            raise ScenarioError(f"{at}[{r}] is not closed: RFC 7946 rings repeat their first position last")
        out.append(pos[:-1])
    return out


def _number(props: dict[str, Any], key: str, where: str) -> float | None:
    """A property in metres (or levels): a number, or a string such as "12", "12.5 m" (OSM exports write those)."""
    if key not in props or props[key] is None:
        return None
    v = props[key]
    if isinstance(v, str):
        text = v.strip().removesuffix("m").strip()
        try:
            v = float(text)
        except ValueError:
            raise ScenarioError(f"{where}.properties.{key} {props[key]!r:.40} is not a number") from None
    if isinstance(v, bool) or not isinstance(v, int | float) or not _is_finite(v):
        raise ScenarioError(f"{where}.properties.{key} must be a finite number, got {props[key]!r:.40}")
    return float(v)


def _heights(f: _Feature, storey_m: float) -> tuple[float, float]:
    """(roof, bottom) of a building feature, m above ground."""
    h = _number(f.properties, "height", f.where)
    if h is None:
        levels = _number(f.properties, "building:levels", f.where)
        if levels is None:
            raise ScenarioError(f"{f.where}.properties: no 'height' and no 'building:levels'; every building needs "
                                "its height (m above ground)")
        if levels <= 0:
            raise ScenarioError(f"{f.where}.properties.building:levels must be > 0, got {levels:g}")
        h, key = levels * storey_m, "building:levels"
    else:
        key = "height"
    if h < 0:
        raise ScenarioError(f"{f.where}.properties.{key} {h:g} is negative: heights are metres above the ground")
    if not 0 < h <= MAX_Z_M:
        raise ScenarioError(f"{f.where}.properties.{key} must give a height in (0, {MAX_Z_M:g}] m, got {h:g}")
    low = _number(f.properties, "min_height", f.where)
    if low is None:
        low = 0.0
    if not 0 <= low < h:
        raise ScenarioError(f"{f.where}.properties.min_height {low:g} must be >= 0 and below the roof ({h:g} m)")
    return h, low


# --- into the local frame ---------------------------------------------------------------------------------

def _lonlat(f: _Feature) -> np.ndarray:
    if f.geometry == "Point":
        return np.asarray([f.coords], float)
    polys = [f.coords] if f.geometry == "Polygon" else f.coords
    return np.asarray([p for poly in polys for ring in poly for p in ring], float)


def _local_rings(feats: list[_Feature], origin: Origin) -> dict[int, list[list[np.ndarray]]]:
    """id(feature) -> its polygons' rings in local metres, all converted in one call (a city's many features)."""
    polys_of = [[f.coords] if f.geometry == "Polygon" else f.coords for f in feats]
    rings = [np.asarray(ring, float) for polys in polys_of for poly in polys for ring in poly]
    if not rings:
        return {}
    ll = np.concatenate(rings)
    x, y = lonlat_to_xy(origin, ll[:, 0], ll[:, 1])
    xy = np.column_stack([x, y])
    out: dict[int, list[list[np.ndarray]]] = {}
    k = 0
    for f, polys in zip(feats, polys_of, strict=True):
        mine = []
        for poly in polys:
            rs = []
            for ring in poly:
                rs.append(xy[k:k + len(ring)])
                k += len(ring)
            mine.append(rs)
        out[id(f)] = mine
    return out


def _checked_polygons(f: _Feature, local: dict[int, list[list[np.ndarray]]]) -> list[Polygon]:
    """The feature's polygons in local metres; refused if a ring is not simple or the polygon is not valid."""
    out = []
    multi = f.geometry == "MultiPolygon"
    for p, rings in enumerate(local[id(f)]):
        at = f"{f.where}.geometry.coordinates" + (f"[{p}]" if multi else "")
        for r, ring in enumerate(rings):
            far = np.abs(ring).max()
            if far > MAX_XY_M:
                raise ScenarioError(f"{at}[{r}] lies {far / 1000:.0f} km from the origin, more than "
                                    f"{MAX_XY_M / 1000:g} km (are longitude and latitude swapped?)")
            if len(ring) < 3:
                raise ScenarioError(f"{at}[{r}] has {len(ring)} distinct positions; a ring needs at least 3")
            lr = LinearRing(ring)
            if not lr.is_simple or Polygon(ring).area <= 0:
                why = explain_validity(Polygon(ring)) if Polygon(ring).area > 0 else "no area"
                raise ScenarioError(f"{at}[{r}] is not a simple ring ({why}): a self-intersecting or collinear "
                                    "outline; list its positions in order around it")
        poly = Polygon(rings[0], rings[1:])
        if not poly.is_valid:
            raise ScenarioError(f"{at} is not a valid polygon ({explain_validity(poly)}): holes must lie inside the "
                                "outline and apart from each other")
        out.append(poly)
    return out


def _ring(coords: Any) -> tuple[Point2, ...]:
    return tuple((float(x), float(y)) for x, y in list(coords)[:-1])


def _area_box(poly: Polygon, where: str) -> tuple[float, float, float, float]:
    """The axis-aligned rectangle inside an area drawn as a rectangle (a longitude/latitude box is a slightly
    skewed one in metres); refused when the area is not a rectangle: the fence and the verifier use a box."""
    x0, y0, x1, y1 = poly.bounds
    bbox = shapely.box(x0, y0, x1, y1)
    d = math.ceil(bbox.exterior.hausdorff_distance(poly.exterior) * 1000 + 1e-6) / 1000  # mm, rounded up
    inner = shapely.box(x0 + d, y0 + d, x1 - d, y1 - d) if x1 - x0 > 2 * d and y1 - y0 > 2 * d else Polygon()
    if inner.is_empty or not poly.covers(inner) or inner.area < 0.98 * poly.area:
        raise ScenarioError(f"{where}.geometry: the area must be a rectangle (the fence and the verifier use a box); "
                            "draw the district's bounding rectangle and give the rest as no_fly_zones")
    return inner.bounds


def read_map(spec: MapSpec, origin_lat_lon: tuple[float, float] | None, alt_amsl_m: float,
             margin_m: float) -> MapData:
    """Read and check every file of `spec`; `origin_lat_lon` None: the origin comes from the data.

    `margin_m`: without an area file the operating area is the grid square widened by it (zones must lie in it).
    Raises ScenarioError naming the file, the feature and the property."""
    problem = cell_problem(spec.cell_m, "map.cell_m")
    if problem:
        raise ScenarioError(problem)
    feats: list[_Feature] = []
    for kind, path, key in spec.files:
        feats += _load(path, key, kind)
    by = {k: [f for f in feats if f.kind == k] for k in KINDS}
    if len(by["area"]) > 1:
        raise ScenarioError(f"{by['area'][1].where}: a second area (the operating area is one rectangle)")
    area_f = by["area"][0] if by["area"] else None
    heights = [_heights(f, spec.storey_m) for f in by["building"]]  # cheap checks before any geometry
    grid_feats = by["building"] + ([area_f] if area_f else [])
    if origin_lat_lon is None:
        if not grid_feats:
            raise ScenarioError("map: no buildings and no area to place the grid by; give [origin] lat and lon")
        ll = np.concatenate([_lonlat(f) for f in grid_feats])
        origin = Origin(float(ll[:, 1].min()), float(ll[:, 0].min()), alt_amsl_m)
        # the south-west corner in metres (a parallel curves south in the plane): move the origin onto it
        mx, my = _grid_corner(grid_feats, area_f, origin)
        lon0, lat0 = xy_to_lonlat(origin, np.array([mx]), np.array([my]))
        origin = Origin(float(lat0[0]), float(lon0[0]), alt_amsl_m)
    else:
        origin = Origin(origin_lat_lon[0], origin_lat_lon[1], alt_amsl_m)

    local = _local_rings([f for f in feats if f.kind != "pad"], origin)
    footprints: list[Footprint] = []
    for f, (h, low) in zip(by["building"], heights, strict=True):
        polys = _checked_polygons(f, local)
        for p, poly in enumerate(polys):
            name = f.source + (f" polygon {p}" if len(polys) > 1 else "")
            footprints.append(Footprint(_ring(poly.exterior.coords), tuple(_ring(r.coords) for r in poly.interiors),
                                        h, low, name))
    area_poly = _checked_polygons(area_f, local)[0] if area_f else None
    inner = _area_box(area_poly, area_f.where) if area_poly is not None and area_f else None

    # the grid: a square from the origin over the buildings and the area
    xs0, ys0, xs1, ys1 = [], [], [], []
    if footprints:
        b = footprints_extent_m(tuple(footprints))
        xs0.append(b[0]), ys0.append(b[1]), xs1.append(b[2]), ys1.append(b[3])
    if inner is not None:
        xs0.append(inner[0]), ys0.append(inner[1]), xs1.append(inner[2]), ys1.append(inner[3])
    cell = spec.cell_m
    if xs0 and min(min(xs0), min(ys0)) < -1e-6:
        who = next((fp.source for fp in footprints if min(min(p) for p in fp.exterior_m) < -1e-6), "the area")
        raise ScenarioError(f"map: {who} lies west or south of [origin] ({min(xs0):.2f}, {min(ys0):.2f} m); the grid "
                            "starts at the origin: put the origin at the map's south-west corner or leave lat / lon "
                            "out of [origin]")
    reach = max(xs1 + ys1, default=0.0)
    need = max(2, math.ceil(reach / cell - 1e-9))
    if spec.size_cells is not None:
        if spec.size_cells < need:
            raise ScenarioError(f"map.size_cells {spec.size_cells} is too small: the map reaches {reach:.1f} m from "
                                f"the origin, {need} cells of map.cell_m {cell:g} m")
        need = spec.size_cells
    if need > MAX_GRID_CELLS:
        raise ScenarioError(f"map: the data spans {reach:.0f} m from the origin: {need} x {need} cells of map.cell_m "
                            f"{cell:g} m, more than the {MAX_GRID_CELLS} x {MAX_GRID_CELLS} grid the planner takes; "
                            "raise map.cell_m or cut the map (a feature with swapped longitude and latitude also "
                            "spreads a map)")
    size_m = need * cell

    zones: list[tuple[Point2, ...]] = []
    for f in by["no_fly_zone"]:
        for p, poly in enumerate(_checked_polygons(f, local)):
            filled = Polygon(poly.exterior)  # a hole in a zone is not flown either (conservative; fences need that)
            inside = area_poly.covers(filled) if area_poly is not None else _box_covers(
                (-margin_m, -margin_m, size_m + margin_m, size_m + margin_m), filled)
            if not inside:
                part = f" polygon {p}" if f.geometry == "MultiPolygon" else ""
                raise ScenarioError(f"{f.where}.geometry{part}: the no-fly zone reaches outside the operating area"
                                    + (f" ({area_f.source})" if area_f else
                                       f" (the grid square widened by area.margin_m {margin_m:g})"))
            ring = _ring(filled.exterior.coords)
            problem = polygon_problem(ring)
            if problem:
                raise ScenarioError(f"{f.where}.geometry {problem}")
            zones.append(ring)

    pads: list[Point2] = []
    polys = [(fp, fp.polygon()) for fp in footprints]
    tree = shapely.STRtree([p for _, p in polys]) if polys else None
    for f in by["pad"]:
        x, y = (float(v[0]) for v in lonlat_to_xy(origin, np.array([f.coords[0]]), np.array([f.coords[1]])))
        if max(abs(x), abs(y)) > MAX_XY_M:
            raise ScenarioError(f"{f.where}.geometry lies {max(abs(x), abs(y)) / 1000:.0f} km from the origin "
                                "(are longitude and latitude swapped?)")
        pt = Point(x, y)
        if tree is not None:
            for k in tree.query(pt, predicate="intersects"):
                raise ScenarioError(f"{f.where}.geometry ({x:.2f}, {y:.2f}) is inside building "
                                    f"{polys[int(k)][0].source}: a pad must be on open ground")
        if area_poly is not None and not area_poly.covers(pt):
            raise ScenarioError(f"{f.where}.geometry ({x:.2f}, {y:.2f}) is outside the operating area "
                                f"({area_f.source if area_f else ''})")
        if area_poly is None and not _box_covers((-margin_m, -margin_m, size_m + margin_m, size_m + margin_m), pt):
            raise ScenarioError(f"{f.where}.geometry ({x:.2f}, {y:.2f}) is outside the operating area (the grid "
                                f"square, {size_m:g} m, widened by area.margin_m {margin_m:g})")
        pads.append((round(x, 6), round(y, 6)))

    area_box: tuple[Point2, Point2] | None = None
    outside: list[tuple[Point2, ...]] = []
    if inner is not None:
        ix0, iy0, ix1, iy1 = inner
        ax0, ay0, ax1, ay1 = min(0.0, ix0), min(0.0, iy0), max(size_m, ix1), max(size_m, iy1)
        area_box = ((ax0, ay0), (ax1, ay1))
        strips = [(ax0, ay0, ix0, ay1), (ix1, ay0, ax1, ay1), (ix0, ay0, ix1, iy0), (ix0, iy1, ix1, ay1)]
        outside = [((a, b), (c, b), (c, d), (a, d)) for a, b, c, d in strips if c - a > _THIN_M and d - b > _THIN_M]
    return MapData(origin, need, cell, tuple(footprints), tuple(zones), tuple(pads), area_box, tuple(outside))


def _box_covers(box: tuple[float, float, float, float], poly: Polygon) -> bool:
    x0, y0, x1, y1 = poly.bounds
    return box[0] <= x0 and box[1] <= y0 and x1 <= box[2] and y1 <= box[3]


def _grid_corner(feats: list[_Feature], area_f: _Feature | None, origin: Origin) -> tuple[float, float]:
    """South-west corner (m) of the buildings (1 mm outside them) and of the area's rectangle, in `origin`'s frame."""
    mx = my = math.inf
    local = _local_rings(feats, origin)
    for f in feats:
        rings = local[id(f)]
        pts = np.concatenate([r for poly in rings for r in poly])
        if f is area_f:
            poly = Polygon(rings[0][0])
            if poly.is_valid and poly.area > 0:
                try:
                    x0, y0, _x1, _y1 = _area_box(poly, f.where)
                except ScenarioError:
                    x0, y0 = float(pts[:, 0].min()), float(pts[:, 1].min())  # refused later, with its message
                mx, my = min(mx, x0), min(my, y0)
            continue
        mx, my = min(mx, float(pts[:, 0].min()) - 1e-3), min(my, float(pts[:, 1].min()) - 1e-3)
    return mx, my


# --- writing: a grid city as GeoJSON ------------------------------------------------------------------------

def city_geojson(heights_m: np.ndarray, cell_m: float, origin: Origin) -> dict[str, Any]:
    """A grid city as an RFC 7946 FeatureCollection of buildings: its equal-height boxes, each with `height`.

    Each box is drawn EXPORT_INSET_M inside its cells: read back, a footprint touching a cell's border builds that
    cell (the reader is conservative), so a box drawn on its cells' borders would also build its neighbours."""
    lo, hi = building_boxes(np.asarray(heights_m, float), cell_m)
    e = EXPORT_INSET_M
    feats = []
    for k in range(lo.shape[0]):
        x0, y0, x1, y1 = lo[k, 0] + e, lo[k, 1] + e, hi[k, 0] - e, hi[k, 1] - e
        lon, lat = xy_to_lonlat(origin, np.array([x0, x1, x1, x0, x0]), np.array([y0, y0, y1, y1, y0]))
        feats.append({"type": "Feature", "properties": {"height": float(hi[k, 2])},
                      "geometry": {"type": "Polygon",
                                   "coordinates": [[[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]]}})
    return {"type": "FeatureCollection", "features": feats}
