"""Interop (issue 7, group 3): MAVSDK's own QGroundControl importer reads every .plan we write to our items.

The expected items come from the encoder (encode_vehicle + mission_for_firmware), not from our own .plan
reader, so a bug shared by our writer and reader cannot hide. Covers what tests/test_mission_mavsdk_import.py
(the mission-files engineer's) may leave out: both firmware profiles, exclusion polygons in the fence, rally
points, and every vehicle's file in a plan directory. No network: MAVSDK gets a 'raw://' connection.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pathlib import Path

import pytest
from interop_helpers import MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4, assert_items_equal, mavsdk_import

from gcs_planner.mission.encode import encode_vehicle, mission_for_firmware, pad_home
from gcs_planner.mission.export import export_plan_dir
from gcs_planner.mission.fleet_file import read_fleet
from gcs_planner.mission.items import Command, MissionType
from gcs_planner.mission.samples import sample_plan

AUTOPILOT = {"ardupilot": MAV_AUTOPILOT_ARDUPILOTMEGA, "px4": MAV_AUTOPILOT_PX4}
NO_FLY = (((20.0, 30.0), (30.0, 30.0), (30.0, 40.0), (20.0, 40.0)),
          ((40.0, 5.0), (46.0, 5.0), (43.0, 12.0)))


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_every_plan_file_imports_to_our_items(tmp_path: Path, firmware: str) -> None:
    plan = sample_plan(3, no_fly_zones=NO_FLY)
    export_plan_dir(plan, tmp_path, firmware)
    fleet = read_fleet(tmp_path / "fleet.json")
    assert len(fleet.vehicles) == 3
    for drone, entry in zip(plan.drones, fleet.vehicles, strict=True):
        expected = encode_vehicle(plan, drone)
        sent = mission_for_firmware(expected, firmware, pad_home(plan, drone))
        mission, fence, rally = mavsdk_import((tmp_path / entry.plan_file).read_text(), AUTOPILOT[firmware])
        # ArduPilot: MAVSDK prepends the home item itself, from plannedHomePosition, as mission_for_firmware does.
        assert_items_equal(sent, mission, what=f"{firmware} vehicle {drone.id} mission")
        assert_items_equal(expected.fence, fence, what=f"{firmware} vehicle {drone.id} fence")
        assert_items_equal(expected.rally, rally, what=f"{firmware} vehicle {drone.id} rally")
        assert all(it.mission_type == MissionType.FENCE for it in fence)
        assert all(it.mission_type == MissionType.RALLY for it in rally)
        # The fence really holds the operating area and both no-fly zones, vertex counts on every vertex.
        commands = [it.command for it in fence]
        assert commands.count(Command.FENCE_POLYGON_VERTEX_INCLUSION) == 4
        assert commands.count(Command.FENCE_POLYGON_VERTEX_EXCLUSION) == 4 + 3
        assert {int(it.param1) for it in fence if it.command == Command.FENCE_POLYGON_VERTEX_EXCLUSION} == {3, 4}
        assert len(rally) == 1 and rally[0].command == Command.NAV_RALLY_POINT


def test_ardupilot_import_has_home_first_and_px4_none(tmp_path: Path) -> None:
    """The difference between the profiles is exactly the home item (seq 0, at the pad, altitude AMSL)."""
    plan = sample_plan(1)
    drone = plan.drones[0]
    home = pad_home(plan, drone)
    texts = {}
    for firmware in ("ardupilot", "px4"):
        out = tmp_path / firmware
        export_plan_dir(plan, out, firmware)
        texts[firmware] = (out / "vehicle-0.plan").read_text()
    ardu, _, _ = mavsdk_import(texts["ardupilot"], MAV_AUTOPILOT_ARDUPILOTMEGA)
    px4, _, _ = mavsdk_import(texts["px4"], MAV_AUTOPILOT_PX4)
    assert len(ardu) == len(px4) + 1
    assert ardu[0].command == Command.NAV_WAYPOINT
    assert abs(ardu[0].x / 1e7 - home[0]) < 2e-7 and abs(ardu[0].y / 1e7 - home[1]) < 2e-7
    assert abs(ardu[0].z - home[2]) < 0.01
    assert px4[0].command == Command.NAV_TAKEOFF and ardu[1].command == Command.NAV_TAKEOFF
