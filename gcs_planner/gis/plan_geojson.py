"""plan.geojson: a plan as an RFC 7946 FeatureCollection, for QGIS and any GeoJSON reader (pure: no file I/O).

Features, each with ``properties.kind``:

* ``trajectory``: one 3-D LineString per drone, [longitude, latitude, altitude m above mean sea level] (the
  ground is at the origin's ``alt_amsl_m``, as in the missions); ``times_s`` (one per vertex, from the common
  mission start), ``heights_m`` (the same vertices' height above the ground), ``drone_id``;
* ``preset``: a Point per sweep waypoint (``drone_id``, ``waypoint``: its index in the trajectory);
* ``pad``: a Point per drone; ``fence``: the operating area (the inclusion fence), a Polygon;
* ``no_fly_zone``: a Polygon per zone (``zone``: its index); ``building``: the map's footprints (``height``,
  ``min_height``, ``source``) or, for a grid city, its equal-height boxes (``height``).

Positions are local metres turned into longitude / latitude as the missions turn them (gcs_planner.geo).
Polygons follow the right-hand rule (outlines counter-clockwise, holes clockwise).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from gcs_planner.geo import xy_to_lonlat
from gcs_planner.planning.trajectories import Plan
from gcs_planner.world.floors import building_boxes

GEOJSON_FILE = "plan.geojson"


def _positions(plan: Plan, pts: np.ndarray) -> list[list[float]]:
    lon, lat = xy_to_lonlat(plan.origin, pts[:, 0], pts[:, 1])
    return [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]


def _polygon(plan: Plan, poly: Polygon) -> dict[str, Any]:
    poly = orient(poly, 1.0)
    rings = [poly.exterior, *poly.interiors]
    return {"type": "Polygon", "coordinates": [_positions(plan, np.asarray(r.coords, float)) for r in rings]}


def _feature(kind: str, geometry: dict[str, Any], **props: Any) -> dict[str, Any]:
    return {"type": "Feature", "properties": {"kind": kind, **props}, "geometry": geometry}


def plan_geojson(plan: Plan) -> dict[str, Any]:
    """The FeatureCollection (a JSON-ready dict) of `plan`."""
    ground = plan.origin.alt_amsl_m
    feats: list[dict[str, Any]] = []
    for d in plan.drones:
        w = np.asarray(d.waypoints_m, float)
        coords = [[*ll, float(z + ground)] for ll, z in zip(_positions(plan, w), w[:, 2], strict=True)]
        feats.append(_feature("trajectory", {"type": "LineString", "coordinates": coords}, drone_id=d.id,
                              times_s=[float(t) for t in d.times_s], heights_m=[float(z) for z in w[:, 2]],
                              start_s=float(d.times_s[0]), end_s=float(d.times_s[-1])))
        swept = [(k, p) for k, p in enumerate(d.presets_m) if p is not None]
        if swept:
            at = _positions(plan, np.asarray([p for _, p in swept], float))
            for (k, _), ll in zip(swept, at, strict=True):
                feats.append(_feature("preset", {"type": "Point", "coordinates": ll}, drone_id=d.id, waypoint=k))
        feats.append(_feature("pad", {"type": "Point", "coordinates": _positions(plan, np.asarray([d.pad_m]))[0]},
                              drone_id=d.id))
    (x0, y0), (x1, y1) = plan.area_m
    feats.append(_feature("fence", _polygon(plan, Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)]))))
    for k, zone in enumerate(plan.no_fly_zones):
        feats.append(_feature("no_fly_zone", _polygon(plan, Polygon(zone)), zone=k))
    if plan.footprints:
        for f in plan.footprints:
            feats.append(_feature("building", _polygon(plan, f.polygon()), height=f.height_m,
                                  min_height=f.min_height_m, source=f.source))
    else:
        # grid boxes: every ring counter-clockwise and closed (as `_polygon` writes them), converted in one call
        lo, hi = building_boxes(np.asarray(plan.heights_m, float), plan.cell_m)
        xs = np.stack([lo[:, 0], hi[:, 0], hi[:, 0], lo[:, 0], lo[:, 0]], axis=1)
        ys = np.stack([lo[:, 1], lo[:, 1], hi[:, 1], hi[:, 1], lo[:, 1]], axis=1)
        rings = _positions(plan, np.stack([xs.ravel(), ys.ravel()], axis=1))
        for k in range(lo.shape[0]):
            feats.append(_feature("building", {"type": "Polygon", "coordinates": [rings[5 * k:5 * k + 5]]},
                                  height=float(hi[k, 2])))
    verified = plan.metrics.verified if plan.metrics is not None else None
    return {"type": "FeatureCollection", "name": plan.scenario,
            "gcs_planner": {"scenario": plan.scenario, "method": plan.method, "origin": plan.origin.to_json(),
                            "verified": verified, "altitude": "m above mean sea level"},
            "features": feats}


def plan_geojson_text(plan: Plan) -> str:
    """plan.geojson's text (NaN refused: the file carries none)."""
    return json.dumps(plan_geojson(plan), allow_nan=False, separators=(",", ":")) + "\n"
