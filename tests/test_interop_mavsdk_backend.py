"""Interop (issue 7, group 5): `gcs-planner upload --backend mavsdk` leaves the vehicles with the same missions.

The same plan directory is uploaded to two stub fleets of the same profile, once with our own protocol client
(native backend) and once with MAVSDK's MissionRaw doing every transfer; the stub vehicles must end up holding
exactly the same mission, fence and rally items. Plus the backend's small pure pieces.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import json
import math
from pathlib import Path

import pytest
from interop_helpers import write_verified_plan_dir

from gcs_planner.errors import LinkError
from gcs_planner.mission.items import MissionItem, MissionType
from gcs_planner.service.mavsdk_backend import from_mavsdk_item, mark_current, mavsdk_url, to_mavsdk_item

pytestmark = pytest.mark.timeout(120)

NO_FLY = (((45.0, 40.0), (55.0, 40.0), (55.0, 50.0), (45.0, 50.0)), ((0.0, 45.0), (10.0, 45.0), (5.0, 55.0)))
FAST = ["--timeout-ms", "500", "--retries", "3", "--feasibility-wait-ms", "600"]


@pytest.mark.parametrize(("ours", "theirs"), [
    ("udpout:127.0.0.1:14550", "udpout://127.0.0.1:14550"),
    ("udpin:0.0.0.0:14551", "udpin://0.0.0.0:14551"),
    ("udpout://localhost:5760", "udpout://localhost:5760"),
    ("udp:127.0.0.1:14552", "udpin://127.0.0.1:14552"),
])
def test_connection_strings_translate_to_mavsdk_urls(ours: str, theirs: str) -> None:
    assert mavsdk_url(ours) == theirs


@pytest.mark.parametrize("bad", ["serial:/dev/ttyUSB0:57600", "udpout:127.0.0.1", "udpout:127.0.0.1:0",
                                 "tcp:127.0.0.1:5760", "udpout:127.0.0.1:99999", ""])
def test_bad_connection_strings_are_link_errors(bad: str) -> None:
    with pytest.raises(LinkError, match="mavsdk backend takes"):
        mavsdk_url(bad)


def test_items_cross_to_mavsdk_and_back_unchanged() -> None:
    item = MissionItem(seq=3, frame=6, command=16, param1=2.0, param2=0.5, param3=-1.0, param4=math.nan,
                       x=525201797, y=-134052210, z=25.25, autocontinue=1, current=0,
                       mission_type=MissionType.MISSION)
    back = from_mavsdk_item(to_mavsdk_item(item))
    assert math.isnan(back.param4)
    assert (back.seq, back.frame, back.command, back.x, back.y, back.z, back.param1, back.param2, back.param3) == \
        (3, 6, 16, 525201797, -134052210, 25.25, 2.0, 0.5, -1.0)
    fence = MissionItem(seq=0, frame=0, command=5001, param1=4.0, x=1, y=2, autocontinue=0,
                        mission_type=MissionType.FENCE)
    assert from_mavsdk_item(to_mavsdk_item(fence)).mission_type == MissionType.FENCE


def test_chunked_statustexts_are_reassembled_in_order() -> None:
    from types import SimpleNamespace

    from gcs_planner.service.mavsdk_backend import MessageLog

    log = MessageLog()

    def text(s: str, text_id: int = 0, chunk: int = 0) -> None:
        log.on_message(SimpleNamespace(message_name="STATUSTEXT", fields_json=json.dumps(
            {"severity": 4, "text": s, "id": text_id, "chunk_seq": chunk})))

    text("Mission rejected: item 0 altitude 27.0 m above the", 7, 0)
    text("short one")
    text(" ceiling 15.0 m", 7, 1)
    log.on_message(SimpleNamespace(message_name="MISSION_CURRENT", fields_json='{"mission_state": 1}'))
    assert log.texts_since(0.0) == ("Mission rejected: item 0 altitude 27.0 m above the ceiling 15.0 m",
                                    "short one")
    assert log.since(0.0, "MISSION_CURRENT") == [{"mission_state": 1}]


def test_repeated_downloaded_items_are_dropped_but_conflicting_ones_kept() -> None:
    from gcs_planner.service.mavsdk_backend import drop_repeated_items

    a, b, c = (MissionItem(seq=k, frame=6, command=16, x=k) for k in range(3))
    assert drop_repeated_items([a, b, a, b, c]) == (a, b, c)
    other_b = MissionItem(seq=1, frame=6, command=16, x=99)
    assert drop_repeated_items([a, b, other_b, c]) == (a, b, other_b, c)  # left for the comparison to refuse


def test_exactly_one_item_is_marked_current() -> None:
    items = [MissionItem(seq=k, frame=6, command=16, current=int(k == 2)) for k in range(4)]
    assert [it.current for it in mark_current(items)] == [1, 0, 0, 0]
    assert mark_current([]) == ()


# ------------------------------------------------------------------------------------ against stub fleets

def _upload(plan_dir: Path, fleet: object, backend: str, *extra: str) -> tuple[int, dict]:
    import io
    from contextlib import redirect_stdout

    from gcs_planner.cli.main import main

    vehicles = [a for k, (host, port) in enumerate(fleet.addresses)  # type: ignore[attr-defined]
                for a in ("--vehicle", f"{k}=udpout:{host}:{port}")]
    buf = io.StringIO()
    with redirect_stdout(buf):
        code = main(["upload", str(plan_dir), *vehicles, "--backend", backend, "--json", *FAST, *extra])
    return code, json.loads(buf.getvalue())


def _holdings(fleet: object) -> list[dict[str, list[dict]]]:
    """Every vehicle's stored mission, fence and rally, without the `current` flag (MissionRaw insists on
    marking seq 0 current; the vehicle ignores the flag on upload)."""
    def strip(rows: list[dict]) -> list[dict]:
        return [{k: v for k, v in r.items() if k != "current"} for r in rows]

    return [{name: strip(fleet.stored_mission(k, t))  # type: ignore[attr-defined]
             for name, t in (("mission", 0), ("fence", 1), ("rally", 2))}
            for k in range(len(fleet.sysids))]  # type: ignore[attr-defined]


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_mavsdk_backend_leaves_the_same_missions_as_ours(tmp_path: Path, profile: str) -> None:
    from sitl_stub import FleetConfig, StubFleet

    write_verified_plan_dir(tmp_path, drones=3, firmware=profile, no_fly_zones=NO_FLY)
    config = FleetConfig(vehicles=3, profile=profile, homes_file=str(tmp_path / "fleet.json"), no_space_s=0.3)
    held: dict[str, list] = {}
    results: dict[str, dict] = {}
    for backend in ("native", "mavsdk"):
        with StubFleet(config) as fleet:
            code, out = _upload(tmp_path, fleet, backend)
            assert code == 0, [(v["vehicle_id"], v["result"], v["reason"]) for v in out["vehicles"]]
            held[backend] = _holdings(fleet)
            results[backend] = out
    for k in range(3):
        assert held["mavsdk"][k] == held["native"][k], f"vehicle {k} holds different items after the two backends"
        assert len(held["native"][k]["mission"]) >= 8 and len(held["native"][k]["fence"]) == 4 + 4 + 3
        assert len(held["native"][k]["rally"]) == 1
    for out in results.values():
        assert all(v["accepted"] and v["firmware"] == profile for v in out["vehicles"])
        kinds = [[(t["mission_type"], t["direction"]) for t in v["transfers"]] for v in out["vehicles"]]
        assert all(k == [(m, d) for m in ("FENCE", "RALLY", "MISSION") for d in ("upload", "download")]
                   for k in kinds)


@pytest.mark.parametrize(("profile", "result"), [("ardupilot", "MAVSDK_"), ("px4", "FEASIBILITY")])
def test_mavsdk_backend_reports_a_refusing_vehicle_and_the_others_accept(tmp_path: Path, profile: str,
                                                                         result: str) -> None:
    """Vehicle 1's altitude ceiling is below the plan: ArduPilot refuses the item at upload (MAVSDK folds
    INVALID_PARAM7 into its own result), PX4 accepts and then drops the mission in its feasibility check."""
    from sitl_stub import FleetConfig, StubFleet

    write_verified_plan_dir(tmp_path, drones=3, firmware=profile)
    config = FleetConfig(vehicles=3, profile=profile, homes_file=str(tmp_path / "fleet.json"), no_space_s=0.3,
                         overrides={1: {"altitude_ceiling_m": 15.0}})
    with StubFleet(config) as fleet:
        code, out = _upload(tmp_path, fleet, "mavsdk")
    by_id = {v["vehicle_id"]: v for v in out["vehicles"]}
    assert code == 1
    assert by_id[0]["accepted"] and by_id[2]["accepted"]
    bad = by_id[1]
    assert not bad["accepted"] and bad["result"].startswith(result) and bad["mission_type"] == "MISSION", bad
    assert "ceiling" in bad["reason"], bad  # the vehicle's STATUSTEXT reaches the report


def test_repeated_mavsdk_uploads_leak_no_threads_or_sockets(tmp_path: Path) -> None:
    """Each upload opens its own MAVSDK instance (C++ threads, a UDP socket) and must give all of it back."""
    import os as _os

    from gcs_planner.mission.encode import encode_vehicle
    from gcs_planner.mission.fleet_file import read_fleet
    from gcs_planner.service.mavsdk_backend import MavsdkBackend
    from gcs_planner.service.results import UploadOptions, VehicleTarget
    from sitl_stub import FleetConfig, StubFleet

    if not _os.path.isdir("/proc/self/task"):
        pytest.skip("needs /proc")
    plan = write_verified_plan_dir(tmp_path, drones=1, firmware="px4")
    entry = read_fleet(tmp_path / "fleet.json").vehicles[0]
    missions = encode_vehicle(plan, plan.drones[0])
    backend = MavsdkBackend((), UploadOptions(feasibility_wait_s=0.2, capability_timeout_s=1.0))

    def resources() -> tuple[int, int]:
        return len(_os.listdir("/proc/self/task")), len(_os.listdir("/proc/self/fd"))

    with StubFleet(FleetConfig(vehicles=1, profile="px4", homes_file=str(tmp_path / "fleet.json"))) as fleet:
        host, port = fleet.addresses[0]
        target = VehicleTarget(entry.id, f"udpout:{host}:{port}", entry.sysid, entry.home)
        assert backend.upload(target, missions).accepted
        before = resources()
        for _ in range(3):
            assert backend.upload(target, missions).accepted
        after = resources()
    assert after == before, f"threads/fds before {before}, after 3 more uploads {after}"


def test_unreachable_vehicle_is_a_timeout_result_not_an_exception() -> None:
    from gcs_planner.mission.encode import encode_vehicle, pad_home
    from gcs_planner.mission.samples import sample_plan
    from gcs_planner.service.mavsdk_backend import MavsdkBackend
    from gcs_planner.service.results import UploadOptions, VehicleTarget

    plan = sample_plan(1)
    drone = plan.drones[0]
    from interop_helpers import free_udp_port

    target = VehicleTarget(0, f"udpout:127.0.0.1:{free_udp_port()}", 1, pad_home(plan, drone))
    result = MavsdkBackend((), UploadOptions(heartbeat_timeout_s=0.5)).upload(target, encode_vehicle(plan, drone))
    assert not result.accepted and result.result == "TIMEOUT"
    assert "no heartbeat from system 1" in result.reason and result.elapsed_s < 5.0


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_on_a_lossy_link_mavsdk_uploads_end_verified_or_clearly_failed(tmp_path: Path, seed: int) -> None:
    """5 % loss, duplication and reordering each way (the stub's faults). MAVSDK 4.1.0's own transfer often gives
    up there (TIMEOUT; PROTOCOL_ERROR on duplicates; its download can even return a duplicated item twice, which
    the backend drops); whatever happens, a vehicle reported accepted holds exactly the plan's items, and a
    failure says what failed."""
    from interop_helpers import stored_to_items

    from gcs_planner.mission.encode import encode_vehicle, mission_for_firmware
    from gcs_planner.mission.fleet_file import read_fleet
    from gcs_planner.protocol.readback import compare_readback, strip_vehicle_home
    from gcs_planner.service.mavsdk_backend import MavsdkBackend
    from gcs_planner.service.results import UploadOptions, VehicleTarget
    from sitl_stub import FleetConfig, StubFleet

    profile = "ardupilot" if seed % 2 else "px4"
    plan = write_verified_plan_dir(tmp_path, drones=1, firmware=profile)
    entry = read_fleet(tmp_path / "fleet.json").vehicles[0]
    missions = encode_vehicle(plan, plan.drones[0])
    config = FleetConfig(vehicles=1, profile=profile, homes_file=str(tmp_path / "fleet.json"), no_space_s=0.0,
                         loss=0.05, duplicate=0.05, reorder=0.05, seed=seed)
    with StubFleet(config) as fleet:
        host, port = fleet.addresses[0]
        target = VehicleTarget(entry.id, f"udpout:{host}:{port}", entry.sysid, entry.home)
        result = MavsdkBackend((), UploadOptions(feasibility_wait_s=0.3, capability_timeout_s=2.0,
                                                heartbeat_timeout_s=5.0)).upload(target, missions)
        stored = {t: stored_to_items(fleet.stored_mission(0, t), t) for t in (0, 1, 2)}
    if result.accepted:
        sent = mission_for_firmware(missions, profile, entry.home)
        assert compare_readback(strip_vehicle_home(sent, profile, 0), strip_vehicle_home(stored[0], profile, 0),
                                profile) is None
        assert compare_readback(missions.fence, stored[1], profile) is None
        assert compare_readback(missions.rally, stored[2], profile) is None
    else:
        assert result.result != "ACCEPTED" and result.reason, result
        assert result.result.startswith("MAVSDK_") or result.result in ("TIMEOUT", "READBACK_MISMATCH"), result
