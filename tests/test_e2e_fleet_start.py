"""The fleet starts as a whole or not at all (review findings 2 and 3): a vehicle whose MISSION_START is lost is
never started late on its own; the started ones land, everybody ends disarmed."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from _e2e_plans import strip_plan
from pymavlink.dialects.v20 import common as mavlink2

from gcs_planner.mission.export import export_plan_dir
from gcs_planner.mission.fleet_file import read_fleet
from gcs_planner.service.backend import NativeBackend
from gcs_planner.service.flight import MIN_POSITION_HZ, POSITION_HZ, fly_fleet, stream_rates
from gcs_planner.service.results import UploadOptions, VehicleTarget
from gcs_planner.service.upload import prepare_from, upload_fleet

FAST = UploadOptions(timeout_s=0.5, retries=3, feasibility_wait_s=0.0, heartbeat_timeout_s=2.0,
                     capability_timeout_s=1.0, no_space_wait_s=2.0)


def _drop_commands(be: NativeBackend, vehicle_id: int, commands: set[int]) -> list[int]:
    """Make vehicle `vehicle_id`'s link lose every COMMAND_LONG in `commands`; returns the dropped ones."""
    link = be.sessions[vehicle_id].channel.link
    parser = mavlink2.MAVLink(None)
    real = link.send_packed
    dropped: list[int] = []

    def send_packed(packet: tuple[bytes, Any]) -> None:
        try:
            msgs = parser.parse_buffer(packet[0]) or []
        except Exception:
            msgs = []
        if any(m.get_type() == "COMMAND_LONG" and int(m.command) in commands for m in msgs):
            dropped.append(int(msgs[0].command))
            return
        real(packet)

    link.send_packed = send_packed  # type: ignore[method-assign]
    return dropped


def _fleet(tmp_path: Path, n: int, speedup: float = 10.0):  # type: ignore[no-untyped-def]
    from sitl_stub import FleetConfig, StubFleet

    plan = strip_plan(n)
    export_plan_dir(plan, tmp_path, "ardupilot")
    fleet_file = read_fleet(tmp_path / "fleet.json")
    prepared = prepare_from(plan, fleet_file)
    stub = StubFleet(FleetConfig(vehicles=n, homes_file=str(tmp_path / "fleet.json"), speedup=speedup,
                                 no_space_s=0.3))
    return prepared, fleet_file, stub


def _targets(fleet_file, stub) -> list[VehicleTarget]:  # type: ignore[no-untyped-def]
    return [VehicleTarget(v.id, f"udpout:{h}:{p}", s, v.home)
            for v, (h, p), s in zip(fleet_file.vehicles, stub.addresses, stub.sysids, strict=True)]


def test_lost_mission_start_aborts_the_whole_fleet_nobody_starts_late(tmp_path: Path) -> None:
    prepared, fleet_file, stub_fleet = _fleet(tmp_path, 3)
    with stub_fleet as stub:
        targets = _targets(fleet_file, stub)
        be = NativeBackend(targets, FAST)
        try:
            up = upload_fleet(prepared, targets, FAST, backend=be)
            assert up.all_accepted, [v.reason for v in up.vehicles]
            dropped = _drop_commands(be, 1, {300})  # MISSION_START never reaches vehicle 1
            t0 = time.monotonic()
            res = fly_fleet(be, targets, up, prepared.missions, timeout_s=15.0)
            took = time.monotonic() - t0
        finally:
            be.close()
        assert stub.wait_until(lambda r: all(not v["flight"]["armed"] for v in r["vehicles"]), 5.0)
        report = stub.report()
    assert dropped  # the burst's packet to vehicle 1 was lost
    assert "start aborted" in res.note and "1" in res.note
    by_id = {v.vehicle_id: v for v in res.vehicles}
    assert all(v.flight is not None and not v.flight.completed for v in res.vehicles)
    assert by_id[1].flight is not None and not by_id[1].flight.started
    assert "disarmed" in by_id[1].flight.reason and "STILL ARMED" not in by_id[1].flight.reason
    assert not res.all_completed
    svs = report["vehicles"]
    assert not svs[1]["flight"]["started"]  # never started late, neither by MISSION_START nor by a mode change
    assert all(not sv["flight"]["armed"] and not sv["flight"]["completed"] for sv in svs)
    assert all(svs[k]["flight"]["rtl_reason"] == "land command" for k in (0, 2))  # stopped where they were
    assert took < 15.0


def test_lost_arm_ack_still_disarms_that_vehicle_and_the_others(tmp_path: Path) -> None:
    prepared, fleet_file, stub_fleet = _fleet(tmp_path, 2)
    with stub_fleet as stub:
        targets = _targets(fleet_file, stub)
        be = NativeBackend(targets, FAST)
        try:
            up = upload_fleet(prepared, targets, FAST, backend=be)
            assert up.all_accepted, [v.reason for v in up.vehicles]
            sess = be.sessions[1]
            real = sess.command

            def command(cmd: int, *params: float, **kw: Any) -> int | None:
                result = real(cmd, *params, **kw)
                return None if cmd == 400 and params[:1] == (1.0,) else result  # arm ACK "lost"

            sess.command = command  # type: ignore[method-assign]
            res = fly_fleet(be, targets, up, prepared.missions, timeout_s=10.0)
            report = stub.report()
        finally:
            be.close()
    by_id = {v.vehicle_id: v for v in res.vehicles}
    assert by_id[1].flight is not None and "not acknowledged" in by_id[1].flight.reason
    assert "disarmed" in by_id[1].flight.reason and "STILL ARMED" not in by_id[1].flight.reason
    assert all(not sv["flight"]["armed"] and not sv["flight"]["started"] for sv in report["vehicles"])


def test_swapped_connections_are_caught_before_arming(tmp_path: Path) -> None:
    prepared, fleet_file, stub_fleet = _fleet(tmp_path, 2)
    with stub_fleet as stub:
        right = _targets(fleet_file, stub)
        # the operator swapped the two connections: vehicle 0's mission would fly from pad 1 and vice versa
        swapped = [VehicleTarget(a.vehicle_id, b.connection, b.sysid, a.home) for a, b in
                   zip(right, right[::-1], strict=True)]
        res = upload_fleet(prepared, swapped, FAST, fly=True, flight_timeout_s=10.0)
        report = stub.report()
    assert res.all_accepted  # the upload itself cannot tell
    assert not res.flown and "pads" in res.note and "nobody was armed" in res.note
    assert all(v.flight is not None and "not on its pad" in v.flight.reason and "m from" in v.flight.reason
               for v in res.vehicles)
    assert all(not sv["flight"]["armed"] and not sv["flight"]["started"] for sv in report["vehicles"])


def test_vehicles_on_their_pads_fly(tmp_path: Path) -> None:
    prepared, fleet_file, stub_fleet = _fleet(tmp_path, 2)
    with stub_fleet as stub:
        res = upload_fleet(prepared, _targets(fleet_file, stub), FAST, fly=True, flight_timeout_s=20.0)
    assert res.flown and res.all_completed, [v.flight for v in res.vehicles]


def test_lost_start_ack_of_a_started_vehicle_is_made_up_by_its_heartbeat(tmp_path: Path) -> None:
    prepared, fleet_file, stub_fleet = _fleet(tmp_path, 2)
    with stub_fleet as stub:
        targets = _targets(fleet_file, stub)
        be = NativeBackend(targets, FAST)
        try:
            up = upload_fleet(prepared, targets, FAST, backend=be)
            sess = be.sessions[1]
            real = sess._observe  # noqa: SLF001
            lost: list[int] = []

            def observe(msg: Any) -> None:
                if msg.get_type() == "COMMAND_ACK" and int(msg.command) == 300:
                    lost.append(int(msg.result))
                    return  # the vehicle started, but its ACK never reached us
                real(msg)

            sess._observe = observe  # type: ignore[method-assign]  # noqa: SLF001
            res = fly_fleet(be, targets, up, prepared.missions, timeout_s=20.0)
        finally:
            be.close()
    assert lost == [0]
    assert "start aborted" not in res.note and res.all_completed, [v.flight for v in res.vehicles]


def test_stream_rates_are_capped_for_fast_simulations_but_keep_their_floor() -> None:
    assert stream_rates(None) == stream_rates(1.0) == (POSITION_HZ, 2.0)
    assert stream_rates(5.0) == (POSITION_HZ, 2.0)  # ArduCopter SITL at 5x: as on a real vehicle
    pos, prog = stream_rates(100.0)
    assert pos == MIN_POSITION_HZ and prog == 1.0  # the floor, not 500 / 100 messages of ours
    assert MIN_POSITION_HZ < stream_rates(70.0)[0] < POSITION_HZ
    assert stream_rates(1e4) == (MIN_POSITION_HZ, 1.0) and stream_rates(0.0) == stream_rates(1.0)


def test_a_fast_fleet_is_asked_for_positions_at_the_floor_rate(tmp_path: Path) -> None:
    """At 100x the vehicles stream MIN_POSITION_HZ on their clock (what they flew is still recorded densely
    enough for the figures); at 10x the full POSITION_HZ."""
    rates = {}
    for speedup in (10.0, 100.0):
        prepared, fleet_file, stub_fleet = _fleet(tmp_path / str(speedup), 2, speedup)
        with stub_fleet as stub:
            res = upload_fleet(prepared, _targets(fleet_file, stub), FAST, fly=True, flight_timeout_s=20.0,
                               clock_rate=speedup)
        assert res.flown and res.all_completed, [v.flight for v in res.vehicles]
        rates[speedup] = [v.flight.positions / v.flight.flight_time_s for v in res.vehicles]
    assert all(0.8 * POSITION_HZ <= r <= 1.3 * POSITION_HZ for r in rates[10.0]), rates
    assert all(0.8 * MIN_POSITION_HZ <= r <= 1.3 * MIN_POSITION_HZ for r in rates[100.0]), rates
