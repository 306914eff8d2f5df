"""Interop (issue 7, group 2): MAVSDK as the vehicle, our client (`gcs-planner upload`) as the ground station.

A MAVSDK ``ComponentType.AUTOPILOT`` system with ``MissionRawServer`` (what it receives arrives through
``subscribe_incoming_mission``) listens on udpin; ``gcs-planner upload --mission-only`` sends it a mission, reads
it back and must report it accepted; what MAVSDK received must equal what we sent. MAVSDK's heartbeat says
MAV_TYPE_GENERIC / MAV_AUTOPILOT_GENERIC, so this also proves our client does not filter vehicles by type (and
treats a non-ArduPilot autopilot with the px4 numbering: no home item). Without --mission-only, fence and rally
go the same way (see the last test: 4.1.0 does take them).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import json
import time
from pathlib import Path

import pytest
from interop_helpers import MavsdkVehicle, assert_items_equal, free_udp_port, write_verified_plan_dir

from gcs_planner.cli.main import main
from gcs_planner.mission.encode import mission_for_firmware, pad_home
from gcs_planner.mission.fleet_file import read_fleet
from gcs_planner.mission.items import MissionType

pytestmark = pytest.mark.timeout(90)

NO_FLY = (((20.0, 30.0), (30.0, 30.0), (30.0, 40.0), (20.0, 40.0)),)
FAST = ["--timeout-ms", "500", "--retries", "3", "--feasibility-wait-ms", "500"]


def test_mavsdk_heartbeat_is_a_generic_vehicle() -> None:
    """The premise of this file: MAVSDK's autopilot role does not say 'quadrotor' nor 'ArduPilot'/'PX4'."""
    from pymavlink import mavutil

    port = free_udp_port()
    with MavsdkVehicle(port, sysid=7):
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=245, source_component=190)
        try:
            heartbeat = None
            deadline = time.monotonic() + 10.0
            while heartbeat is None and time.monotonic() < deadline:
                conn.mav.heartbeat_send(6, 8, 0, 0, 4)
                heartbeat = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        finally:
            conn.close()
    assert heartbeat is not None, "MAVSDK vehicle sent no heartbeat"
    assert heartbeat.get_srcSystem() == 7
    assert heartbeat.type == mavutil.mavlink.MAV_TYPE_GENERIC
    assert heartbeat.autopilot == mavutil.mavlink.MAV_AUTOPILOT_GENERIC


def _sent(plan_dir: Path, vehicle_id: int):  # type: ignore[no-untyped-def]
    """What `gcs-planner upload plan_dir` sends vehicle_id: a PX4 fleet gets the plan fitted to PX4's motion."""
    from gcs_planner.service.upload import prepare_upload

    return prepare_upload(plan_dir).missions[vehicle_id]


def test_our_upload_reaches_a_mavsdk_vehicle_unchanged(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = write_verified_plan_dir(tmp_path, drones=2, firmware="px4")
    drone = plan.drones[1]
    fleet = read_fleet(tmp_path / "fleet.json")
    entry = fleet.vehicles[1]
    sent = mission_for_firmware(_sent(tmp_path, drone.id), "px4", pad_home(plan, drone))
    port = free_udp_port()
    with MavsdkVehicle(port, sysid=entry.sysid) as vehicle:
        code = main(["upload", str(tmp_path), "--vehicle", f"{entry.id}=udpout:127.0.0.1:{port}", "--mission-only",
                     "--json", *FAST])
        received = vehicle.wait_missions(1, timeout_s=5.0)
    out = json.loads(capsys.readouterr().out)
    assert code == 0, out
    [result] = out["vehicles"]
    assert result["accepted"] and result["result"] == "ACCEPTED", result
    assert result["sysid"] == entry.sysid and result["firmware"] == "px4"
    kinds = [(t["mission_type"], t["direction"], t["result"]) for t in result["transfers"]]
    assert kinds == [("MISSION", "upload", "ACCEPTED"), ("MISSION", "download", "ACCEPTED")]  # read back from MAVSDK
    assert len(received) == 1
    status, items = received[0]
    assert status == "SUCCESS"
    assert_items_equal(sent, items, xy_tol=0, what="mission MAVSDK received")
    assert [it.seq for it in items] == list(range(len(sent)))


def test_full_upload_fence_rally_mission_reach_a_mavsdk_vehicle(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    """Without --mission-only. Found here: mavsdk 4.1.0's MissionRawServer advertises MISSION_FENCE and
    MISSION_RALLY in AUTOPILOT_VERSION and hands fence and rally uploads to subscribe_incoming_mission too
    (items carry their mission_type), so the whole upload goes through and each list arrives unchanged."""
    plan = write_verified_plan_dir(tmp_path, drones=1, firmware="px4", no_fly_zones=NO_FLY)
    drone = plan.drones[0]
    entry = read_fleet(tmp_path / "fleet.json").vehicles[0]
    missions = _sent(tmp_path, drone.id)
    sent = mission_for_firmware(missions, "px4", pad_home(plan, drone))
    port = free_udp_port()
    with MavsdkVehicle(port, sysid=entry.sysid) as vehicle:
        code = main(["upload", str(tmp_path), "--vehicle", f"{entry.id}=udpout:127.0.0.1:{port}", "--json", *FAST])
        received = vehicle.wait_missions(3, timeout_s=5.0)
    out = json.loads(capsys.readouterr().out)
    [result] = out["vehicles"]
    assert code == 0 and result["accepted"], result
    assert [(t["mission_type"], t["direction"]) for t in result["transfers"]] == [
        (m, d) for m in ("FENCE", "RALLY", "MISSION") for d in ("upload", "download")]
    assert [status for status, _ in received] == ["SUCCESS"] * 3
    by_type = {items[0].mission_type: items for _, items in received}
    assert_items_equal(missions.fence, by_type[MissionType.FENCE], xy_tol=0, what="fence MAVSDK received")
    assert_items_equal(missions.rally, by_type[MissionType.RALLY], xy_tol=0, what="rally MAVSDK received")
    assert_items_equal(sent, by_type[MissionType.MISSION], xy_tol=0, what="mission MAVSDK received")


def test_three_mavsdk_vehicles_on_one_listening_link_are_told_apart_by_sysid(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Our shared-link mode against third-party vehicles: three MAVSDK autopilots call one udpin port of ours;
    the client finds each by the sysid in fleet.json and each vehicle receives its own mission only."""
    plan = write_verified_plan_dir(tmp_path, drones=3, firmware="px4")
    fleet = read_fleet(tmp_path / "fleet.json")
    sent = {d.id: mission_for_firmware(_sent(tmp_path, d.id), "px4", pad_home(plan, d)) for d in plan.drones}
    port = free_udp_port()
    vehicles = [MavsdkVehicle(0, sysid=e.sysid, url=f"udpout://127.0.0.1:{port}") for e in fleet.vehicles]
    try:
        args = [a for e in fleet.vehicles for a in ("--vehicle", f"{e.id}=udpin:127.0.0.1:{port}")]
        code = main(["upload", str(tmp_path), *args, "--mission-only", "--json", *FAST])
        received = [v.wait_missions(1, timeout_s=5.0) for v in vehicles]
    finally:
        for v in vehicles:
            v.close()
    out = json.loads(capsys.readouterr().out)
    assert code == 0, [(v["vehicle_id"], v["result"], v["reason"]) for v in out["vehicles"]]
    assert [v["sysid"] for v in out["vehicles"]] == [e.sysid for e in fleet.vehicles]
    for entry, got in zip(fleet.vehicles, received, strict=True):
        assert len(got) == 1, f"vehicle {entry.id} received {len(got)} missions"
        assert_items_equal(sent[entry.id], got[0][1], xy_tol=0, what=f"mission vehicle {entry.id} received")
