"""Helpers for the interop tests (issue 7): MAVSDK without a network, a MAVSDK vehicle, MAVProxy over stdin.

Everything is loopback and bounded: every wait has a deadline, every process is killed on the way out.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import math
import queue
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from gcs_planner.mission.items import MissionItem, items_equal
from gcs_planner.protocol.readback import expected_readback, matches_stored
from gcs_planner.service.mavsdk_backend import _route_mavsdk_log, from_mavsdk_item

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12


def free_udp_port() -> int:
    """A UDP port nobody on 127.0.0.1 holds right now (for listeners that cannot bind port 0 themselves)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def mavsdk_ground_station(url: str) -> Iterator[object]:
    """A MAVSDK ground-station instance with one connection (e.g. 'udpin://127.0.0.1:PORT'), destroyed after."""
    _route_mavsdk_log()
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        result = mavsdk.add_any_connection(url)
        assert result == ConnectionResult.SUCCESS, f"MAVSDK could not open {url}: {result}"
        yield mavsdk
    finally:
        mavsdk.destroy()


def wait_systems(mavsdk: object, sysids: Sequence[int], timeout_s: float) -> dict[int, object]:
    """MAVSDK systems by system id once all of `sysids` are connected (asserts within `timeout_s`)."""
    deadline = time.monotonic() + timeout_s
    found: dict[int, object] = {}
    while time.monotonic() < deadline:
        found = {s.get_system_id(): s for s in mavsdk.get_systems()  # type: ignore[attr-defined]
                 if s.is_connected() and s.has_autopilot()}
        if set(sysids) <= set(found):
            return found
        time.sleep(0.05)
    raise AssertionError(f"MAVSDK saw systems {sorted(found)} within {timeout_s} s, wanted {sorted(sysids)}")


@contextmanager
def offline_mission_raw(autopilot: int = MAV_AUTOPILOT_PX4) -> Iterator[object]:
    """A MAVSDK MissionRaw plugin with no network at all: a 'raw://' connection fed one HEARTBEAT.

    The QGroundControl importer needs a System; the autopilot type in that heartbeat decides MAVSDK's import
    (ArduPilot: a home item is prepended)."""
    _route_mavsdk_log()
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionRaw
    from pymavlink.dialects.v20 import common as mavlink2

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        mavsdk.add_any_connection("raw://")
        sink = mavsdk.subscribe_raw_bytes_to_be_sent(lambda _data: None)  # nowhere to send: drop, quietly
        encoder = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        heartbeat = encoder.heartbeat_encode(2, autopilot, 0, 0, 3).pack(encoder)
        system = None
        deadline = time.monotonic() + 5.0
        while system is None and time.monotonic() < deadline:
            mavsdk.pass_received_raw_bytes(heartbeat)
            system = mavsdk.first_autopilot(0.2)
        assert system is not None, "MAVSDK did not take the injected heartbeat"
        mission_raw = MissionRaw(system)
        yield mission_raw
        del sink
    finally:
        mavsdk.destroy()


def mavsdk_import(plan_text: str, autopilot: int) -> tuple[tuple[MissionItem, ...], tuple[MissionItem, ...],
                                                             tuple[MissionItem, ...]]:
    """(mission, fence, rally) as MAVSDK's QGroundControl importer reads `plan_text`."""
    with offline_mission_raw(autopilot) as mission_raw:
        data = mission_raw.import_qgroundcontrol_mission_from_string(plan_text)  # type: ignore[attr-defined]
        return (tuple(from_mavsdk_item(i) for i in data.mission_items),
                tuple(from_mavsdk_item(i) for i in data.geofence_items),
                tuple(from_mavsdk_item(i) for i in data.rally_items))


def assert_items_equal(sent: Sequence[MissionItem], got: Sequence[MissionItem], *, xy_tol: int = 1,
                       what: str = "items", ignore_autocontinue: bool = False, stored_by: str | None = None) -> None:
    """Item by item, under items_equal (frames canonical, float32 tolerance, x/y within `xy_tol` 1e-7 deg); with
    `stored_by` a firmware profile, `got` is what that firmware stores for `sent` (its storage rules)."""
    sent, got = list(sent), list(got)
    assert len(sent) == len(got), f"{what}: {len(got)} items, expected {len(sent)}:\n{got}\nvs\n{sent}"
    for k, (a, b) in enumerate(zip(sent, got, strict=True)):
        if ignore_autocontinue:
            b = MissionItem(**{**b.__dict__, "autocontinue": a.autocontinue})
        if stored_by is not None:
            want = expected_readback(a, stored_by)
            assert matches_stored(want, b), f"{what} differ at index {k}:\n expected {want}\n got      {b}"
            continue
        assert items_equal(a, b, xy_tol=xy_tol, param_tol=1e-5, z_tol_m=1e-3), (
            f"{what} differ at index {k}:\n expected {a}\n got      {b}")


def _num(row: dict, name: str) -> float:
    v = row.get(name, 0.0)
    return math.nan if v is None else float(v)


def stored_to_items(rows: Sequence[dict], mission_type: int) -> tuple[MissionItem, ...]:
    """The stub's stored items (report dicts keyed by MISSION_ITEM_INT field names) as MissionItems."""
    return tuple(MissionItem(seq=int(r.get("seq", k)), frame=int(r["frame"]), command=int(r["command"]),
                             param1=_num(r, "param1"), param2=_num(r, "param2"), param3=_num(r, "param3"),
                             param4=_num(r, "param4"), x=int(r.get("x", 0)), y=int(r.get("y", 0)), z=_num(r, "z"),
                             autocontinue=int(r.get("autocontinue", 1)), current=int(r.get("current", 0)),
                             mission_type=int(r.get("mission_type", mission_type)))
                 for k, r in enumerate(rows))


# ---------------------------------------------------------------------------------------------- MAVProxy

def mavproxy_command() -> list[str] | None:
    """How to start MAVProxy 1.8.75 from this venv, or None when it is not installed."""
    script = Path(sys.executable).with_name("mavproxy.py")
    if script.exists():
        return [sys.executable, str(script)]
    found = shutil.which("mavproxy.py")
    return [sys.executable, found] if found else None


class MavProxy:
    """MAVProxy as a ground station, driven through stdin (``--cmd`` runs before the link is up).

    Output lines are collected by a reader thread; `expect` waits for a regular expression within a bound."""

    def __init__(self, master: str, workdir: Path) -> None:
        command = mavproxy_command()
        assert command is not None, "MAVProxy is not installed (pip install --no-deps MAVProxy==1.8.75)"
        env = {**os.environ, "MAVLINK20": "1", "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            [*command, f"--master={master}", f"--state-basedir={workdir}",
             f"--logfile={workdir / 'mav.tlog'}"],
            cwd=workdir, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=env, bufsize=1)
        self.lines: list[str] = []
        self._queue: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._queue.put(line.rstrip("\n"))

    def expect(self, pattern: str, timeout_s: float) -> str:
        """The first (new) output line matching `pattern`; AssertionError with the output so far on timeout."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"MAVProxy printed no line matching {pattern!r} within {timeout_s} s:\n"
                                     + "\n".join(self.lines[-60:]))
            try:
                line = self._queue.get(timeout=min(left, 0.2))
            except queue.Empty:
                if self.proc.poll() is not None and self._queue.empty():
                    raise AssertionError(f"MAVProxy exited ({self.proc.returncode}) before {pattern!r}:\n"
                                         + "\n".join(self.lines[-60:])) from None
                continue
            self.lines.append(line)
            if rx.search(line):
                return line

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def close(self, timeout_s: float = 5.0) -> None:
        """`exit`, close stdin, wait; kill if it does not go."""
        if self.proc.poll() is None:
            try:
                self.send("exit")
                assert self.proc.stdin is not None
                self.proc.stdin.close()
            except (OSError, ValueError):
                pass
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._reader.join(timeout_s)


# ---------------------------------------------------------------------------------------------- MAVSDK vehicle

class MavsdkVehicle:
    """MAVSDK in the vehicle role: ComponentType.AUTOPILOT with MissionRawServer, listening on udpin.

    mavsdk 4.1.0's MissionRawServer takes missions only; every mission it receives is kept in `incoming`
    (result name, our MissionItems). Its HEARTBEAT reports MAV_TYPE_GENERIC / MAV_AUTOPILOT_GENERIC."""

    def __init__(self, port: int, sysid: int = 1, *, url: str | None = None) -> None:
        _route_mavsdk_log()
        from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
        from mavsdk.plugins.mission_raw_server import MissionRawServer

        self.port = port
        config = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
        config.system_id = sysid
        self.sysid = sysid
        self._mavsdk = Mavsdk(config)
        config.destroy()
        url = url or f"udpin://127.0.0.1:{port}"  # or e.g. udpout://127.0.0.1:GCS_PORT to call a listening GCS
        result = self._mavsdk.add_any_connection(url)
        assert result == ConnectionResult.SUCCESS, f"MAVSDK vehicle could not open {url}: {result}"
        self._server = MissionRawServer(self._mavsdk.server_component())
        self.incoming: list[tuple[str, tuple[MissionItem, ...]]] = []
        self._got = threading.Condition()
        self._handle = self._server.subscribe_incoming_mission(self._on_mission)

    def _on_mission(self, result: object, plan: object, _user_data: object) -> None:
        items = tuple(from_mavsdk_item(i) for i in plan.mission_items)  # type: ignore[attr-defined]
        with self._got:
            self.incoming.append((result.name, items))  # type: ignore[attr-defined]
            self._got.notify_all()

    def wait_missions(self, count: int, timeout_s: float) -> list[tuple[str, tuple[MissionItem, ...]]]:
        with self._got:
            self._got.wait_for(lambda: len(self.incoming) >= count, timeout_s)
            return list(self.incoming)

    def close(self) -> None:
        self._server.unsubscribe_incoming_mission(self._handle)
        self._mavsdk.destroy()

    def __enter__(self) -> MavsdkVehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_verified_plan_dir(out_dir: Path, *, drones: int = 2, firmware: str = "ardupilot",
                            no_fly_zones: tuple = ()) -> object:
    """A plan directory for `gcs-planner upload`: the mission layer's sample plan, verified by the real verifier
    (metrics.verified from verify_plan), trajectories.json + fleet.json + per-vehicle files. Returns the Plan."""
    from gcs_planner.mission.export import export_plan_dir
    from gcs_planner.mission.samples import sample_plan
    from gcs_planner.planning.trajectories import Metrics, write_plan
    from gcs_planner.planning.verify import verify_plan

    plan = sample_plan(drones, no_fly_zones=no_fly_zones)
    report = verify_plan(plan)
    assert report.ok, report
    plan = plan.with_metrics(Metrics(path_length_m=0.0, smoothness=0.0, coverage_m2=0.0, coverage_fraction=0.0,
                                     paper_coverage_m2=0.0, solve_time_s=0.0, iterations=0, verified=True,
                                     min_clearance_m=report.min_clearance_m,
                                     min_separation_m=report.min_separation_m))
    out_dir.mkdir(parents=True, exist_ok=True)
    write_plan(out_dir / "trajectories.json", plan)
    export_plan_dir(plan, out_dir, firmware)
    return plan
