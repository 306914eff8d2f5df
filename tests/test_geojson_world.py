"""GeoJSON map data in: the reader (RFC 7946, heights, pads, zones, area), the conservative raster, the verifier's
check against the footprints themselves, the district example planned and flown, and generated cities round-tripped
through GeoJSON."""

from __future__ import annotations

import json
import math
import shutil
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from gcs_planner.cli.main import main
from gcs_planner.errors import ScenarioError
from gcs_planner.geo import Origin, lonlat_to_xy, xy_to_lonlat
from gcs_planner.planning.service import plan_scenario_full
from gcs_planner.planning.trajectories import DroneTrajectory, Plan, read_plan
from gcs_planner.planning.verify import _prism_distance2, _segment_prism_distance, verify_plan
from gcs_planner.world import geojson
from gcs_planner.world.city import generate_city
from gcs_planner.world.footprints import Footprint, rasterise_footprints
from gcs_planner.world.geojson import city_geojson
from gcs_planner.world.scenario import Limits, load_scenario, parse_scenario
from gcs_planner.world.world import build_world

REPO = Path(__file__).resolve().parents[1]
DISTRICT = REPO / "missions" / "district-geojson"
ORIGIN = Origin(52.52, 13.405, 34.0)


# --- helpers: write a small map in a temporary directory ----------------------------------------------------

def _ll(pts: list[tuple[float, float]]) -> list[list[float]]:
    x, y = np.array([p[0] for p in pts], float), np.array([p[1] for p in pts], float)
    lon, lat = xy_to_lonlat(ORIGIN, x, y)
    return [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]


def _ring(pts: list[tuple[float, float]]) -> list[list[float]]:
    r = _ll(pts)
    return [*r, r[0]]


def _rect(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def _poly_feature(props: dict[str, Any], *rings: list[tuple[float, float]]) -> dict[str, Any]:
    return {"type": "Feature", "properties": props,
            "geometry": {"type": "Polygon", "coordinates": [_ring(r) for r in rings]}}


def _pad_feature(x: float, y: float) -> dict[str, Any]:
    return {"type": "Feature", "properties": {}, "geometry": {"type": "Point", "coordinates": _ll([(x, y)])[0]}}


def _fc(*features: dict[str, Any]) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": list(features)}


SCENARIO_TAIL = """
[fleet]
drones = {drones}
waypoints = 20
speed_mps = 5.0

[limits]
altitude_min_m = 20.0
altitude_max_m = 50.0
clearance_m = 5.0
separation_m = 5.0
deviation_m = 3.0
"""


def _map_scenario(tmp: Path, files: dict[str, Any], *, map_extra: str = "", origin: str = "",
                  drones: int = 2, top: str = "") -> Path:
    """Write the GeoJSON files (name -> FeatureCollection or raw text) and a scenario naming them."""
    keys = []
    for key, obj in files.items():
        name = f"{key}.geojson"
        (tmp / name).write_text(obj if isinstance(obj, str) else json.dumps(obj))
        keys.append(f'{key} = "{name}"')
    text = (f'name = "tmp"\n{top}\n[origin]\nalt_amsl_m = 34.0\n{origin}\n[map]\n' + "\n".join(keys)
            + f"\ncell_m = 2.0\n{map_extra}\n" + SCENARIO_TAIL.format(drones=drones))
    path = tmp / "s.toml"
    path.write_text(text)
    return path


def _good_files() -> dict[str, Any]:
    return {
        "buildings": _fc(_poly_feature({"height": 12}, _rect(20, 20, 30, 30)),
                         _poly_feature({"building:levels": 4}, _rect(40, 20, 50, 36))),
        "pads": _fc(_pad_feature(5, 5), _pad_feature(70, 5)),
        "no_fly_zones": _fc(_poly_feature({}, _rect(20, 50, 30, 60))),
        "area": _fc(_poly_feature({}, _rect(0, 0, 80, 70))),
    }


def _refused(tmp: Path, files: dict[str, Any], *parts: str, **kw: Any) -> str:
    path = _map_scenario(tmp, files, **kw)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    for part in parts:
        assert part in msg, f"{part!r} not in {msg!r}"
    return msg


# --- the frame ---------------------------------------------------------------------------------------------

def test_lonlat_conversion_round_trips() -> None:
    x = np.array([0.0, 150.0, -2500.0, 4000.0])
    y = np.array([0.0, 80.0, 3000.0, -1200.0])
    lon, lat = xy_to_lonlat(ORIGIN, x, y)
    x2, y2 = lonlat_to_xy(ORIGIN, lon, lat)
    assert np.abs(x2 - x).max() < 1e-8 and np.abs(y2 - y).max() < 1e-8


# --- the district example ------------------------------------------------------------------------------------

def test_district_example_reads_heights_levels_holes_parts_and_pads() -> None:
    s = load_scenario(DISTRICT / "district.toml")
    fps = s.city.footprints
    assert fps is not None and len(fps) == 7  # 6 features, one a MultiPolygon of two parts
    by = {f.source: f for f in fps}
    assert by["buildings.geojson features[0]"].height_m == 18.0  # height
    assert by["buildings.geojson features[1]"].height_m == 15.0  # building:levels "5" x storey_m 3
    assert by["buildings.geojson features[2]"].height_m == 24.0 and len(by["buildings.geojson features[2]"].holes_m)
    assert by["buildings.geojson features[3] polygon 1"].height_m == 12.0
    bridge = by["buildings.geojson features[5]"]
    assert (bridge.min_height_m, bridge.height_m) == (8.0, 14.0)
    assert len(s.fleet.pads or ()) == 3 and math.dist(s.fleet.pads[0], (8.0, 8.0)) < 0.02
    # origin from the data: the area's south-west corner; the grid is a square from there over the area
    (ax0, ay0), (ax1, ay1) = s.area_m
    assert (ax0, ay0) == (0.0, 0.0) and ax1 == ay1 == s.city.size_m == 140.0
    zones = [Polygon(z) for z in s.no_fly_zones]
    # the hospital zone, and the grid square north of the 110 m deep area made a zone (the fence is the square)
    assert any(abs(z.area - 16 * 25) < 1.0 for z in zones)
    assert any(z.bounds[1] > 109.9 and z.bounds[3] == 140.0 for z in zones)


def test_raster_is_conservative_and_keeps_courtyards_open() -> None:
    s = load_scenario(DISTRICT / "district.toml")
    world = build_world(s)
    h, cell = world.city.heights_m, world.city.cell_m
    n = h.shape[0]
    boxes = shapely.box(*np.meshgrid(np.arange(n) * cell, np.arange(n) * cell, indexing="ij"),
                        *np.meshgrid((np.arange(n) + 1) * cell, (np.arange(n) + 1) * cell, indexing="ij"))
    touched = np.zeros((n, n))
    for f in s.city.footprints or ():
        hit = shapely.intersects(f.polygon(), boxes)
        assert np.all(h[hit] >= f.height_m), f"{f.source}: a touched cell is lower than its roof"
        touched = np.maximum(touched, np.where(hit, f.height_m, 0.0))
    assert np.array_equal(h, touched)  # and nothing else is built
    courtyard = h[15:20, 33:37]  # x 30-40, y 66-74: inside the hole of the courtyard block
    assert np.all(courtyard == 0.0)
    assert h[28, 35] == 14.0  # the sky bridge (min_height 8 m) is solid from the ground on the grid


def test_footprint_on_a_cell_border_builds_both_cells() -> None:
    fp = Footprint(((2.0, 2.0), (4.0, 2.0), (4.0, 4.0), (2.0, 4.0)), (), 10.0)
    h = rasterise_footprints((fp,), 4, 2.0)
    # the square is exactly cell (1, 1); its borders touch the eight cells around it: all built (closed sets)
    assert np.all(h[0:3, 0:3] == 10.0) and h[3, 3] == 0.0


def test_district_planned_verified_against_footprints_and_flown(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "district"
    rc = main(["plan", str(DISTRICT / "district.toml"), "--out", str(out), "--json"])
    result = json.loads(capsys.readouterr().out)
    assert rc == 0, result["verify"]
    assert {"plan.geojson", "plan.kml", "trajectories.json", "fleet.json"} <= set(result["files"])
    plan = read_plan(out / "trajectories.json")
    assert len(plan.footprints) == 7 and plan.flight is not None and plan.flight.verified
    report = verify_plan(plan)
    assert report.ok and report.min_clearance_m >= plan.limits.clearance_m
    assert main(["verify", str(out)]) == 0
    capsys.readouterr()

    from gcs_planner.service.fly import fly
    from gcs_planner.service.results import UploadOptions

    fast = UploadOptions(timeout_s=0.5, retries=3, feasibility_wait_s=0.6, heartbeat_timeout_s=3.0,
                         capability_timeout_s=1.5, no_space_wait_s=2.0)
    rep = fly(plan=plan, out_dir=tmp_path / "flown", profile="ardupilot", speedup=100.0, options=fast,
              stub={"no_space_s": 0.3}, flight_timeout_s=30.0)
    assert all(v.accepted and v.flight is not None and v.flight.completed for v in rep.fleet.vehicles)
    assert rep.breaches == 0 and rep.min_separation_m is not None
    assert rep.min_separation_m >= plan.limits.separation_m


def test_one_feature_collection_with_kinds_is_the_same_map(tmp_path: Path) -> None:
    feats = []
    for key, kind in (("buildings", "building"), ("no_fly_zones", "no_fly_zone"), ("pads", "pad"),
                      ("area", "area")):
        for f in json.loads((DISTRICT / f"{'zones' if key == 'no_fly_zones' else key}.geojson").read_text())[
                "features"]:
            f["properties"]["kind"] = kind
            feats.append(f)
    (tmp_path / "all.geojson").write_text(json.dumps(_fc(*feats)))
    text = (DISTRICT / "district.toml").read_text()
    head, tail = text.split("[map]")
    tail = "\n".join(line for line in tail.splitlines() if ".geojson" not in line)
    (tmp_path / "s.toml").write_text(head + '[map]\nfeatures = "all.geojson"' + tail)
    one, sep = load_scenario(tmp_path / "s.toml"), load_scenario(DISTRICT / "district.toml")
    assert one.origin == sep.origin and one.area_m == sep.area_m and one.fleet.pads == sep.fleet.pads
    assert one.no_fly_zones == sep.no_fly_zones
    assert [f.polygon().equals_exact(g.polygon(), 1e-9) for f, g in
            zip(one.city.footprints or (), sep.city.footprints or (), strict=True)] == [True] * 7


def test_string_heights_and_margin_area_without_area_file(tmp_path: Path) -> None:
    files = {"buildings": _fc(_poly_feature({"height": "12.5 m"}, _rect(20, 20, 30, 30)),
                              _poly_feature({"building:levels": "3"}, _rect(40, 20, 50, 36)))}
    s = load_scenario(_map_scenario(tmp_path, files, map_extra="storey_m = 4.0"))
    assert [f.height_m for f in s.city.footprints or ()] == [12.5, 12.0]
    # origin from the buildings (1 mm south-west of them); default pads in the 10 m margin around the grid
    assert abs(s.city.footprints[0].exterior_m[0][0] - 0.001) < 1e-6
    world = build_world(s)
    assert len(world.pads_m) == 2 and s.area_m == ((-10.0, -10.0), (s.city.size_m + 10, s.city.size_m + 10))


# --- the round trip: a generated city as GeoJSON ---------------------------------------------------------------

@pytest.mark.parametrize("name", ["paper-5", "city-20"])
def test_generated_city_round_trips_through_geojson(tmp_path: Path, name: str) -> None:
    original = load_scenario(REPO / "missions" / f"{name}.toml")
    city = generate_city(original.city)
    (tmp_path / "city.geojson").write_text(json.dumps(city_geojson(city.heights_m, city.cell_m, original.origin)))
    text = (REPO / "missions" / f"{name}.toml").read_text()
    data = tomllib.loads(text)
    city_table = text[text.index("[city]"):text.index("[area]")]
    text = text.replace(city_table, f'[map]\nbuildings = "city.geojson"\ncell_m = {data["city"]["cell_m"]}\n'
                                    f'size_cells = {data["city"]["size_cells"]}\n\n')
    (tmp_path / "s.toml").write_text(text)
    again = load_scenario(tmp_path / "s.toml")
    w0, w1 = build_world(original), build_world(again)
    assert np.array_equal(w0.city.heights_m, w1.city.heights_m)
    assert again.area_m == original.area_m and again.origin == original.origin
    assert w0.pads_m == w1.pads_m and np.array_equal(w0.keepout_mask, w1.keepout_mask)
    if name == "paper-5":  # planned again: the same plan, and it passes the verifier against the footprints too
        before, after = plan_scenario_full(original, "trsco").plan, plan_scenario_full(again, "trsco")
        assert after.report.ok and len(after.plan.footprints) > 10
        assert [(d.waypoints_m, d.times_s) for d in after.plan.drones] == [(d.waypoints_m, d.times_s)
                                                                            for d in before.drones]


# --- the verifier against the footprints themselves ------------------------------------------------------------

def _open_plan(footprints: tuple[Footprint, ...], waypoints: list[tuple[float, float, float]]) -> Plan:
    times = [0.0]
    for a, b in zip(waypoints, waypoints[1:], strict=False):
        times.append(times[-1] + max(math.dist(a, b), 1e-3) / 4.0)
    d = DroneTrajectory(0, waypoints[0][:2], tuple(waypoints), tuple(times), (None,) * len(waypoints))
    lim = Limits(altitude_min_m=20.0, altitude_max_m=50.0, clearance_m=5.0, separation_m=5.0, deviation_m=3.0)
    return Plan(scenario="t", method="hand", origin=ORIGIN, cell_m=2.0, heights_m=np.zeros((30, 30)), limits=lim,
                speed_mps=5.0, area_m=((-10.0, -10.0), (70.0, 70.0)), no_fly_zones=(), drones=(d,),
                footprints=footprints)


def test_verifier_checks_the_footprint_prisms_not_only_the_grid() -> None:
    # an L-shaped building with a courtyard: the grid here is empty, only the footprint check can see it
    ell = Footprint(((20.0, 20.0), (40.0, 20.0), (40.0, 30.0), (30.0, 30.0), (30.0, 40.0), (20.0, 40.0)), (),
                    18.0, 0.0, "b.geojson features[4]")
    over = _open_plan((ell,), [(0, 0, 0), (0, 0, 21), (45, 45, 21), (0, 0, 21), (0, 0, 0)])
    rep = verify_plan(over)
    bad = [v for v in rep.violations if v.kind == "clearance"]
    assert bad and all("b.geojson features[4]" in v.detail for v in bad)
    assert abs(bad[0].amount_m - 2.0) < 1e-6  # 3 m over the roof, 5 m required
    # in the notch of the L, at (35, 35): 7.07 m from the inner corner (30, 30), whatever the height
    notch = _open_plan((ell,), [(35, 35, 0), (35, 35, 18), (35, 35, 0)])
    assert not any(v.kind == "clearance" for v in verify_plan(notch).violations)
    # a bridge from 8 m up (min_height): 4 m under it is 4 m from its underside, 2 m under it 6 m (enough)
    bridge = Footprint(((10.0, 10.0), (20.0, 10.0), (20.0, 12.0), (10.0, 12.0)), (), 14.0, 8.0, "bridge")
    under = verify_plan(_open_plan((bridge,), [(15, 11, 0), (15, 11, 4), (15, 11, 0)]))
    bad = [v for v in under.violations if v.kind == "clearance"]
    assert len(bad) == 2 and all("bridge" in v.detail and v.amount_m == pytest.approx(1.0, abs=1e-6) for v in bad)
    low = verify_plan(_open_plan((bridge,), [(15, 11, 0), (15, 11, 2), (15, 11, 0)]))
    assert not any(v.kind == "clearance" for v in low.violations)


def test_segment_prism_distance_matches_dense_sampling() -> None:
    rng = np.random.default_rng(7)
    rows = 500
    tri = rng.uniform(0, 10, (rows, 3, 2))
    lo = rng.uniform(0, 5, rows)
    hi = lo + rng.uniform(1, 20, rows)
    a, b = rng.uniform(-10, 25, (rows, 3)), rng.uniform(-10, 25, (rows, 3))
    exact = _segment_prism_distance(a, b, tri, lo, hi)
    sampled = np.full(rows, np.inf)
    for t in np.linspace(0.0, 1.0, 2001):
        sampled = np.minimum(sampled, _prism_distance2(a + t * (b - a), tri, lo, hi))
    sampled = np.sqrt(sampled)
    assert np.all(exact <= sampled + 1e-12) and np.all(sampled - exact < 0.05)


def test_trajectories_json_footprints_are_checked_when_read(tmp_path: Path) -> None:
    ell = Footprint(((20.0, 20.0), (40.0, 20.0), (40.0, 40.0)), (), 18.0, 0.0, "x")
    plan = _open_plan((ell,), [(0, 0, 0), (0, 0, 21), (0, 0, 0)])
    raw = plan.to_json()
    raw["footprints"][0]["exterior_m"] = [[0, 0], [10, 10], [10, 0], [0, 10]]  # a bowtie
    (tmp_path / "t.json").write_text(json.dumps(raw))
    from gcs_planner.errors import FileFormatError

    with pytest.raises(FileFormatError, match=r"footprints\[0\]\.exterior_m is not a simple polygon"):
        read_plan(tmp_path / "t.json")


# --- bad data: every refusal names the file, the feature and the property ---------------------------------------

def test_refuses_crs_member(tmp_path: Path) -> None:
    files = _good_files()
    files["buildings"]["crs"] = {"type": "name", "properties": {"name": "EPSG:25833"}}
    _refused(tmp_path, files, "map.buildings", "buildings.geojson", "'crs'", "RFC 7946")
    files = _good_files()
    files["pads"]["features"][1]["crs"] = {"type": "name"}
    _refused(tmp_path, files, "pads.geojson", "features[1]", "'crs'")


def test_refuses_latitude_out_of_range_as_swapped(tmp_path: Path) -> None:
    files = _good_files()
    ring = files["buildings"]["features"][1]["geometry"]["coordinates"][0]
    ring[2] = [ring[2][1], ring[2][0] + 80.0]  # [latitude, longitude + 80]: latitude 93 is out of range
    _refused(tmp_path, files, "buildings.geojson", "features[1].geometry.coordinates[0][2]", "latitude",
             "swapped")


def test_refuses_swapped_pair_far_from_a_given_origin(tmp_path: Path) -> None:
    files = _good_files()
    files["pads"]["features"][0]["geometry"]["coordinates"].reverse()  # [lat, lon]: in range, 4000 km off
    _refused(tmp_path, files, "pads.geojson", "features[0].geometry", "km from the origin", "swapped",
             origin="lat = 52.52\nlon = 13.405")


def test_refuses_self_intersecting_ring(tmp_path: Path) -> None:
    files = _good_files()
    files["buildings"]["features"][0] = {"type": "Feature", "properties": {"height": 10},
                                         "geometry": {"type": "Polygon", "coordinates": [
                                             _ring([(20, 20), (30, 30), (30, 20), (20, 30)])]}}
    _refused(tmp_path, files, "buildings.geojson", "features[0].geometry.coordinates[0]", "not a simple ring",
             "Self-intersection")


def test_refuses_hole_outside_its_outline_and_open_ring(tmp_path: Path) -> None:
    files = _good_files()
    files["buildings"]["features"][1] = _poly_feature({"height": 9}, _rect(40, 20, 50, 36), _rect(60, 20, 62, 22))
    _refused(tmp_path, files, "buildings.geojson", "features[1].geometry.coordinates", "not a valid polygon")
    files = _good_files()
    files["no_fly_zones"]["features"][0]["geometry"]["coordinates"][0].pop()
    _refused(tmp_path, files, "no_fly_zones.geojson", "features[0].geometry.coordinates[0]", "not closed")


def test_refuses_missing_height(tmp_path: Path) -> None:
    files = _good_files()
    files["buildings"]["features"][1]["properties"] = {"building": "yes"}
    _refused(tmp_path, files, "buildings.geojson", "features[1].properties", "'height'", "'building:levels'")


@pytest.mark.parametrize(("props", "key", "why"), [
    ({"height": -4}, "properties.height", "negative"),
    ({"height": "tall"}, "properties.height", "not a number"),
    ({"building:levels": -2}, "properties.building:levels", "> 0"),
    ({"height": 10, "min_height": 12}, "properties.min_height", "below the roof"),
    ({"height": 0}, "properties.height", "(0, 100000]"),
])
def test_refuses_bad_heights(tmp_path: Path, props: dict[str, Any], key: str, why: str) -> None:
    files = _good_files()
    files["buildings"]["features"][1]["properties"] = props
    _refused(tmp_path, files, "buildings.geojson", f"features[1].{key}", why)


def test_refuses_pad_inside_a_building(tmp_path: Path) -> None:
    files = _good_files()
    files["pads"]["features"].append(_pad_feature(45, 30))
    _refused(tmp_path, files, "pads.geojson", "features[2].geometry", "inside building",
             "buildings.geojson features[1]")


def test_refuses_zone_outside_the_area(tmp_path: Path) -> None:
    files = _good_files()
    files["no_fly_zones"]["features"].append(_poly_feature({}, _rect(70, 60, 90, 75)))
    _refused(tmp_path, files, "no_fly_zones.geojson", "features[1].geometry", "outside the operating area",
             "area.geojson features[0]")
    files = _good_files()  # without an area file: the grid square widened by the margin
    del files["area"]
    files["no_fly_zones"]["features"][0] = _poly_feature({}, _rect(20, 60, 30, 200))
    _refused(tmp_path, files, "no_fly_zones.geojson", "features[0].geometry", "outside the operating area",
             "area.margin_m")


def test_refuses_pad_outside_the_area(tmp_path: Path) -> None:
    files = _good_files()
    files["pads"]["features"][1] = _pad_feature(85, 5)
    _refused(tmp_path, files, "pads.geojson", "features[1].geometry", "outside the operating area")


def test_refuses_empty_files(tmp_path: Path) -> None:
    files = _good_files()
    files["buildings"] = ""
    _refused(tmp_path, files, "map.buildings", "buildings.geojson", "empty")
    files = _good_files()
    files["pads"] = _fc()
    _refused(tmp_path, files, "map.pads", "pads.geojson", "has no features")
    files = _good_files()
    files["pads"] = "{not json"
    _refused(tmp_path, files, "pads.geojson", "not valid JSON")


def test_refuses_files_too_large_for_the_grid(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    files = _good_files()
    del files["area"], files["pads"], files["no_fly_zones"]
    files["buildings"]["features"].append(_poly_feature({"height": 10}, _rect(2500, 20, 2510, 30)))
    _refused(tmp_path, files, "map:", "cells of map.cell_m 2 m", "1000 x 1000 grid", "raise map.cell_m")
    monkeypatch.setattr(geojson, "MAX_FEATURES", 3)
    files = _good_files()
    files["buildings"]["features"] *= 2
    _refused(tmp_path, files, "buildings.geojson", "4 features, more than the 3")
    monkeypatch.setattr(geojson, "MAX_FILE_BYTES", 100)
    _refused(tmp_path, _good_files(), "buildings.geojson", "bytes a map file may be")


def test_refuses_wrong_kinds_and_geometries(tmp_path: Path) -> None:
    files = _good_files()
    files["buildings"]["features"][0]["properties"]["kind"] = "pad"
    _refused(tmp_path, files, "buildings.geojson", "features[0].properties.kind", "a file of building features")
    files = _good_files()
    files["buildings"]["features"][1] = _pad_feature(3, 3)
    _refused(tmp_path, files, "buildings.geojson", "features[1].geometry", "'Point'", "Polygon or MultiPolygon")


def test_refuses_an_area_that_is_not_a_rectangle_and_missing_pads(tmp_path: Path) -> None:
    files = _good_files()
    files["area"] = _fc(_poly_feature({}, [(0, 0), (80, 0), (80, 70), (40, 40), (0, 70)]))
    _refused(tmp_path, files, "area.geojson", "features[0].geometry", "must be a rectangle")
    files = _good_files()
    del files["pads"]
    _refused(tmp_path, files, "map.area needs pads")


def test_refuses_scenario_key_mixes(tmp_path: Path) -> None:
    path = _map_scenario(tmp_path, _good_files())
    text = path.read_text()
    with pytest.raises(ScenarioError, match=r"\[city\] and \[map\]"):
        parse_scenario({**tomllib.loads(text), "city": {"size_cells": 10, "cell_m": 1.0}}, tmp_path)
    with pytest.raises(ScenarioError, match="not both"):
        data = tomllib.loads(text)
        data["fleet"]["pads"] = [[5.0, 5.0], [70.0, 5.0]]
        parse_scenario(data, tmp_path)
    with pytest.raises(ScenarioError, match="unknown key map.height"):
        data = tomllib.loads(text)
        data["map"]["height"] = 3
        parse_scenario(data, tmp_path)


def test_refuses_buildings_west_of_a_given_origin(tmp_path: Path) -> None:
    files = _good_files()
    del files["area"], files["pads"], files["no_fly_zones"]
    origin = Origin(*[float(v) for v in reversed(_ll([(25.0, 0.0)])[0])], 34.0)
    _refused(tmp_path, files, "buildings.geojson features[0]", "west or south of [origin]",
             origin=f"lat = {origin.lat_deg}\nlon = {origin.lon_deg}")


def test_example_files_are_copied_and_still_read(tmp_path: Path) -> None:
    # the scenario resolves its files next to itself, wherever it is copied
    for p in DISTRICT.iterdir():
        shutil.copy(p, tmp_path / p.name)
    s = load_scenario(tmp_path / "district.toml")
    assert s.city.footprints is not None and replace(s, name="x").name == "x"
