"""Aborted uploads and competing ground stations.

- px4 profile, ground station KILLED mid-mission-upload (the real `gcs-planner upload` in a child process,
  SIGKILL): the vehicle keeps its previous mission intact (atomic), a fresh client reads it back unchanged; a
  re-upload then installs the new one.
- ardupilot profile, vehicle UNREACHABLE mid-upload (a relay stops forwarding): the client ends with a bounded
  TIMEOUT and reports that the vehicle's mission is now incomplete (not atomic), which the stub confirms; a
  re-upload restores a complete, read-back-verified mission.
- two ground stations upload to one vehicle at once: the second is DENIED, the first completes, and the vehicle
  holds exactly the first one's items (no interleaving).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

from _e2e_plans import strip_plan
from _reliability_net import MSG_MISSION_ITEM_INT, UdpProxy

from gcs_planner.link.connection import MavLink
from gcs_planner.link.driver import VehicleSession
from gcs_planner.mission.export import export_plan_dir
from gcs_planner.mission.items import MissionItem
from gcs_planner.planning.trajectories import Plan, write_plan
from gcs_planner.planning.verify import verify_plan
from gcs_planner.protocol.transfer import Download, TransferConfig
from gcs_planner.service.results import FleetResult, UploadOptions, VehicleTarget
from gcs_planner.service.upload import upload_fleet
from gcs_planner.service.upload_bench import BENCH_HOME, bench_mission, same_mission_upload

REPO = Path(__file__).resolve().parent.parent
FAST = UploadOptions(mission_only=True, feasibility_wait_s=0.0, timeout_s=0.3, retries=2, heartbeat_timeout_s=3.0)


def _higher(plan: Plan, dz_m: float) -> Plan:
    """The same plan with every airborne waypoint dz_m higher (a different mission, still verified)."""
    drones = tuple(replace(d, waypoints_m=tuple((x, y, z + dz_m if z > 0 else z) for x, y, z in d.waypoints_m))
                   for d in plan.drones)
    p = replace(plan, drones=drones)
    assert plan.metrics is not None
    return p.with_metrics(replace(plan.metrics, verified=verify_plan(p).ok))


def _plan_dir(d: Path, plan: Plan, firmware: str) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    write_plan(d / "trajectories.json", plan)
    export_plan_dir(plan, d, firmware)
    return d


def _core(items: list[dict]) -> list[tuple]:
    return [(it["command"], it["x"], it["y"], round(it["z"], 2)) for it in items]


def _upload(conn: str, mission: tuple[MissionItem, ...], options: UploadOptions = FAST,
            sysid: int | None = None) -> FleetResult:
    return upload_fleet(same_mission_upload([0], mission), [VehicleTarget(0, conn, sysid, BENCH_HOME)], options)


def _download(addr: tuple[str, int], mission_type: int = 0) -> tuple[MissionItem, ...] | None:
    """A fresh ground station reads the vehicle's list back (None when the download fails)."""
    with MavLink(f"udpout:{addr[0]}:{addr[1]}", gcs_sysid=247) as link:
        sess = VehicleSession(link.channel(None))
        if not sess.wait_heartbeat(3.0):
            return None
        res = sess.run(Download(mission_type, TransferConfig(timeout_s=0.3, retries=3)))
        return res.items if res.ok else None


def test_px4_keeps_previous_mission_when_ground_station_is_killed(tmp_path: Path) -> None:
    from sitl_stub import FleetConfig, StubFleet

    plan_a = strip_plan(1)
    plan_b = _higher(plan_a, 3.0)
    assert plan_b.metrics is not None and plan_b.metrics.verified
    dir_a = _plan_dir(tmp_path / "a", plan_a, "px4")
    dir_b = _plan_dir(tmp_path / "b", plan_b, "px4")
    cfg = FleetConfig(vehicles=1, profile="px4", homes_file=str(dir_a / "fleet.json"), latency_ms=30.0)
    cli = [sys.executable, "-m", "gcs_planner", "upload", "--timeout-ms", "300", "--feasibility-wait-ms", "0",
           "--json", "--mission-only"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    with StubFleet(cfg) as stub, UdpProxy(stub.addresses[0]) as relay:
        conn = f"0=udpout:{relay.address[0]}:{relay.address[1]}"
        done = subprocess.run([*cli, str(dir_a), "--vehicle", conn], env=env, capture_output=True, timeout=60)
        assert done.returncode == 0, done.stdout.decode()[-800:] + done.stderr.decode()[-800:]
        mission_a = stub.stored_mission(0)
        assert len(mission_a) > 5
        items_before = relay.counts[MSG_MISSION_ITEM_INT]
        gcs = subprocess.Popen([*cli, str(dir_b), "--vehicle", conn], env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 30.0
            while relay.counts[MSG_MISSION_ITEM_INT] < items_before + 3 and time.monotonic() < deadline:
                time.sleep(0.005)
            assert relay.counts[MSG_MISSION_ITEM_INT] >= items_before + 3, "mission upload never started"
            gcs.send_signal(signal.SIGKILL)  # the ground station dies mid-upload
            gcs.wait(timeout=10)
        finally:
            if gcs.poll() is None:
                gcs.kill()
                gcs.wait(timeout=10)
        sv = stub.report()["vehicles"][0]
        assert sv["transfers"][-1]["result"] == "PENDING"  # killed before the end: the vehicle still waits
        assert _core(stub.stored_mission(0)) == _core(mission_a)  # atomic: the old mission is untouched
        # the vehicle gives up on the dead ground station (px4: silently, 5 s) and keeps mission A
        assert stub.wait_until(lambda r: r["vehicles"][0]["transfers"][-1]["result"] != "PENDING", 8.0)
        sv = stub.report()["vehicles"][0]
        assert sv["mission_state"] != "NO_MISSION"
        back = _download(stub.addresses[0])
        assert back is not None and [(i.command, i.x, i.y, round(i.z, 2)) for i in back] == _core(mission_a)
        # a re-upload installs the new mission
        redo = subprocess.run([*cli, str(dir_b), "--vehicle", conn], env=env, capture_output=True, timeout=60)
        assert redo.returncode == 0, redo.stdout.decode()[-800:]
        mission_b = stub.stored_mission(0)
    assert _core(mission_b) != _core(mission_a) and len(mission_b) == len(mission_a)


def test_ardupilot_unreachable_mid_upload_reported_incomplete_then_restored() -> None:
    from sitl_stub import FleetConfig, StubFleet

    mission_a = bench_mission(40)
    mission_b = tuple(replace(it, z=it.z + 7.0) for it in mission_a)
    with StubFleet(FleetConfig(vehicles=1, profile="ardupilot", no_space_s=0.0)) as stub, \
            UdpProxy(stub.addresses[0]) as relay:
        conn = f"udpout:{relay.address[0]}:{relay.address[1]}"
        first = _upload(conn, mission_a)
        assert first.all_accepted, first.vehicles[0].reason
        stored_a = stub.stored_mission(0)
        relay.cut_after_items(relay.counts[MSG_MISSION_ITEM_INT] + 15)  # the link dies 15 items into upload B
        t0 = time.monotonic()
        cut = _upload(conn, mission_b)
        took = time.monotonic() - t0
        v = cut.vehicles[0]
        partial = stub.stored_mission(0)
        relay.restore()
        redo = _upload(conn, mission_b)
        stored_b = stub.stored_mission(0)
    assert relay.is_cut is False
    assert not v.accepted and v.result == "TIMEOUT", (v.result, v.reason)
    assert "incomplete" in v.reason and "re-upload" in v.reason, v.reason
    assert took < 15.0  # bounded
    # the stub confirms: non-atomic, its mission is now a mixture of B's first items and A's tail
    assert _core(partial) != _core(stored_a)
    # wire seq 0 is home; 15 items went through (home + B's first 14), then A's tail
    assert _core(partial[1:15]) == [(i.command, i.x, i.y, round(i.z, 2)) for i in mission_b[:14]]
    assert _core(partial[15:]) == _core(stored_a[15:len(partial)])
    assert redo.all_accepted, redo.vehicles[0].reason
    assert [(i.command, i.x, i.y, round(i.z, 2)) for i in mission_b] == _core(stored_b[1:])


def test_second_ground_station_denied_first_completes_no_interleaving() -> None:
    from sitl_stub import FleetConfig, StubFleet

    mission_a = bench_mission(60)
    mission_b = tuple(replace(it, z=it.z + 5.0) for it in mission_a)
    opts = replace(FAST, timeout_s=1.0, retries=3)
    with StubFleet(FleetConfig(vehicles=1, profile="px4", latency_ms=40.0)) as stub:
        conn = f"udpout:{stub.addresses[0][0]}:{stub.addresses[0][1]}"
        results: dict[str, FleetResult] = {}
        first = threading.Thread(target=lambda: results.setdefault("a", _upload(conn, mission_a, opts)))
        first.start()
        busy = stub.wait_until(lambda r: any(t["direction"] == "upload" and t["result"] == "PENDING"
                                             for t in r["vehicles"][0]["transfers"]), 10.0)
        second = _upload(conn, mission_b, replace(opts, gcs_sysid=246))
        first.join(timeout=60)
        stored = stub.stored_mission(0)
        transfers = stub.report()["vehicles"][0]["transfers"]
    assert busy and not first.is_alive()
    b = second.vehicles[0]
    assert not b.accepted and b.result == "DENIED", (b.result, b.reason)
    assert "DENIED" in b.reason
    a = results["a"].vehicles[0]
    assert a.accepted, a.reason
    assert [(i.command, i.x, i.y, round(i.z, 2)) for i in mission_a] == _core(stored)  # A's items only
    denied = [t for t in transfers if t["result"] == "DENIED"]
    assert len(denied) == 1 and denied[0]["gcs"][0] == 246
    assert [t["gcs"][0] for t in transfers if t["result"] == "ACCEPTED" and t["direction"] == "upload"] == [245]
