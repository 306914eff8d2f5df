"""Upload service against sitl_stub over the other link shapes: one shared udpin link for the whole fleet (vehicles
told apart by sysid), MAVLink 2 signing, and the upload benchmark at a small size."""

from __future__ import annotations

import socket
from pathlib import Path

from _e2e_plans import strip_plan

from gcs_planner.link.connection import MavLink
from gcs_planner.mission.export import export_plan_dir
from gcs_planner.mission.fleet_file import read_fleet
from gcs_planner.service.backend import NativeBackend
from gcs_planner.service.results import UploadOptions, VehicleTarget
from gcs_planner.service.upload import prepare_from, upload_fleet
from gcs_planner.service.upload_bench import bench_uploads
from sitl_stub import FleetConfig, StubFleet

FAST = UploadOptions(timeout_s=0.5, retries=3, feasibility_wait_s=0.3, heartbeat_timeout_s=3.0,
                     capability_timeout_s=1.0, no_space_wait_s=2.0)


def _prepared(tmp_path: Path, n: int, profile: str):  # noqa: ANN202
    plan = strip_plan(n)
    export_plan_dir(plan, tmp_path, profile)
    fleet = read_fleet(tmp_path / "fleet.json")
    return prepare_from(plan, fleet), fleet


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_one_shared_udpin_link_for_three_vehicles(tmp_path: Path) -> None:
    prepared, fleet = _prepared(tmp_path, 3, "px4")
    port = _free_port()
    conn = f"udpin:127.0.0.1:{port}"
    targets = [VehicleTarget(v.id, conn, v.sysid, v.home) for v in fleet.vehicles]
    backend = NativeBackend(targets, FAST)
    try:
        backend.session(targets[0])  # binds the udpin socket before the vehicles start talking to it
        cfg = FleetConfig(vehicles=3, profile="px4", homes_file=str(tmp_path / "fleet.json"),
                          gcs=("127.0.0.1", port))
        with StubFleet(cfg) as stub:
            res = upload_fleet(prepared, targets, FAST, backend=backend)
            report = stub.report()
        links = {id(s.channel.link) for s in backend.sessions.values()}
    finally:
        backend.close()
    assert len(links) == 1  # one socket for the fleet
    assert res.all_accepted, [(v.vehicle_id, v.result, v.reason) for v in res.vehicles]
    assert [v.sysid for v in res.vehicles] == [v.sysid for v in fleet.vehicles]
    for sv, v in zip(report["vehicles"], fleet.vehicles, strict=True):
        ups = [t for t in sv["transfers"] if t["direction"] == "upload" and t["mission_type"] == 0]
        assert ups and ups[-1]["result"] == "ACCEPTED"
        assert len(sv["mission"]) == len(prepared.missions[v.id].mission)


def test_signed_link_accepted_and_unsigned_refused(tmp_path: Path) -> None:
    from dataclasses import replace

    prepared, fleet = _prepared(tmp_path, 1, "ardupilot")
    key = bytes(range(32))
    cfg = FleetConfig(vehicles=1, homes_file=str(tmp_path / "fleet.json"), signing_key=key, no_space_s=0.3)
    with StubFleet(cfg) as stub:
        (h, p), = stub.addresses
        targets = [VehicleTarget(0, f"udpout:{h}:{p}", stub.sysids[0], fleet.vehicles[0].home)]
        signed = upload_fleet(prepared, targets, replace(FAST, signing_key=key))
        unsigned = upload_fleet(prepared, targets, replace(FAST, heartbeat_timeout_s=1.0))
        counters = stub.report()["vehicles"][0]["counters"]
    assert signed.all_accepted, signed.vehicles[0].reason
    assert not unsigned.all_accepted and unsigned.vehicles[0].result == "TIMEOUT"
    assert counters["unsigned_rejected"] > 0


def test_mavlink_link_closes_cleanly() -> None:
    link = MavLink("udpin:127.0.0.1:0")
    assert link.local_address[1] > 0
    link.close()
    link.close()  # idempotent


def test_upload_bench_small() -> None:
    rep = bench_uploads([1, 3], 20, runs=1)
    assert [r.vehicles for r in rep.rows] == [1, 3]
    assert all(r.all_accepted and r.median_s > 0 and r.items_per_s > 0 for r in rep.rows)
    assert rep.rows[0].growth == 1.0


def test_lossy_duplicating_reordering_link_still_uploads(tmp_path: Path) -> None:
    from dataclasses import replace

    for profile in ("ardupilot", "px4"):
        prepared, fleet = _prepared(tmp_path / profile, 3, profile)
        cfg = FleetConfig(vehicles=3, profile=profile, homes_file=str(tmp_path / profile / "fleet.json"),
                          loss=0.05, duplicate=0.05, reorder=0.05, seed=7, no_space_s=0.3)
        with StubFleet(cfg) as stub:
            targets = [VehicleTarget(v.id, f"udpout:{h}:{p}", s, v.home)
                       for v, (h, p), s in zip(fleet.vehicles, stub.addresses, stub.sysids, strict=True)]
            res = upload_fleet(prepared, targets, replace(FAST, timeout_s=0.15, retries=10))
        assert res.all_accepted, [(profile, v.vehicle_id, v.result, v.reason) for v in res.vehicles]
        assert sum(t.retries for v in res.vehicles for t in v.transfers) > 0  # the faults really happened


def _free_port_block(n: int) -> int:
    """A base port P with P..P+n-1 free right now (bounded attempts)."""
    import random

    rng = random.Random()
    for _ in range(50):
        base = rng.randrange(20000, 60000)
        socks = []
        try:
            for k in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free block of UDP ports")


def test_stub_cli_and_upload_cli_with_fleet_base_port(tmp_path: Path) -> None:
    import json
    import subprocess
    import sys

    from gcs_planner.planning.trajectories import write_plan

    plan = strip_plan(2)
    write_plan(tmp_path / "trajectories.json", plan)
    export_plan_dir(plan, tmp_path, "px4")
    base = _free_port_block(2)
    stub = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--vehicles", "2", "--base-port", str(base),
                             "--profile", "px4", "--homes", str(tmp_path / "fleet.json"), "--duration-s", "30",
                             "--report", str(tmp_path / "stub.json")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        up = subprocess.run([sys.executable, "-m", "gcs_planner", "upload", str(tmp_path), "--fleet-base-port",
                             str(base), "--json", "--feasibility-wait-ms", "300", "--timeout-ms", "500"],
                            capture_output=True, text=True, timeout=60)
    finally:
        stub.terminate()
        stub.wait(10)
    assert up.returncode == 0, up.stderr
    out = json.loads(up.stdout)
    assert out["all_accepted"] and [v["sysid"] for v in out["vehicles"]] == [1, 2]
    report = json.loads((tmp_path / "stub.json").read_text())
    assert all(len(v["mission"]) > 0 for v in report["vehicles"])


def test_heartbeat_is_requested_not_waited_for() -> None:
    import time

    from gcs_planner.link.driver import VehicleSession

    with StubFleet(FleetConfig(vehicles=1, profile="px4")) as stub:
        (h, p), = stub.addresses
        took = []
        for _ in range(3):  # the stub's own heartbeats come once a second; a request is answered at once
            with MavLink(f"udpout:{h}:{p}") as link:
                s = VehicleSession(link.channel(None))
                t0 = time.monotonic()
                assert s.wait_heartbeat(2.0, expected_sysid=stub.sysids[0])
                took.append(time.monotonic() - t0)
                assert s.sysid == stub.sysids[0] and s.firmware == "px4"
    assert sorted(took)[1] < 0.3, took
