"""plan.geojson and plan.kml: written into every plan directory (atomically), read back by real parsers (shapely
for GeoJSON, lxml for KML) and matched against the plan."""

from __future__ import annotations

import json
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from _e2e_plans import strip_plan
from lxml import etree
from shapely.geometry import Polygon, shape

from gcs_planner.geo import lonlat_to_xy
from gcs_planner.gis import GEOJSON_FILE, KML_FILE, KML_START, plan_geojson_text, plan_kml
from gcs_planner.planning.service import plan_scenario_full
from gcs_planner.planning.trajectories import Plan
from gcs_planner.service.plan_dir import write_plan_dir
from gcs_planner.world.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
KML = {"k": "http://www.opengis.net/kml/2.2"}
_PLAN: list[Plan] = []


def _district() -> Plan:
    if not _PLAN:
        _PLAN.append(plan_scenario_full(load_scenario(REPO / "missions" / "district-geojson" / "district.toml"),
                                        "trsco").plan)
    return _PLAN[0]


def _local(plan: Plan, lonlat: np.ndarray) -> np.ndarray:
    x, y = lonlat_to_xy(plan.origin, lonlat[:, 0], lonlat[:, 1])
    return np.column_stack([x, y])


def _local_poly(plan: Plan, geom: Polygon) -> Polygon:
    return Polygon(_local(plan, np.asarray(geom.exterior.coords)),
                   [_local(plan, np.asarray(r.coords)) for r in geom.interiors])


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("district")
    result = write_plan_dir(_district(), out, "ardupilot", plot=False)
    assert GEOJSON_FILE in result.files and KML_FILE in result.files
    return out


def test_written_atomically_beside_the_plan(written: Path) -> None:
    names = {p.name for p in written.iterdir()}
    assert {GEOJSON_FILE, KML_FILE, "trajectories.json", "fleet.json"} <= names
    assert not [n for n in names if n.startswith(".")]  # no temporary file left behind
    assert (written / GEOJSON_FILE).read_text() == plan_geojson_text(_district())
    assert (written / KML_FILE).read_bytes() == plan_kml(_district())


def test_plan_geojson_round_trips(written: Path) -> None:
    plan = _district()
    fc = json.loads((written / GEOJSON_FILE).read_text())
    assert fc["type"] == "FeatureCollection" and "crs" not in fc
    by: dict[str, list[dict]] = {}
    for f in fc["features"]:
        by.setdefault(f["properties"]["kind"], []).append(f)
    assert len(by["trajectory"]) == len(plan.drones) == len(by["pad"])
    for f, d in zip(by["trajectory"], plan.drones, strict=True):
        line = shape(f["geometry"])
        assert line.geom_type == "LineString" and line.has_z
        c = np.asarray(line.coords)
        w = np.asarray(d.waypoints_m)
        assert np.abs(_local(plan, c[:, :2]) - w[:, :2]).max() < 1e-6
        assert np.abs(c[:, 2] - plan.origin.alt_amsl_m - w[:, 2]).max() < 1e-9  # altitude AMSL
        assert f["properties"]["times_s"] == list(d.times_s) and f["properties"]["drone_id"] == d.id
    presets = [(f["properties"]["drone_id"], f["properties"]["waypoint"], shape(f["geometry"]))
               for f in by["preset"]]
    assert len(presets) == sum(p is not None for d in plan.drones for p in d.presets_m)
    for did, k, pt in presets:
        want = plan.drones[did].presets_m[k]
        assert want is not None and np.abs(_local(plan, np.asarray([pt.coords[0]])) - want).max() < 1e-6
    for f, d in zip(by["pad"], plan.drones, strict=True):
        assert np.abs(_local(plan, np.asarray(shape(f["geometry"]).coords)) - d.pad_m).max() < 1e-6
    fence = _local_poly(plan, shape(by["fence"][0]["geometry"]))
    (x0, y0), (x1, y1) = plan.area_m
    assert np.allclose(fence.bounds, (x0, y0, x1, y1), atol=1e-6)
    zones = [_local_poly(plan, shape(f["geometry"])) for f in by["no_fly_zone"]]
    assert len(zones) == len(plan.no_fly_zones)
    for got, want in zip(zones, plan.no_fly_zones, strict=True):
        assert got.symmetric_difference(Polygon(want)).area < 1e-6
    buildings = by["building"]
    assert len(buildings) == len(plan.footprints)
    for f, fp in zip(buildings, plan.footprints, strict=True):
        geom = shape(f["geometry"])
        assert geom.is_valid and geom.exterior.is_ccw and all(not r.is_ccw for r in geom.interiors)  # RFC 7946
        assert _local_poly(plan, geom).symmetric_difference(fp.polygon()).area < 1e-6
        assert (f["properties"]["height"], f["properties"]["min_height"]) == (fp.height_m, fp.min_height_m)
    assert any(len(shape(f["geometry"]).interiors) for f in buildings)  # the courtyard


def test_plan_geojson_of_a_grid_city_holds_its_building_boxes() -> None:
    plan = strip_plan(2)
    heights = np.zeros((4, 4))
    heights[1:3, 2] = 12.0
    from dataclasses import replace

    fc = json.loads(plan_geojson_text(replace(plan, heights_m=heights)))
    boxes = [f for f in fc["features"] if f["properties"]["kind"] == "building"]
    assert len(boxes) == 1 and boxes[0]["properties"]["height"] == 12.0
    geom = _local_poly(plan, shape(boxes[0]["geometry"]))
    assert np.allclose(geom.bounds, (1.0, 2.0, 3.0, 3.0), atol=1e-6)


def _when(text: str) -> float:
    return (datetime.fromisoformat(text.replace("Z", "+00:00")) - KML_START) / timedelta(seconds=1)


def test_plan_kml_round_trips(written: Path) -> None:
    plan = _district()
    root = etree.parse(str(written / KML_FILE)).getroot()
    assert root.tag == "{http://www.opengis.net/kml/2.2}kml"
    tracks = root.findall(".//k:Folder[k:name='Trajectories']/k:Placemark", KML)
    assert len(tracks) == len(plan.drones)
    for pm, d in zip(tracks, plan.drones, strict=True):
        assert pm.findtext("k:name", namespaces=KML) == f"drone {d.id}"
        assert pm.findtext("k:LineString/k:altitudeMode", namespaces=KML) == "relativeToGround"
        c = np.array([[float(v) for v in p.split(",")] for p in
                      pm.findtext("k:LineString/k:coordinates", namespaces=KML).split()])
        w = np.asarray(d.waypoints_m)
        assert np.abs(_local(plan, c[:, :2]) - w[:, :2]).max() < 1e-3  # 9 decimals of a degree: 0.1 mm
        assert np.abs(c[:, 2] - w[:, 2]).max() < 1e-3  # above the ground
        assert _when(pm.findtext("k:TimeSpan/k:begin", namespaces=KML)) == pytest.approx(d.times_s[0], abs=1e-3)
        assert _when(pm.findtext("k:TimeSpan/k:end", namespaces=KML)) == pytest.approx(d.times_s[-1], abs=1e-3)
    ring = root.findtext(".//k:Placemark[@id='fence']/k:Polygon/k:outerBoundaryIs/k:LinearRing/k:coordinates",
                         namespaces=KML)
    fence = Polygon(_local(plan, np.array([[float(v) for v in p.split(",")[:2]] for p in ring.split()])))
    (x0, y0), (x1, y1) = plan.area_m
    assert np.allclose(fence.bounds, (x0, y0, x1, y1), atol=1e-3)
    zones = root.findall(".//k:Folder[k:name='No-fly zones']/k:Placemark", KML)
    assert len(zones) == len(plan.no_fly_zones)
    pads = root.findall(".//k:Folder[k:name='Pads']/k:Placemark/k:Point/k:coordinates", KML)
    got = _local(plan, np.array([[float(v) for v in p.text.split(",")[:2]] for p in pads]))
    assert np.abs(got - np.asarray([d.pad_m for d in plan.drones])).max() < 1e-3
