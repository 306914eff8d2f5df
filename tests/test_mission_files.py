"""Files: .plan, .waypoints and fleet.json round trips for both profiles; pymavlink's loader; atomic export;
malformed files named by field / line."""

from __future__ import annotations

import json
import math
import os

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported: its WPL loader needs the MAVLink 2 dialect

from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
from pymavlink import mavwp  # noqa: E402

from gcs_planner.cli.main import main  # noqa: E402
from gcs_planner.errors import EncodingError, FileFormatError  # noqa: E402
from gcs_planner.mission.encode import encode_vehicle, mission_for_firmware, pad_home, strip_home  # noqa: E402
from gcs_planner.mission.export import export_plan_dir, render_plan_dir  # noqa: E402
from gcs_planner.mission.fleet_file import fleet_from_json, read_fleet  # noqa: E402
from gcs_planner.mission.items import Command, items_equal  # noqa: E402
from gcs_planner.mission.qgc_plan import plan_to_json, plan_to_text, read_qgc_plan, read_qgc_plan_full  # noqa: E402
from gcs_planner.mission.samples import sample_plan  # noqa: E402
from gcs_planner.mission.wpl import read_wpl, to_wpl  # noqa: E402
from gcs_planner.planning.trajectories import DroneTrajectory, write_plan  # noqa: E402

ZONE = ((40.0, 40.0), (50.0, 40.0), (50.0, 50.0))
FIRMWARES = ("ardupilot", "px4")


def same(a, b) -> bool:
    return len(a) == len(b) and all(items_equal(x, y, xy_tol=1) for x, y in zip(a, b, strict=True))


@pytest.fixture
def plan():
    return sample_plan(3, no_fly_zones=(ZONE,))


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_plan_round_trip(plan, firmware):
    for d in plan.drones:
        vm = encode_vehicle(plan, d, return_point=True)
        home = pad_home(plan, d)
        text = plan_to_text(vm, home, firmware)
        back, home2, fw2 = read_qgc_plan_full(text)
        assert fw2 == firmware and back.vehicle_id == d.id
        assert home2 == pytest.approx(home, abs=1e-9)
        assert same(back.mission, strip_home(mission_for_firmware(vm, firmware, home), firmware))
        assert same(mission_for_firmware(back, firmware, home2), mission_for_firmware(vm, firmware, home))
        assert same(back.fence, vm.fence) and same(back.rally, vm.rally)
        assert back.mission == strip_home(mission_for_firmware(vm, firmware, home), firmware)  # exact, even frames


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_plan_file_format(plan, firmware):
    d = plan.drones[0]
    vm = encode_vehicle(plan, d)
    doc = plan_to_json(vm, pad_home(plan, d), firmware)
    m = doc["mission"]
    assert doc["fileType"] == "Plan" and m["firmwareType"] == {"ardupilot": 3, "px4": 12}[firmware]
    assert m["vehicleType"] == 2 and len(m["plannedHomePosition"]) == 3
    assert m["items"][0]["command"] == Command.NAV_TAKEOFF  # no home item in a .plan
    assert {it["frame"] for it in m["items"]} <= {2, 3}  # file convention: 3, not 6
    nulls = [p for it in m["items"] for p in it["params"] if p is None]
    assert (len(nulls) > 0) == (firmware == "px4")  # NaN yaw written as null; never for ArduPilot
    json.dumps(doc, allow_nan=False)
    polys = doc["geoFence"]["polygons"]
    assert [p["inclusion"] for p in polys] == [True, False] and len(polys[1]["polygon"]) == 3
    assert len(doc["rallyPoints"]["points"]) == 1


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_waypoints_round_trip_and_pymavlink(plan, firmware, tmp_path):
    export_plan_dir(plan, tmp_path, firmware=firmware)
    for d in plan.drones:
        vm = encode_vehicle(plan, d)
        home = pad_home(plan, d)
        text = (tmp_path / f"vehicle-{d.id}.waypoints").read_text()
        rows = read_wpl(text)
        sent = mission_for_firmware(vm, firmware, home)
        body = sent[1:] if firmware == "ardupilot" else sent
        assert rows[0].command == Command.NAV_WAYPOINT and rows[0].frame == 0 and rows[0].current == 1
        assert abs(rows[0].z - home[2]) < 1e-6
        assert same(rows[1:], body)
        loader = mavwp.MAVWPLoader()
        assert loader.load(str(tmp_path / f"vehicle-{d.id}.waypoints")) == len(body) + 1
        for k, it in enumerate(rows):
            w = loader.wp(k)
            assert (w.seq, w.command, w.frame, w.autocontinue) == (k, it.command, it.frame if k == 0 else 3
                                                                   if it.frame == 6 else it.frame, it.autocontinue)
            if it.frame in (0, 3, 5, 6):
                assert abs(w.x - it.x / 1e7) <= 1e-7 and abs(w.y - it.y / 1e7) <= 1e-7
            assert w.z == pytest.approx(it.z, abs=1e-6)
            for a, b in ((w.param1, it.param1), (w.param2, it.param2), (w.param4, it.param4)):
                assert (a != a and b != b) or a == pytest.approx(b)
    assert to_wpl(rows).splitlines()[0] == "QGC WPL 110"


def test_export_dir_and_fleet_json(plan, tmp_path):
    export_plan_dir(plan, tmp_path, firmware="px4", max_items=80)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(["fleet.json"] + [f"vehicle-{k}.{ext}" for k in range(3) for ext in ("plan", "waypoints")])
    fleet = read_fleet(tmp_path / "fleet.json")
    assert fleet.firmware == "px4" and fleet.max_items == 80 and fleet.speed_mps == plan.speed_mps
    assert [v.sysid for v in fleet.vehicles] == [1, 2, 3]
    assert fleet.vehicles[1].plan_file == "vehicle-1.plan" and fleet.vehicles[1].pad_m == plan.drones[1].pad_m
    assert fleet.vehicles[1].home == pytest.approx(pad_home(plan, plan.drones[1]))
    assert fleet.no_fly_zones == (ZONE,)
    raw = json.loads((tmp_path / "fleet.json").read_text())
    assert set(raw) >= {"scenario", "firmware", "origin", "limits", "area", "no_fly_zones", "max_items", "vehicles"}
    assert set(raw["vehicles"][0]) == {"id", "sysid", "plan_file", "waypoints_file", "pad_m", "home"}
    assert fleet_from_json(fleet.to_json()) == fleet
    missions, home = read_qgc_plan(tmp_path / "vehicle-2.plan")
    assert missions.vehicle_id == 2 and home == pytest.approx(fleet.vehicles[2].home)
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temp files


def test_failing_encode_writes_nothing(plan, tmp_path):
    bad = DroneTrajectory(id=9, pad_m=(0.0, 0.0), waypoints_m=((0, 0, 0), (1, 0, 0)), times_s=(0, 1),
                          presets_m=(None, None))
    broken = replace(plan, drones=(*plan.drones, bad))
    out = tmp_path / "out"
    with pytest.raises(EncodingError, match="drone 9"):
        export_plan_dir(broken, out)
    assert not out.exists() or not any(out.iterdir())
    with pytest.raises(EncodingError, match="unknown firmware"):
        render_plan_dir(plan, "betaflight")


def test_export_cli(plan, tmp_path, capsys):
    traj = tmp_path / "trajectories.json"
    write_plan(traj, plan)
    assert main(["export", str(traj), "--out", str(tmp_path / "d"), "--firmware", "px4"]) == 0
    assert "wrote 7 files for 3 vehicles (px4)" in capsys.readouterr().out
    assert read_fleet(tmp_path / "d" / "fleet.json").firmware == "px4"
    assert main(["export", str(tmp_path / "missing.json"), "--out", str(tmp_path / "e")]) == 2
    assert "cannot read" in capsys.readouterr().err


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.pop("mission"), "missing field mission"),
    (lambda d: d["mission"].pop("plannedHomePosition"), "missing field mission.plannedHomePosition"),
    (lambda d: d["mission"]["items"][2].update(params=[1, 2]), r"mission.items\[2\].params must have 7 values"),
    (lambda d: d["mission"]["items"][0]["params"].__setitem__(4, "north"), r"mission.items\[0\].params\[4\]"),
    (lambda d: d["mission"]["items"][1].pop("command"), r"missing field mission.items\[1\].command"),
    (lambda d: d["geoFence"]["polygons"][0].update(polygon=[[1, 2]]), r"geoFence.polygons\[0\].polygon needs"),
    (lambda d: d["rallyPoints"]["points"].append([1, 2]), r"rallyPoints.points\[1\] must be"),
    (lambda d: d.update(fileType="Mission"), "fileType must be 'Plan'"),
])
def test_malformed_plan_names_field(plan, mutate, message):
    d = plan.drones[0]
    doc = plan_to_json(encode_vehicle(plan, d), pad_home(plan, d), "ardupilot")
    mutate(doc)
    with pytest.raises(FileFormatError, match=message):
        read_qgc_plan(json.dumps(doc))


def test_malformed_plan_file_and_wpl_lines(tmp_path):
    bad = tmp_path / "vehicle-0.plan"
    bad.write_text("{not json")
    with pytest.raises(FileFormatError, match="vehicle-0.plan: not valid JSON"):
        read_qgc_plan(bad)
    with pytest.raises(FileFormatError, match="line 1: expected header"):
        read_wpl("QGC WPL 100\n")
    good = "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t52.5\t13.4\t34\t1\n"
    assert len(read_wpl(good)) == 1
    with pytest.raises(FileFormatError, match="line 3: expected 12 tab-separated fields, got 3"):
        read_wpl(good + "1\t0\t3\n")
    with pytest.raises(FileFormatError, match="line 3: LAT 'x' is not a number"):
        read_wpl(good + "1\t0\t3\t16\t0\t0\t0\t0\tx\t13.4\t30\t1\n")
    with pytest.raises(FileFormatError, match="line 3: INDEX 5 out of order"):
        read_wpl(good + "5\t0\t3\t16\t0\t0\t0\t0\t52.5\t13.4\t30\t1\n")


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(firmware="apm"), "firmware must be one of"),
    (lambda d: d["limits"].update(speed_mps=float("nan")), "limits.speed_mps must be a finite number"),
    (lambda d: d["vehicles"][1].update(sysid=1), r"vehicles\[1\].sysid 1 is used twice"),
    (lambda d: d["vehicles"][0].pop("home"), r"missing field vehicles\[0\].home"),
    (lambda d: d["vehicles"][0].update(plan_file="../x.plan"), r"vehicles\[0\].plan_file must be a plain"),
    (lambda d: d.update(max_items=0), "max_items must be a positive integer"),
])
def test_malformed_fleet_names_field(plan, tmp_path, mutate, message):
    export_plan_dir(plan, tmp_path)
    doc = json.loads((tmp_path / "fleet.json").read_text())
    mutate(doc)
    path = Path(tmp_path / "fleet.json")
    path.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match=message):
        read_fleet(path)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from gcs_planner.mission.encode import VehicleMissions, home_item  # noqa: E402
from gcs_planner.mission.items import Frame, MissionItem  # noqa: E402

_floats = st.floats(-1e6, 1e6, allow_nan=False, width=32)
_nav = st.builds(lambda c, p1, p4, lat, lon, z, nan4: MissionItem(
    seq=0, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=c, param1=p1, param4=math.nan if nan4 else p4,
    x=lat, y=lon, z=z), st.sampled_from([16, 21, 22]), _floats, _floats, st.integers(-900_000_000, 900_000_000),
    st.integers(-1_800_000_000, 1_800_000_000), _floats, st.booleans())
_do = st.builds(lambda c, p1, p2, p3, z: MissionItem(seq=0, frame=Frame.MISSION, command=c, param1=p1, param2=p2,
                                                     param3=p3, z=z), st.sampled_from([178, 205]), _floats,
                _floats, _floats, _floats)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.one_of(_nav, _do), min_size=1, max_size=12), st.sampled_from(FIRMWARES))
def test_random_items_round_trip_plan_and_wpl(items, firmware):
    """Any mission of these commands survives .plan and .waypoints (frames as sent, NaN, lat/lon to 1e-7)."""
    vm = VehicleMissions(vehicle_id=5, mission=tuple(it.with_seq(k) for k, it in enumerate(items)), fence=(),
                         rally=())
    home = (52.52, 13.405, 34.0)
    sent = mission_for_firmware(vm, firmware, home)
    back, home2, fw = read_qgc_plan_full(plan_to_text(vm, home, firmware))
    assert fw == firmware and home2 == home
    assert same(mission_for_firmware(back, firmware, home2), sent)
    assert back.mission == strip_home(sent, firmware)  # exact: ints, frames, NaN where they were
    rows = read_wpl(to_wpl(sent if firmware == "ardupilot" else (home_item(home), *sent)))
    assert same(rows[1:], strip_home(sent, firmware) if firmware == "ardupilot" else sent)
    assert same(rows[:1], (home_item(home),))
