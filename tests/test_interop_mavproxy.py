"""Interop (issue 7, group 4): MAVProxy 1.8.75 as the ground station loads our .waypoints into the stub.

MAVProxy listens (``--master=udpin:``), the ardupilot-profile stub vehicle sends its heartbeats there, and
MAVProxy is driven through stdin as a person would type: wait for 'online system', ``wp load FILE``, wait for
'Got MISSION_ACK: TYPE_MISSION: ACCEPTED', ``exit``. The stub must then hold the same items as the encoder made
(row 0 of the file is home, which ArduPilot replaces with its own). MAVProxy truncates coordinates to 1e-7 deg
steps, hence the 1e-7 degree tolerance.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import time
from pathlib import Path

import pytest
from interop_helpers import MavProxy, assert_items_equal, free_udp_port, mavproxy_command, stored_to_items

from gcs_planner.mission.encode import encode_vehicle, mission_for_firmware, pad_home
from gcs_planner.mission.export import export_plan_dir
from gcs_planner.mission.fleet_file import read_fleet
from gcs_planner.mission.items import MissionType
from gcs_planner.mission.samples import sample_plan

pytestmark = [pytest.mark.timeout(120),
              pytest.mark.skipif(mavproxy_command() is None and not os.environ.get("CI"),
                                 reason="MAVProxy not installed (.ci/run installs it)")]


def test_mavproxy_loads_our_waypoints_into_an_ardupilot_stub(tmp_path: Path) -> None:
    from sitl_stub import FleetConfig, StubFleet

    plan = sample_plan(2)
    out = tmp_path / "plan"
    export_plan_dir(plan, out, "ardupilot")
    fleet_file = read_fleet(out / "fleet.json")
    drone, entry = plan.drones[1], fleet_file.vehicles[1]
    home = pad_home(plan, drone)
    expected = mission_for_firmware(encode_vehicle(plan, drone), "ardupilot", home)
    waypoints = out / entry.waypoints_file
    assert waypoints.read_text().startswith("QGC WPL 110")

    port = free_udp_port()
    workdir = tmp_path / "mavproxy"
    workdir.mkdir()
    with StubFleet(FleetConfig(vehicles=1, profile="ardupilot", sysid_base=entry.sysid, gcs=("127.0.0.1", port),
                               homes=(home,), no_space_s=0.3)) as fleet:
        proxy = MavProxy(f"udpin:127.0.0.1:{port}", workdir)
        try:
            proxy.expect(r"online system \d+", timeout_s=30.0)
            time.sleep(0.4)  # past the stub's NO_SPACE window after boot
            proxy.send(f"wp load {waypoints}")
            proxy.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED", timeout_s=30.0)
            # The vehicle stores the items before it sends the ACK MAVProxy printed.
            stored = stored_to_items(fleet.stored_mission(0, MissionType.MISSION), MissionType.MISSION)
            transfers = fleet.report()["vehicles"][0]["transfers"]
        finally:
            proxy.close()

    assert not any("Traceback" in line for line in proxy.lines), "\n".join(proxy.lines)
    # Row 0 is home (ArduPilot keeps its own, here the same pad); rows 1.. are the plan's items, to 1e-7 degree.
    assert len(stored) == len(expected)
    assert_items_equal(expected[:1], stored[:1], xy_tol=1, what="home row")
    uploads = [t for t in transfers if t["direction"] == "upload"]
    assert uploads and uploads[-1]["result"] == "ACCEPTED" and uploads[-1]["count"] == len(expected), transfers
    assert uploads[-1]["gcs"][0] == 255  # it was MAVProxy (sysid 255) that uploaded, not one of ours
    assert_items_equal(expected[1:], stored[1:], xy_tol=1, what="mission MAVProxy uploaded",
                       stored_by="ardupilot")
