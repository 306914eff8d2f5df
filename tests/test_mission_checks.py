"""Pre-upload checks: hand-built bad missions are refused with one message per item; clean ones pass."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest

from gcs_planner.cli.main import main
from gcs_planner.errors import CheckError, PlannerError
from gcs_planner.mission.checks import check_dir, check_missions, check_vehicle, raise_if_problems
from gcs_planner.mission.encode import VehicleMissions, encode_vehicle
from gcs_planner.mission.export import export_plan_dir, fleet_for_plan
from gcs_planner.mission.items import Command, MissionItem
from gcs_planner.mission.samples import sample_plan
from gcs_planner.planning.trajectories import DroneTrajectory, write_plan

ROOT = Path(__file__).resolve().parent.parent


def flight(points, speed=4.0, vid=3, pad=(5.0, 0.0)):
    """Pad -> straight up to the first point's altitude -> points -> back over the pad -> land."""
    px, py = pad
    wps = [(px, py, 0.0), (px, py, points[0][2]), *points, (px, py, points[-1][2]), (px, py, 0.0)]
    times = [0.0]
    for a, b in zip(wps, wps[1:], strict=False):
        times.append(times[-1] + max(math.dist(a, b) / speed, 0.5))
    return DroneTrajectory(id=vid, pad_m=pad, waypoints_m=tuple(wps), times_s=tuple(times),
                           presets_m=tuple(None for _ in wps))


def setup(drone, firmware="ardupilot", **plan_changes):
    plan = replace(sample_plan(1), drones=(drone,), **plan_changes)
    return plan, fleet_for_plan(plan, firmware), encode_vehicle(plan, drone)


def texts(problems):
    return [p.text for p in problems]


def find(problems, needle):
    hits = [p for p in texts(problems) if needle in p]
    assert hits, f"no problem containing {needle!r} in {texts(problems)}"
    return hits


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_clean_mission_accepted(firmware):
    plan = sample_plan(3, no_fly_zones=(((40.0, 40.0), (50.0, 40.0), (50.0, 50.0)),))
    fleet = fleet_for_plan(plan, firmware)
    for d in plan.drones:
        assert check_missions(encode_vehicle(plan, d), fleet) == []


def test_too_high():
    _, fleet, vm = setup(flight([(5.0, 20.0, 30.0), (15.0, 20.0, 61.0), (15.0, 30.0, 30.0)]))
    (msg,) = find(check_missions(vm, fleet), "above altitude_max_m")
    seq = next(it.seq for it in vm.mission if it.command == Command.NAV_WAYPOINT and it.z == 61.0) + 1  # +home
    assert msg == f"vehicle 3 seq {seq} NAV_WAYPOINT: altitude 61.0 m above altitude_max_m 50.0 by 11.0 m"
    px4 = check_missions(vm, fleet, firmware="px4")  # PX4 numbering: no home item
    assert find(px4, f"seq {seq - 1} NAV_WAYPOINT: altitude 61.0 m")


def test_takeoff_too_low():
    _, fleet, vm = setup(flight([(5.0, 20.0, 12.0), (15.0, 20.0, 30.0)]))
    (msg,) = find(check_missions(vm, fleet), "NAV_TAKEOFF")
    assert msg == "vehicle 3 seq 1 NAV_TAKEOFF: takeoff altitude 12.0 m below altitude_min_m 20.0 by 8.0 m"


def test_outside_fence():
    plan, fleet, vm = setup(flight([(5.0, 20.0, 30.0), (75.0, 20.0, 30.0), (15.0, 30.0, 30.0)]))
    assert plan.area_m[1][0] == 60.0
    problems = check_missions(vm, fleet)
    (msg,) = find(problems, "outside the inclusion fence by")
    assert msg.endswith("position (75.0, 20.0) m is outside the inclusion fence by 15.0 m")
    assert "NAV_WAYPOINT" in msg
    assert find(problems, "leaves the inclusion fence for 15.0 m")


def test_through_no_fly_zone():
    zone = ((20.0, 10.0), (30.0, 10.0), (30.0, 30.0), (20.0, 30.0))
    _, fleet, vm = setup(flight([(5.0, 20.0, 30.0), (45.0, 20.0, 30.0)]), no_fly_zones=(zone,))
    problems = check_missions(vm, fleet)
    msg, back = find(problems, "crosses no-fly zone 0")  # going out, and on the way back to the pad
    assert "NAV_WAYPOINT" in back
    assert msg.endswith("crosses no-fly zone 0 for 10.0 m")
    assert "NAV_WAYPOINT: leg from seq" in msg
    assert not [p for p in texts(problems) if "inside no-fly zone" in p]  # both ends are outside it
    # a waypoint inside the zone is named as such
    _, fleet, vm = setup(flight([(5.0, 20.0, 30.0), (25.0, 20.0, 30.0)]), no_fly_zones=(zone,))
    assert find(check_missions(vm, fleet), "is inside no-fly zone 0 by 5.00 m")


def test_waypoint_on_a_no_fly_border_is_refused():
    """Zones are closed: PX4's feasibility check calls a waypoint on the border inside, and so do we."""
    zone = ((20.0, 10.0), (30.0, 10.0), (30.0, 30.0), (20.0, 30.0))
    _, fleet, vm = setup(flight([(5.0, 20.0, 30.0), (20.0, 20.0, 30.0)]), no_fly_zones=(zone,))
    assert find(check_missions(vm, fleet), "on the border of no-fly zone 0")
    _, fleet, vm = setup(flight([(5.0, 20.0, 30.0), (19.5, 20.0, 30.0)]), no_fly_zones=(zone,))
    assert not [p for p in texts(check_missions(vm, fleet)) if "no-fly zone 0" in p]


def test_nan_and_infinite_values():
    _, fleet, vm = setup(flight([(5.0, 20.0, 30.0), (15.0, 20.0, 30.0)]))
    k = next(i for i, it in enumerate(vm.mission) if it.command == Command.NAV_WAYPOINT)
    items = list(vm.mission)
    items[k] = replace(items[k], z=math.nan)
    items[1] = replace(items[1], param1=math.inf)  # the mount item
    bad = replace(vm, mission=tuple(items))
    problems = check_missions(bad, fleet)
    assert find(problems, f"seq {k + 1} NAV_WAYPOINT: altitude nan is not finite")
    assert find(problems, "seq 2 DO_MOUNT_CONTROL: param1 is inf (not finite)")
    # NaN yaw: fine for PX4 on WAYPOINT/TAKEOFF/LAND, never for a speed item
    items[k] = replace(vm.mission[k])
    items[1] = vm.mission[1]
    s = next(i for i, it in enumerate(items) if it.command == Command.DO_CHANGE_SPEED)
    items[s] = replace(items[s], param4=math.nan)
    problems = check_missions(replace(vm, mission=tuple(items)), fleet, firmware="px4")
    assert texts(problems) == [f"vehicle 3 seq {s} DO_CHANGE_SPEED: param4 is NaN (not allowed here)"]


def test_too_far_for_battery():
    pts = [(5.0 + (i % 2) * 50.0, 5.0 + i * 2.0, 30.0) for i in range(25)]
    plan, fleet, vm = setup(flight(pts, speed=4.5))
    vc = check_vehicle(vm, fleet)
    total = vc.path_m
    assert total > 1200
    short = replace(fleet, limits=replace(fleet.limits, max_path_m=1000.0))
    (msg,) = find(check_missions(vm, short), "total path")
    assert f"total path {total:.1f} m above max_path_m 1000.0 by {total - 1000.0:.1f} m" in msg
    assert check_missions(vm, fleet) == []  # 2000 m is enough


def test_speed_spacing_takeoff_lat_count():
    _, fleet, vm = setup(flight([(5.0, 20.0, 30.0), (15.0, 20.0, 30.0), (15.0, 40.0, 30.0)]))
    items = list(vm.mission)
    s = next(i for i, it in enumerate(items) if it.command == Command.DO_CHANGE_SPEED)
    items[s] = replace(items[s], param2=7.2)
    w = [i for i, it in enumerate(items) if it.command == Command.NAV_WAYPOINT]
    items[w[1]] = replace(items[w[1]], x=items[w[0]].x, y=items[w[0]].y)  # on top of the previous waypoint
    items[w[2]] = replace(items[w[2]], x=95 * 10**7)
    problems = check_missions(replace(vm, mission=tuple(items)), fleet)
    assert find(problems, f"seq {s + 1} DO_CHANGE_SPEED: speed 7.20 m/s above speed_mps 5.00 by 2.20 m/s")
    assert find(problems, f"seq {w[1] + 1} NAV_WAYPOINT: only 0.000 m from seq {w[0] + 1}")
    assert find(problems, f"seq {w[2] + 1} NAV_WAYPOINT: latitude 95.0000000 deg is outside -90..90")
    items[w[0]] = replace(items[w[0]], param1=-3.0)
    assert find(check_missions(replace(vm, mission=tuple(items)), fleet),
                f"seq {w[0] + 1} NAV_WAYPOINT: hold -3 s outside 0..65535")
    no_takeoff = replace(vm, mission=tuple(it.with_seq(k) for k, it in enumerate(vm.mission[1:])))
    assert find(check_missions(no_takeoff, fleet), "seq 1 DO_MOUNT_CONTROL: the first item must be NAV_TAKEOFF")
    (count,) = find(check_missions(vm, fleet, max_items=5), "item count")
    assert count.startswith("vehicle 3 seq 5 ") and f"item count {len(vm.mission) + 1} above max_items 5 by" in count


def test_rtl_and_bad_fence_refused():
    _, fleet, vm = setup(flight([(5.0, 20.0, 30.0), (15.0, 20.0, 30.0)]))
    rtl = MissionItem(seq=len(vm.mission), frame=2, command=Command.NAV_RETURN_TO_LAUNCH)
    assert find(check_missions(replace(vm, mission=(*vm.mission, rtl)), fleet), "NAV_RETURN_TO_LAUNCH: RTL")
    fence = list(vm.fence)
    fence[2] = replace(fence[2], param1=5.0)
    assert find(check_missions(replace(vm, fence=tuple(fence)), fleet),
                "fence seq 0 FENCE_POLYGON_VERTEX_INCLUSION: vertex count param1 4")


def test_raise_if_problems_for_the_uploader():
    _, fleet, vm = setup(flight([(5.0, 20.0, 30.0), (15.0, 20.0, 61.0)]))
    raise_if_problems([])
    with pytest.raises(CheckError, match="mission refused before upload: vehicle 3 seq") as info:
        raise_if_problems(check_missions(vm, fleet))
    assert any("altitude 61.0 m" in line for line in info.value.problems)
    unknown = VehicleMissions(vehicle_id=42, mission=vm.mission, fence=vm.fence, rally=vm.rally)
    assert find(check_missions(unknown, fleet), "fleet.json has no vehicle 42")


def test_check_cli_dir_and_single_plan(tmp_path, capsys):
    good = sample_plan(2)
    export_plan_dir(good, tmp_path / "good", firmware="px4")
    assert main(["check", str(tmp_path / "good")]) == 0
    out = capsys.readouterr().out
    assert "check: ok" in out and "vehicle 1 (px4)" in out
    assert main(["check", str(tmp_path / "good" / "vehicle-1.plan"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is True and [v["vehicle_id"] for v in report["vehicles"]] == [1]
    bad_drone = flight([(5.0, 20.0, 30.0), (15.0, 20.0, 61.0)], vid=1)
    bad = replace(good, drones=(good.drones[0], bad_drone))
    export_plan_dir(bad, tmp_path / "bad")
    assert main(["check", str(tmp_path / "bad")]) == 1
    out = capsys.readouterr().out
    assert "NAV_WAYPOINT: altitude 61.0 m above altitude_max_m 50.0 by 11.0 m" in out and "REFUSED" in out
    assert main(["check", str(tmp_path / "bad"), "--json", "--max-items", "3"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is False and any("item count" in p["message"] for p in report["problems"])
    assert main(["check", str(tmp_path / "nowhere")]) == 2
    (tmp_path / "bad" / "vehicle-0.plan").write_text("{}")
    assert main(["check", str(tmp_path / "bad")]) == 2
    assert "fileType must be 'Plan'" in capsys.readouterr().err
    with pytest.raises(PlannerError, match="no fleet.json beside it"):
        (tmp_path / "lonely").mkdir()
        (tmp_path / "lonely" / "v.plan").write_text("{}")
        check_dir(tmp_path / "lonely" / "v.plan")


@pytest.mark.parametrize("scenario", ["paper-5", "paper-10"])
def test_paper_scenario_missions_accepted(scenario, tmp_path):
    """The paper scenarios' flights (the planner's reference flights: pads, presets, band) pass every check."""
    from gcs_planner.planning.service import plan_scenario
    from gcs_planner.world.scenario import load_scenario

    sc = load_scenario(ROOT / "missions" / f"{scenario}.toml")
    try:
        plan = plan_scenario(sc, method="trsco")
    except PlannerError:
        plan = plan_scenario(sc, method="reference")  # trsco not in this build yet
    write_plan(tmp_path / "trajectories.json", plan)
    for firmware in ("ardupilot", "px4"):
        out = tmp_path / firmware
        assert main(["export", str(tmp_path / "trajectories.json"), "--out", str(out), "--firmware", firmware]) == 0
        report = check_dir(out)
        assert report.ok, [p.text for p in report.problems]
        assert len(report.vehicles) == len(plan.drones)


def test_fence_must_hold_area_and_every_zone():
    zone = ((40.0, 40.0), (50.0, 40.0), (50.0, 50.0))
    _, fleet, vm = setup(flight([(5.0, 20.0, 30.0), (15.0, 20.0, 30.0)]), no_fly_zones=(zone,))
    assert check_missions(vm, fleet) == []
    inclusion_only = replace(vm, fence=vm.fence[:4])
    assert texts(check_missions(inclusion_only, fleet)) == [
        "vehicle 3: fence has no exclusion polygon for no-fly zone 0 of fleet.json"]
    moved = tuple(replace(it, x=it.x + 100) if it.command == Command.FENCE_POLYGON_VERTEX_INCLUSION else it
                  for it in vm.fence)  # ~1.1 m north
    assert find(check_missions(replace(vm, fence=moved), fleet), "no inclusion polygon matching the operating area")
    assert texts(check_missions(replace(vm, fence=()), fleet)) == [
        "vehicle 3: no fence: an inclusion fence (the operating area) is required unless the upload is mission-only"]
    assert check_missions(replace(vm, fence=()), fleet, mission_only=True) == []  # mission-only: no fence at all


def _moved(item, plan, x_m, y_m):
    from gcs_planner.geo import enu_to_geodetic
    from gcs_planner.mission.items import deg_to_e7

    lat, lon, _ = enu_to_geodetic(plan.origin, x_m, y_m, 0.0)
    return replace(item, x=deg_to_e7(lat), y=deg_to_e7(lon))


def test_takeoff_must_be_at_home_and_legs_start_there():
    """A copter climbs where it stands: a NAV_TAKEOFF whose lat/lon is not home is refused, and the first leg is
    checked from home (a zone between home and the first waypoint is caught even when the takeoff item says
    it climbs next to that waypoint)."""
    drone = flight([(5.0, 20.0, 30.0), (15.0, 20.0, 30.0)], pad=(5.0, 0.0))
    zone = ((3.0, 8.0), (7.0, 8.0), (7.0, 10.0), (3.0, 10.0))  # across pad -> first waypoint
    plan, fleet, vm = setup(drone, no_fly_zones=(zone,))
    assert find(check_missions(vm, fleet), "crosses no-fly zone 0")
    items = list(vm.mission)
    items[0] = _moved(items[0], plan, 5.0, 19.0)  # takeoff "next to" the first waypoint, past the zone
    sync = next(k for k, it in enumerate(items) if it.command == Command.NAV_WAYPOINT)
    items[sync] = _moved(items[sync], plan, 5.0, 19.0)
    problems = check_missions(replace(vm, mission=tuple(items)), fleet)
    assert find(problems, "seq 1 NAV_TAKEOFF: takeoff at (5.0, 19.0) m is 19.0 m from the vehicle's home (5.0, ")
    assert find(problems, "seq 3 NAV_WAYPOINT: leg from seq 1 crosses no-fly zone 0")  # home -> sync waypoint
    items[0] = _moved(vm.mission[0], plan, 5.3, 0.0)  # within 0.5 m: fine
    assert not [p for p in texts(check_missions(replace(vm, mission=tuple(items)), fleet)) if "takeoff at" in p]


def test_mission_must_end_with_land():
    _, fleet, vm = setup(flight([(5.0, 20.0, 30.0), (15.0, 20.0, 30.0)]))
    assert vm.mission[-1].command == Command.NAV_LAND and check_missions(vm, fleet) == []
    (msg,) = find(check_missions(replace(vm, mission=vm.mission[:-1]), fleet), "must be NAV_LAND")
    assert msg.startswith(f"vehicle 3 seq {len(vm.mission) - 1} NAV_WAYPOINT: the last item must be NAV_LAND")


def test_stale_or_missing_waypoints_file(tmp_path):
    plan = sample_plan(2)
    export_plan_dir(plan, tmp_path / "a")
    other = replace(plan, drones=(plan.drones[0], flight([(5.0, 20.0, 30.0), (15.0, 20.0, 30.0)], vid=1)))
    export_plan_dir(other, tmp_path / "b")
    (tmp_path / "a" / "vehicle-1.waypoints").write_text((tmp_path / "b" / "vehicle-1.waypoints").read_text())
    report = check_dir(tmp_path / "a")
    assert [p.text for p in report.problems] == [
        "vehicle 1: vehicle-1.waypoints has 9 items after home, the .plan 12: the files disagree (export again)"]
    (tmp_path / "a" / "vehicle-1.waypoints").unlink()
    assert [p.text for p in check_dir(tmp_path / "a").problems] == [
        "vehicle 1: vehicle-1.waypoints is missing (listed in fleet.json)"]
    assert check_dir(tmp_path / "b").ok
    lines = (tmp_path / "b" / "vehicle-1.waypoints").read_text().splitlines()
    cells = lines[6].split("\t")
    cells[10] = "44.0"  # row 5 (the first timed waypoint) edited by hand
    lines[6] = "\t".join(cells)
    (tmp_path / "b" / "vehicle-1.waypoints").write_text("\n".join(lines) + "\n")
    (msg,) = [p.text for p in check_dir(tmp_path / "b").problems]
    assert msg.startswith("vehicle 1 seq 5 NAV_WAYPOINT: vehicle-1.waypoints row 5 differs from the .plan")
