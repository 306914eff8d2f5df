"""Interop (issue 7, group 3): MAVSDK's QGroundControl importer and our .plan files agree, both ways.

tests/test_mission_mavsdk_import.py (the mission-files engineer's) already imports export_plan_dir's files for
both profiles, fence with one exclusion polygon, and rally. This file covers what it leaves out:

* the user's path: files written by the ``gcs-planner export`` command and found through fleet.json's
  ``plan_file`` names, with polygons of different vertex counts (param1 per polygon);
* the other direction: .plan files that QGroundControl (or a person) wrote, with fence circles, several
  polygons, several rally points and an ArduPilot firmware type, read by our reader (read_qgc_plan) to the same
  items MAVSDK's importer gives.

The expected items come from the encoder or from MAVSDK, never from the code under test alone. No network:
MAVSDK gets a 'raw://' connection fed one HEARTBEAT.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import json
from pathlib import Path

import pytest
from interop_helpers import MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4, assert_items_equal, mavsdk_import

from gcs_planner.cli.main import main
from gcs_planner.mission.encode import encode_vehicle, home_item, mission_for_firmware, pad_home
from gcs_planner.mission.fleet_file import read_fleet
from gcs_planner.mission.items import Command
from gcs_planner.mission.qgc_plan import read_qgc_plan
from gcs_planner.mission.samples import sample_plan
from gcs_planner.planning.trajectories import write_plan

pytestmark = pytest.mark.timeout(60)

AUTOPILOT = {"ardupilot": MAV_AUTOPILOT_ARDUPILOTMEGA, "px4": MAV_AUTOPILOT_PX4}
# A square and a triangle: each polygon's vertices carry its own vertex count in param1.
NO_FLY = (((20.0, 30.0), (30.0, 30.0), (30.0, 40.0), (20.0, 40.0)),
          ((40.0, 5.0), (46.0, 5.0), (43.0, 12.0)))
REFERENCE_PLAN = Path(__file__).resolve().parents[2] / "shared" / "reference" / "example.plan"


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_files_of_the_export_command_import_in_mavsdk(tmp_path: Path, firmware: str) -> None:
    plan = sample_plan(3, no_fly_zones=NO_FLY)
    write_plan(tmp_path / "trajectories.json", plan)
    out = tmp_path / "files"
    assert main(["export", str(tmp_path / "trajectories.json"), "--out", str(out), "--firmware", firmware]) == 0
    fleet = read_fleet(out / "fleet.json")
    assert fleet.firmware == firmware and len(fleet.vehicles) == 3
    for drone, entry in zip(plan.drones, fleet.vehicles, strict=True):
        expected = encode_vehicle(plan, drone)
        mission, fence, rally = mavsdk_import((out / entry.plan_file).read_text(), AUTOPILOT[firmware])
        # ArduPilot: MAVSDK prepends the home item from plannedHomePosition, as mission_for_firmware does.
        assert_items_equal(mission_for_firmware(expected, firmware, pad_home(plan, drone)), mission,
                           what=f"{firmware} vehicle {drone.id} mission")
        assert_items_equal(expected.fence, fence, what=f"{firmware} vehicle {drone.id} fence")
        assert_items_equal(expected.rally, rally, what=f"{firmware} vehicle {drone.id} rally")
        excl = [it for it in fence if it.command == Command.FENCE_POLYGON_VERTEX_EXCLUSION]
        assert [int(it.param1) for it in excl] == [4] * 4 + [3] * 3
        assert sum(it.command == Command.FENCE_POLYGON_VERTEX_INCLUSION for it in fence) == 4


def _qgc_document() -> dict:
    """A .plan as QGroundControl writes one for ArduPilot, with what our writer never produces."""
    lat, lon = 52.52, 13.405
    return {
        "fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
        "mission": {"version": 2, "firmwareType": 3, "vehicleType": 2, "cruiseSpeed": 15, "hoverSpeed": 5,
                    "globalPlanAltitudeMode": 1, "plannedHomePosition": [lat, lon, 34.0],
                    "items": [
                        {"type": "SimpleItem", "autoContinue": True, "command": 22, "doJumpId": 1, "frame": 3,
                         "params": [0, 0, 0, 0, lat, lon, 25]},
                        {"type": "SimpleItem", "autoContinue": True, "command": 178, "doJumpId": 2, "frame": 2,
                         "params": [1, 4.5, -1, 0, 0, 0, 0]},
                        {"type": "SimpleItem", "autoContinue": True, "command": 16, "doJumpId": 3, "frame": 3,
                         "params": [3, 0, 0, 0, lat + 0.0003, lon + 0.00025, 30]},
                        {"type": "SimpleItem", "autoContinue": True, "command": 21, "doJumpId": 4, "frame": 3,
                         "params": [0, 0, 0, 0, lat, lon, 0]}]},
        "geoFence": {"version": 2,
                     "circles": [{"version": 1, "inclusion": True, "circle": {"center": [lat, lon], "radius": 300}},
                                 {"version": 1, "inclusion": False,
                                  "circle": {"center": [lat + 0.001, lon], "radius": 20.5}}],
                     "polygons": [{"version": 1, "inclusion": False,
                                   "polygon": [[lat + 0.0005, lon], [lat + 0.0005, lon + 0.0003],
                                               [lat + 0.0007, lon + 0.0001]]},
                                  {"version": 1, "inclusion": True,
                                   "polygon": [[lat - 0.002, lon - 0.002], [lat - 0.002, lon + 0.002],
                                               [lat + 0.002, lon + 0.003], [lat + 0.003, lon],
                                               [lat + 0.002, lon - 0.002]]}]},
        "rallyPoints": {"version": 2, "points": [[lat, lon, 30.0], [lat + 0.0004, lon - 0.0002, 40.0]]},
    }


@pytest.mark.parametrize("source", ["reference", "qgc-ardupilot"])
def test_our_reader_agrees_with_mavsdk_on_foreign_plan_files(source: str) -> None:
    if source == "reference":
        if not REFERENCE_PLAN.is_file():
            pytest.skip(f"{REFERENCE_PLAN} not present")
        text, autopilot = REFERENCE_PLAN.read_text(), MAV_AUTOPILOT_PX4
    else:
        text, autopilot = json.dumps(_qgc_document()), MAV_AUTOPILOT_ARDUPILOTMEGA
    missions, home = read_qgc_plan(text)
    mission, fence, rally = mavsdk_import(text, autopilot)
    expected_mission = missions.mission
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:  # MAVSDK's ArduPilot import starts with the home item
        expected_mission = (home_item(home), *missions.mission)
    assert_items_equal(expected_mission, mission, what=f"{source} mission")
    assert_items_equal(missions.fence, fence, what=f"{source} fence")
    assert_items_equal(missions.rally, rally, what=f"{source} rally")
    assert any(it.command in (Command.FENCE_CIRCLE_INCLUSION, Command.FENCE_CIRCLE_EXCLUSION) for it in fence)
    if source == "qgc-ardupilot":
        assert len(rally) == 2 and len(fence) == 2 + 3 + 5
