"""Against the real autopilot: ArduCopter 4.7 SITL from ../shared/ardupilot/ (or $GCS_ARDUCOPTER), several
instances side by side, each in its own working directory with its own instance number and ports.

* storage: our missions read back by ArduCopter's storage rules; a mission changed behind the upload's back (a
  moved waypoint, a hold, an altitude 2 cm off) is refused;
* the paper-5 and paper-10 fleets fly on the plan's clock (gcs-planner's fly --sim arducopter path), judged from
  the positions the vehicles report; for paper-5 an independent listener on each vehicle's second link
  (serial1) records the same positions and computes the closest approach its own way.

Skipped, with the reason, where the binary is absent. Every wait is bounded.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs_planner.service.arducopter_sitl import ArduCopterFleet, find_binary

BINARY = find_binary()
pytestmark = [pytest.mark.skipif(BINARY is None, reason="ArduCopter SITL binary not found: put it at "
                                 "../shared/ardupilot/arducopter or set $GCS_ARDUCOPTER"),
              pytest.mark.timeout(600)]
MISSIONS = Path(__file__).parents[1] / "missions"


class Listener:
    """An independent ground station on each vehicle's serial1: heartbeats, asks for GLOBAL_POSITION_INT at
    10 Hz on that link, records (its time_boot s, lat, lon, relative alt) per sysid. Raw pymavlink only."""

    def __init__(self, ports: dict[int, int]) -> None:
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil

        self.conns = {sysid: mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=251,
                                                        source_component=190) for sysid, port in ports.items()}
        self.samples: dict[int, list[tuple[float, float, float, float]]] = {s: [] for s in ports}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Listener:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        for c in self.conns.values():
            c.close()

    def _run(self) -> None:
        last = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last > 1.0:
                last = now
                for sysid, c in self.conns.items():
                    c.mav.heartbeat_send(6, 8, 0, 0, 4)
                    c.mav.command_long_send(sysid, 1, 511, 0, 33, 100_000, 0, 0, 0, 0, 0)
            for sysid, c in self.conns.items():
                while True:
                    msg = c.recv_match(type="GLOBAL_POSITION_INT", blocking=False)
                    if msg is None:
                        break
                    if msg.get_srcSystem() == sysid:
                        self.samples[sysid].append((msg.time_boot_ms / 1000.0, msg.lat / 1e7, msg.lon / 1e7,
                                                    msg.relative_alt / 1000.0))
            time.sleep(0.005)

    def closest_approach(self, origin, homes: dict[int, tuple[float, float, float]]) -> float:  # type: ignore[no-untyped-def]
        """Its own way: each vehicle's track from its lift-off (the fleet lifts off together), on a 20 ms grid."""
        import pymap3d

        tracks = {}
        for sysid, rows in self.samples.items():
            a = np.array(sorted(set(rows)))
            a = a[(a[:, 1] != 0.0) | (a[:, 2] != 0.0)]  # before its GPS fix a vehicle reports lat/lon 0, 0
            up = np.flatnonzero(a[:, 3] > 0.5)
            assert up.size, f"sysid {sysid} never left the ground"
            e, n, _ = pymap3d.geodetic2enu(a[:, 1], a[:, 2], origin.alt_amsl_m, origin.lat_deg, origin.lon_deg,
                                           origin.alt_amsl_m)
            z = a[:, 3] + homes[sysid][2] - origin.alt_amsl_m
            tracks[sysid] = (a[:, 0] - a[up[0], 0], np.column_stack([e, n, z]))
        best = np.inf
        ids = sorted(tracks)
        for i, p in enumerate(ids):
            for q in ids[i + 1:]:
                (ta, pa), (tb, pb) = tracks[p], tracks[q]
                grid = np.arange(max(ta[0], tb[0]), min(ta[-1], tb[-1]), 0.02)
                da = np.column_stack([np.interp(grid, ta, pa[:, k]) for k in range(3)])
                db = np.column_stack([np.interp(grid, tb, pb[:, k]) for k in range(3)])
                best = min(best, float(np.linalg.norm(da - db, axis=1).min()))
        return best


def _prepared(tmp_path: Path, scenario: str):  # type: ignore[no-untyped-def]
    from gcs_planner.mission.fleet_file import read_fleet
    from gcs_planner.service.fly import plan_for
    from gcs_planner.service.plan_dir import write_plan_dir
    from gcs_planner.service.upload import prepare_from

    plan, _ = plan_for(MISSIONS / scenario, "trsco", firmware="ardupilot")
    write_plan_dir(plan, tmp_path, "ardupilot", plot=False)
    fleet = read_fleet(tmp_path / "fleet.json")
    return prepare_from(plan, fleet), fleet


def test_arducopter_keeps_our_missions_by_its_storage_rules_and_a_changed_one_is_refused(tmp_path: Path) -> None:
    from gcs_planner.mission.encode import mission_for_firmware
    from gcs_planner.protocol.readback import compare_readback, strip_vehicle_home
    from gcs_planner.protocol.transfer import Download, Upload
    from gcs_planner.service.backend import NativeBackend
    from gcs_planner.service.results import UploadOptions, VehicleTarget

    prepared, fleet = _prepared(tmp_path, "paper-5.toml")
    v = fleet.vehicles[0]
    with ArduCopterFleet([v.home], [v.sysid], speedup=5.0) as sitl:
        target = VehicleTarget(v.id, sitl.vehicles[0].connection, v.sysid, v.home)
        be = NativeBackend([target], UploadOptions(heartbeat_timeout_s=20.0))
        try:
            res = be.upload(target, prepared.missions[v.id])
            assert res.accepted, res  # fence, rally, mission uploaded and each read back by ArduPilot's rules
            assert res.fence is not None and res.fence["enabled"] and res.fence["FENCE_ENABLE"] == 1.0
            sent = mission_for_firmware(prepared.missions[v.id], "ardupilot", v.home)
            sess = be.sessions[v.id]
            # the vehicle's mission changed behind the upload's back (uploaded raw over the same link), then
            # compared with what was sent: every change beyond ArduPilot's own storage rounding is seen
            for change in ("moved", "hold", "altitude"):
                items = list(sent)
                k = next(i for i, it in enumerate(items) if it.command == 16 and i > 2)
                it = items[k]
                items[k] = (replace(it, x=it.x + 100) if change == "moved" else       # ~1.1 m north
                            replace(it, param1=it.param1 + 1.0) if change == "hold" else
                            replace(it, z=it.z + 0.02))
                up = sess.run(Upload(tuple(items), 0))
                assert up.ok, up
                down = sess.run(Download(0))
                assert down.ok, down
                m = compare_readback(strip_vehicle_home(sent, "ardupilot", 0),
                                     strip_vehicle_home(down.items, "ardupilot", 0), "ardupilot")
                assert m is not None and m.seq == k - 1, (change, m)
            # and the unchanged mission, uploaded again, reads back clean
            assert sess.run(Upload(sent, 0)).ok
            down = sess.run(Download(0))
            assert compare_readback(strip_vehicle_home(sent, "ardupilot", 0),
                                    strip_vehicle_home(down.items, "ardupilot", 0), "ardupilot") is None
        finally:
            be.close()


def _check(res, plan, fleet, required_m: float) -> dict:  # type: ignore[no-untyped-def]
    assert res.all_completed, [(v.vehicle_id, v.result, v.reason, v.flight) for v in res.vehicles]
    fig = res.figures
    planned = plan.flight.min_separation_m
    assert fig["min_separation_m"] >= required_m and fig["min_separation_m"] >= planned - 1.0, (fig, planned)
    assert fig["max_spread_s"] <= 3.0, fig["max_spread_s"]
    assert fig["flight_time_ratio"] <= 1.25, fig["flight_time_ratio"]
    for v in fig["vehicles"]:
        assert v["landing_offset_m"] <= 0.5, v
    for v in res.vehicles:
        assert v.fence is not None and v.fence["enabled"]
    return fig


def test_paper5_fleet_flies_on_the_plans_clock_on_arducopter(tmp_path: Path) -> None:
    from gcs_planner.service.results import UploadOptions, VehicleTarget
    from gcs_planner.service.upload import upload_fleet

    prepared, fleet = _prepared(tmp_path, "paper-5.toml")
    homes = [v.home for v in fleet.vehicles]
    sysids = [v.sysid for v in fleet.vehicles]
    with ArduCopterFleet(homes, sysids, speedup=5.0, listeners=True) as sitl:
        targets = [VehicleTarget(v.id, s.connection, v.sysid, v.home) for v, s in zip(fleet.vehicles, sitl.vehicles,
                                                                                     strict=True)]
        with Listener({s.sysid: s.listener_port for s in sitl.vehicles}) as listener:  # type: ignore[misc]
            res = upload_fleet(prepared, targets, UploadOptions(heartbeat_timeout_s=20.0), fly=True,
                               flight_timeout_s=300.0)
        fig = _check(res, prepared.plan, fleet, prepared.plan.limits.separation_m)
        theirs = listener.closest_approach(prepared.plan.origin, {v.sysid: v.home for v in fleet.vehicles})
    assert abs(theirs - fig["min_separation_m"]) <= 1.0, (theirs, fig["min_separation_m"])


def test_paper10_fleet_flies_on_the_plans_clock_on_arducopter(tmp_path: Path) -> None:
    from gcs_planner.service.fly import fly

    rep = fly(MISSIONS / "paper-10.toml", tmp_path, speedup=5.0, sim="arducopter")
    assert rep.ok, [(v.vehicle_id, v.result, v.reason, v.flight) for v in rep.fleet.vehicles]
    from gcs_planner.planning.trajectories import read_plan

    plan = read_plan(tmp_path / "trajectories.json")
    _check(rep.fleet, plan, None, rep.separation_required_m)


def test_paper5_fleet_uploads_reads_back_and_starts_through_a_lossy_relay(tmp_path: Path) -> None:
    """30 % loss each way between gcs-planner and every ArduCopter (sitl_stub.relay on the wire, defaults, no
    tuning flags): fence, rally and mission uploaded and read back, the fence enabled, the fleet started and
    flown to the end, judged from the positions that came through the same lossy links."""
    from gcs_planner.service.arducopter_sitl import free_udp_port
    from gcs_planner.service.results import UploadOptions, VehicleTarget
    from gcs_planner.service.upload import upload_fleet
    from sitl_stub.faults import FaultSpec
    from sitl_stub.relay import FaultyRelay

    prepared, fleet = _prepared(tmp_path, "paper-5.toml")
    homes = [v.home for v in fleet.vehicles]
    sysids = [v.sysid for v in fleet.vehicles]
    relays: list[FaultyRelay] = []
    with ArduCopterFleet(homes, sysids, speedup=5.0) as sitl:
        try:
            targets = []
            for k, (v, s) in enumerate(zip(fleet.vehicles, sitl.vehicles, strict=True)):
                gcs_port = free_udp_port()
                relays.append(FaultyRelay(("127.0.0.1", gcs_port), FaultSpec(loss=0.3), seed=100 + k,
                                          listen_port=s.gcs_port).start())
                targets.append(VehicleTarget(v.id, f"udpin:127.0.0.1:{gcs_port}", v.sysid, v.home))
            t0 = time.monotonic()
            res = upload_fleet(prepared, targets, UploadOptions(heartbeat_timeout_s=30.0), fly=True,
                               flight_timeout_s=300.0)
            wall = time.monotonic() - t0
        finally:
            for r in relays:
                r.close()
    for v in res.vehicles:
        # every list uploaded (ACCEPTED, or its ACK lost and ArduPilot's ERROR for our re-sent last item: the
        # UNCONFIRMED upload) and read back identical
        kinds = {(t.direction, t.mission_type, t.result) for t in v.transfers}
        assert v.accepted and all(
            (("upload", m, "ACCEPTED") in kinds or ("upload", m, "UNCONFIRMED") in kinds)
            and ("download", m, "ACCEPTED") in kinds for m in ("MISSION", "FENCE", "RALLY")), \
            (v.vehicle_id, v.result, v.reason, kinds)
    for r in relays:  # the faults really happened, both ways
        assert r.counters["to_gcs"]["dropped"] > 0 and r.counters["to_vehicle"]["dropped"] > 0, r.counters
    fig = _check(res, prepared.plan, fleet, prepared.plan.limits.separation_m)
    print(f"through 30 % loss: wall {wall:.0f} s, min separation {fig['min_separation_m']:.2f} m, "
          f"start spread {fig['max_spread_s']:.2f} s")
