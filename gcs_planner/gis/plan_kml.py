"""plan.kml: a plan for Google Earth (KML 2.2; pure: bytes out, no file I/O).

One folder per part: ``Trajectories`` (a LineString per drone, altitude relative to the ground, a TimeSpan from its
take-off to its landing on the plan's clock, started at KML_START), ``Fence`` (the operating area, on the ground),
``No-fly zones`` (extruded to the top of the band), ``Pads`` (Points). KML has no mission clock: the times are
KML_START + times_s, so Google Earth's time slider plays the flight.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import numpy as np
from lxml import etree

from gcs_planner.geo import xy_to_lonlat
from gcs_planner.planning.trajectories import Plan

KML_FILE = "plan.kml"
KML_NS = "http://www.opengis.net/kml/2.2"
KML_START = datetime(2000, 1, 1, tzinfo=UTC)  # the mission start on the file's clock
_COLOURS = ("ff0000ff", "ff00a5ff", "ff00ffff", "ff00ff00", "ffffff00", "ffff0000", "ffff00ff", "ff7f7fff",
            "ff007fff", "ff7fff7f")  # aabbggrr


def _el(parent: etree._Element, tag: str, text: str | None = None, **attrs: str) -> etree._Element:
    e = etree.SubElement(parent, f"{{{KML_NS}}}{tag}", **attrs)
    if text is not None:
        e.text = text
    return e


def _when(t_s: float) -> str:
    return (KML_START + timedelta(seconds=float(t_s))).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _coords(plan: Plan, pts: np.ndarray, z: np.ndarray | None = None) -> str:
    lon, lat = xy_to_lonlat(plan.origin, pts[:, 0], pts[:, 1])
    zs = np.zeros(len(lon)) if z is None else z
    return " ".join(f"{a:.9f},{b:.9f},{c:.3f}" for a, b, c in zip(lon, lat, zs, strict=True))


def _ring(plan: Plan, parent: etree._Element, pts: list[tuple[float, float]], z: float | None = None) -> None:
    closed = np.asarray([*pts, pts[0]], float)
    ring = _el(_el(parent, "outerBoundaryIs"), "LinearRing")
    _el(ring, "coordinates", _coords(plan, closed, None if z is None else np.full(len(closed), z)))


def plan_kml(plan: Plan) -> bytes:
    """The KML document of `plan` (UTF-8 bytes with an XML declaration)."""
    root = etree.Element(f"{{{KML_NS}}}kml", nsmap={None: KML_NS})
    doc = _el(root, "Document")
    _el(doc, "name", f"{plan.scenario} / {plan.method}")
    verified = plan.metrics.verified if plan.metrics is not None else None
    _el(doc, "description", f"gcs-planner plan, {len(plan.drones)} drones, verified: {verified}; times from the "
                            f"mission start at {_when(0.0)}; altitudes m above the ground "
                            f"({plan.origin.alt_amsl_m:g} m AMSL)")
    for k in range(min(len(plan.drones), len(_COLOURS))):
        style = _el(doc, "Style", id=f"drone-{k}")
        line = _el(style, "LineStyle")
        _el(line, "color", _COLOURS[k])
        _el(line, "width", "2")
    fence_style = _el(doc, "Style", id="fence")
    _el(_el(fence_style, "LineStyle"), "color", "ff00ffff")
    _el(_el(fence_style, "PolyStyle"), "fill", "0")
    zone_style = _el(doc, "Style", id="no-fly")
    _el(_el(zone_style, "LineStyle"), "color", "ff0000ff")
    _el(_el(zone_style, "PolyStyle"), "color", "400000ff")

    folder = _el(doc, "Folder")
    _el(folder, "name", "Trajectories")
    for k, d in enumerate(plan.drones):
        pm = _el(folder, "Placemark", id=f"drone-{d.id}")
        _el(pm, "name", f"drone {d.id}")
        span = _el(pm, "TimeSpan")
        _el(span, "begin", _when(d.times_s[0]))
        _el(span, "end", _when(d.times_s[-1]))
        _el(pm, "styleUrl", f"#drone-{k % len(_COLOURS)}")
        ls = _el(pm, "LineString")
        _el(ls, "altitudeMode", "relativeToGround")
        w = np.asarray(d.waypoints_m, float)
        _el(ls, "coordinates", _coords(plan, w, w[:, 2]))

    folder = _el(doc, "Folder")
    _el(folder, "name", "Fence")
    pm = _el(folder, "Placemark", id="fence")
    _el(pm, "name", "operating area (inclusion fence)")
    _el(pm, "styleUrl", "#fence")
    poly = _el(pm, "Polygon")
    _el(poly, "altitudeMode", "clampToGround")
    (x0, y0), (x1, y1) = plan.area_m
    _ring(plan, poly, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)])

    folder = _el(doc, "Folder")
    _el(folder, "name", "No-fly zones")
    for k, zone in enumerate(plan.no_fly_zones):
        pm = _el(folder, "Placemark", id=f"no-fly-{k}")
        _el(pm, "name", f"no-fly zone {k}")
        _el(pm, "styleUrl", "#no-fly")
        poly = _el(pm, "Polygon")
        _el(poly, "extrude", "1")
        _el(poly, "altitudeMode", "relativeToGround")
        _ring(plan, poly, list(zone), plan.limits.altitude_max_m)

    folder = _el(doc, "Folder")
    _el(folder, "name", "Pads")
    for d in plan.drones:
        pm = _el(folder, "Placemark", id=f"pad-{d.id}")
        _el(pm, "name", f"pad {d.id}")
        pt = _el(pm, "Point")
        _el(pt, "coordinates", _coords(plan, np.asarray([d.pad_m], float)))
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)
