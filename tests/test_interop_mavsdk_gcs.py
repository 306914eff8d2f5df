"""Interop (issue 7, group 1): MAVSDK as the ground station, sitl_stub as the vehicle.

MAVSDK (mavsdk 4.1.0, native binding) listens with ``udpin://`` and the stub sends its heartbeats there
(FleetConfig.gcs). MissionRaw uploads a geofence, rally points and a mission to stub vehicles of both profiles
(ardupilot through MAVSDK's legacy MISSION_REQUEST path, which MAVSDK accepts only from an ArduPilot
heartbeat), downloads them back, and the stub's own stored items are compared too. Three vehicles on one MAVSDK
connection: MAVSDK sends every system's traffic to every peer it has seen, so each stub vehicle must keep only
what targets its own system id.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import time

import pytest
from interop_helpers import assert_items_equal, free_udp_port, mavsdk_ground_station, stored_to_items, wait_systems

from gcs_planner.mission.encode import encode_vehicle, mission_for_firmware, pad_home
from gcs_planner.mission.items import Command, MissionItem, MissionType
from gcs_planner.mission.samples import sample_plan
from gcs_planner.service.mavsdk_backend import from_mavsdk_item, mark_current, to_mavsdk_item

pytestmark = pytest.mark.timeout(90)

NO_FLY = (((20.0, 30.0), (30.0, 30.0), (30.0, 40.0), (20.0, 40.0)),)
NO_SPACE_S = 0.3  # the ardupilot stub refuses uploads this long after start, like ArduPilot after boot


def _upload_with_boot_wait(call: object, items: list, timeout_s: float = 5.0) -> None:
    """MissionRaw upload; retried while the freshly started ArduPilot-like vehicle still answers NO_SPACE."""
    from mavsdk.plugins.mission_raw import MissionRawError

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            call(items)  # type: ignore[operator]
            return
        except MissionRawError as exc:
            if exc.result.name != "TOO_MANY_MISSION_ITEMS" or time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _stub_items(fleet: object, index: int, mission_type: int) -> tuple[MissionItem, ...]:
    return stored_to_items(fleet.stored_mission(index, mission_type), mission_type)  # type: ignore[attr-defined]


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_mavsdk_uploads_fence_rally_mission_and_downloads_them_equal(profile: str) -> None:
    from mavsdk.plugins.mission_raw import MissionRaw

    from sitl_stub import FleetConfig, StubFleet

    plan = sample_plan(1, no_fly_zones=NO_FLY)
    drone = plan.drones[0]
    home = pad_home(plan, drone)
    missions = encode_vehicle(plan, drone)
    mission = mission_for_firmware(missions, profile, home)
    port = free_udp_port()
    with mavsdk_ground_station(f"udpin://127.0.0.1:{port}") as mavsdk, \
            StubFleet(FleetConfig(vehicles=1, profile=profile, gcs=("127.0.0.1", port), homes=(home,),
                                  no_space_s=NO_SPACE_S)) as fleet:
        system = wait_systems(mavsdk, [fleet.sysids[0]], timeout_s=10.0)[fleet.sysids[0]]
        raw = MissionRaw(system)
        _upload_with_boot_wait(raw.upload_geofence, [to_mavsdk_item(i) for i in missions.fence])
        raw.upload_rally_points([to_mavsdk_item(i) for i in missions.rally])
        raw.upload_mission([to_mavsdk_item(i) for i in mark_current(mission)])

        got_mission = tuple(from_mavsdk_item(i) for i in raw.download_mission())
        got_fence = tuple(from_mavsdk_item(i) for i in raw.download_geofence())
        got_rally = tuple(from_mavsdk_item(i) for i in raw.download_rallypoints())
        stub_mission = _stub_items(fleet, 0, MissionType.MISSION)
        stub_fence = _stub_items(fleet, 0, MissionType.FENCE)
        stub_rally = _stub_items(fleet, 0, MissionType.RALLY)
        raw.destroy()

    # Read back through MAVSDK, and what the vehicle itself holds.
    body = slice(1, None) if profile == "ardupilot" else slice(0, None)  # ardupilot: seq 0 is the vehicle's home
    assert_items_equal(mission[body], got_mission[body], what=f"{profile} mission via MAVSDK download",
                       stored_by=profile)
    assert_items_equal(missions.fence, got_fence, what=f"{profile} fence via MAVSDK download",
                       stored_by=profile)
    assert_items_equal(missions.rally, got_rally, what=f"{profile} rally via MAVSDK download",
                       stored_by=profile)
    assert_items_equal(mission[body], stub_mission[body], what=f"{profile} mission stored by the stub",
                       stored_by=profile)
    assert_items_equal(missions.fence, stub_fence, what=f"{profile} fence stored by the stub",
                       stored_by=profile)
    assert_items_equal(missions.rally, stub_rally, what=f"{profile} rally stored by the stub",
                       stored_by=profile)
    assert len(got_mission) == len(mission)
    if profile == "ardupilot":
        assert got_mission[0].command == Command.NAV_WAYPOINT  # home
        assert abs(got_mission[0].x / 1e7 - home[0]) < 1e-6 and abs(got_mission[0].y / 1e7 - home[1]) < 1e-6
    assert any(it.command == Command.FENCE_POLYGON_VERTEX_EXCLUSION for it in got_fence)


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_three_vehicles_on_one_mavsdk_each_get_only_their_own_mission(profile: str) -> None:
    from mavsdk.plugins.mission_raw import MissionRaw

    from sitl_stub import FleetConfig, StubFleet

    plan = sample_plan(3)
    homes = tuple(pad_home(plan, d) for d in plan.drones)
    sent = [mission_for_firmware(encode_vehicle(plan, d), profile, h) for d, h in zip(plan.drones, homes,
                                                                                        strict=True)]
    assert len({tuple((it.x, it.y, it.z) for it in m) for m in sent}) == 3  # three different missions
    port = free_udp_port()
    with mavsdk_ground_station(f"udpin://127.0.0.1:{port}") as mavsdk, \
            StubFleet(FleetConfig(vehicles=3, profile=profile, gcs=("127.0.0.1", port), homes=homes,
                                  no_space_s=NO_SPACE_S)) as fleet:
        systems = wait_systems(mavsdk, fleet.sysids, timeout_s=10.0)
        plugins = [MissionRaw(systems[s]) for s in fleet.sysids]
        for k, raw in enumerate(plugins):
            _upload_with_boot_wait(raw.upload_mission, [to_mavsdk_item(i) for i in mark_current(sent[k])])
        downloaded = [tuple(from_mavsdk_item(i) for i in raw.download_mission()) for raw in plugins]
        stored = [_stub_items(fleet, k, MissionType.MISSION) for k in range(3)]
        report = fleet.report()
        for raw in plugins:
            raw.destroy()

    body = slice(1, None) if profile == "ardupilot" else slice(0, None)
    for k in range(3):
        assert_items_equal(sent[k][body], stored[k][body], what=f"{profile} vehicle {k} stored mission",
                           stored_by=profile)
        assert_items_equal(sent[k][body], downloaded[k][body], what=f"{profile} vehicle {k} downloaded mission",
                           stored_by=profile)
        uploads = [t for t in report["vehicles"][k]["transfers"]
                   if t["direction"] == "upload" and t["result"] == "ACCEPTED"]
        assert len(uploads) == 1, report["vehicles"][k]["transfers"]  # its own upload only
    # MAVSDK really did put the other systems' traffic on each vehicle's socket, and the vehicles dropped it.
    assert sum(v["counters"]["ignored_other_target"] for v in report["vehicles"]) > 0
