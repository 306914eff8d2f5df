"""The thin loop between a protocol state machine and one vehicle's channel, plus the vehicle's telemetry.

`VehicleSession` is used from one thread per vehicle (the project's one concurrency model): it pumps messages
from its channel, keeps what it learns (heartbeat, capabilities, MISSION_CURRENT, positions, STATUSTEXTs) and runs
transfers and commands to completion within their bounds. It never sleeps unbounded.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from gcs_planner.errors import LinkError
from gcs_planner.link.codec import MAV, decode, opaque_id
from gcs_planner.link.connection import VehicleChannel
from gcs_planner.mission.items import Firmware
from gcs_planner.protocol.transfer import TIMEOUT, Transfer, TransferResult, Upload

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_MISSION_START = 300
MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MSG_AUTOPILOT_VERSION = 148
MSG_GLOBAL_POSITION_INT = 33
MSG_MISSION_CURRENT = 42
MSG_EXTENDED_SYS_STATE = 245
MAV_LANDED_STATE_ON_GROUND = 1
MAV_PARAM_TYPE_REAL32 = 9
MSG_SYS_STATUS = 1
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_AUTOPILOT_INVALID = 8
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
CAP_MISSION_INT = 4
CAP_MAVLINK2 = 8192
CAP_MISSION_FENCE = 16384
CAP_MISSION_RALLY = 32768
MISSION_STATE_NO_MISSION = 1

_HEARTBEAT_PERIOD_S = 1.0
_HEARTBEAT_REQUEST_PERIOD_S = 0.5
MSG_HEARTBEAT = 0


class VehicleSession:
    """One vehicle as seen from the ground: a channel plus what its messages told us."""

    def __init__(self, channel: VehicleChannel, clock: Callable[[], float] = time.monotonic) -> None:
        self.channel = channel
        self.clock = clock
        self.heartbeat: Any | None = None
        self.capabilities: int | None = None
        self.mission_current: Any | None = None
        self.mission_current_opaque_id = 0
        self.position: Any | None = None
        self.reached: list[int] = []
        self.statustexts: list[str] = []
        self.command_acks: dict[int, int] = {}
        self.was_armed = False
        self.observers: list[Callable[[VehicleSession, Any], None]] = []
        self.params: dict[str, float] = {}  # PARAM_VALUEs heard
        self.landed_state: int | None = None  # EXTENDED_SYS_STATE.landed_state
        self.sys_status: Any | None = None
        # the vehicle's own clock: (our time, its time_boot s) of the latest message that carries time_boot_ms
        self.vehicle_clock: tuple[float, float] | None = None
        self._clock_ref: tuple[float, float] | None = None  # an older pair, >= 0.5 s of our time before
        self.recording = False
        self.track: list[tuple[float, float, float, float]] = []  # (vehicle s, lat deg, lon deg, rel alt m)
        self._last_hb_sent = -1e9
        self._text_id = 0

    # -- facts --------------------------------------------------------------------------------------------
    @property
    def sysid(self) -> int | None:
        return self.channel.sysid

    @property
    def autopilot(self) -> int | None:
        return None if self.heartbeat is None else int(self.heartbeat.autopilot)

    @property
    def firmware(self) -> str:
        """'ardupilot' for an ArduPilot heartbeat (autopilot 3), 'px4' for anything else."""
        return Firmware.from_autopilot(self.autopilot if self.autopilot is not None else -1)

    @property
    def prearm_ok(self) -> bool | None:
        """The vehicle's own pre-arm verdict (SYS_STATUS bit MAV_SYS_STATUS_PREARM_CHECK, ArduPilot >= 4.1);
        None when it does not report one."""
        st = self.sys_status
        if st is None or not int(st.onboard_control_sensors_present) & MAV_SYS_STATUS_PREARM_CHECK:
            return None
        return bool(int(st.onboard_control_sensors_health) & MAV_SYS_STATUS_PREARM_CHECK)

    @property
    def armed(self) -> bool:
        return self.heartbeat is not None and bool(self.heartbeat.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)

    # -- message loop -------------------------------------------------------------------------------------------
    def keepalive(self) -> None:
        """Our GCS heartbeat once a second: vehicles answer peers they have heard from."""
        now = self.clock()
        if now - self._last_hb_sent >= _HEARTBEAT_PERIOD_S:
            self._last_hb_sent = now
            try:
                if self.channel.sysid is None:
                    self.channel.link.send_heartbeat()
                else:
                    self.channel.link.send_heartbeat(self.channel.sysid)
            except LinkError:
                pass

    def pump(self, timeout_s: float) -> Any | None:
        """Wait up to `timeout_s` (s) for one message from the vehicle; record what it says; return it."""
        self.keepalive()
        msg = self.channel.recv(min(timeout_s, _HEARTBEAT_PERIOD_S))
        if msg is not None:
            self._observe(msg)
        return msg

    def _observe(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if int(msg.autopilot) == MAV_AUTOPILOT_INVALID:
                return  # a camera, gimbal or companion computer of the same system, not the autopilot
            if self.heartbeat is None:
                self.channel.compid = msg.get_srcComponent()  # address the autopilot that answered
            self.heartbeat = msg
            if self.armed:
                self.was_armed = True
        elif kind == "AUTOPILOT_VERSION":
            self.capabilities = int(msg.capabilities)
        elif kind == "MISSION_CURRENT":
            self.mission_current = msg
            self.mission_current_opaque_id = opaque_id(msg)
        elif kind == "GLOBAL_POSITION_INT":
            self.position = msg
            self._tick_clock(int(msg.time_boot_ms) / 1000.0)
            if self.recording:
                self.track.append((int(msg.time_boot_ms) / 1000.0, msg.lat / 1e7, msg.lon / 1e7,
                                   msg.relative_alt / 1000.0))
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif kind == "SYS_STATUS":
            self.sys_status = msg
        elif kind == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else bytes(msg.param_id).decode("ascii", "replace")
            self.params[name.split("\x00", 1)[0]] = float(msg.param_value)
        elif kind == "MISSION_ITEM_REACHED":
            self.reached.append(int(msg.seq))
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
            text = text.rstrip("\x00")
            chunk_id = int(getattr(msg, "id", 0) or 0)
            if chunk_id and chunk_id == self._text_id and self.statustexts:
                self.statustexts[-1] += text  # MAVLink 2 long text: chunks of 50 characters share an id
            else:
                self.statustexts.append(text)
            self._text_id = chunk_id
        elif kind == "COMMAND_ACK":
            self.command_acks[int(msg.command)] = int(msg.result)
        for fn in self.observers:
            fn(self, msg)

    def _tick_clock(self, vehicle_s: float) -> None:
        now = self.clock()
        if self.vehicle_clock is not None and vehicle_s + 1.0 < self.vehicle_clock[1]:
            self._clock_ref = None  # the vehicle rebooted (its clock went back)
        if self._clock_ref is None or now - self._clock_ref[0] > 2.0:
            self._clock_ref = self.vehicle_clock if self.vehicle_clock is not None else (now, vehicle_s)
        self.vehicle_clock = (now, vehicle_s)

    @property
    def clock_rate(self) -> float | None:
        """Vehicle seconds per second of ours (a SITL at --speedup 5 reads ~5), from its time_boot_ms."""
        ref, cur = self._clock_ref, self.vehicle_clock
        if ref is None or cur is None or cur[0] - ref[0] < 0.2:
            return None
        return max(0.0, (cur[1] - ref[1]) / (cur[0] - ref[0]))

    def vehicle_time(self, at_s: float | None = None) -> float | None:
        """The vehicle's clock (s since its boot) at our time at_s (default now), extrapolated from its latest
        time-stamped message at the measured rate; None before any."""
        if self.vehicle_clock is None:
            return None
        when = self.clock() if at_s is None else at_s
        rate = self.clock_rate
        return self.vehicle_clock[1] + (when - self.vehicle_clock[0]) * (rate if rate is not None else 1.0)

    def set_message_interval(self, message_id: int, rate_hz: float, timeout_s: float = 1.5) -> int | None:
        """Ask the vehicle to stream message_id at rate_hz (its clock); MAV_RESULT, None when unanswered."""
        return self.command(MAV_CMD_SET_MESSAGE_INTERVAL, float(message_id), 1e6 / rate_hz, timeout_s=timeout_s)

    def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> float | None:
        """PARAM_SET and wait for the vehicle's PARAM_VALUE of that name (re-sent every 0.5 s); returns the value
        it reports now (which may differ from `value` if it refused), None when it never answered."""
        if len(name) > 16:
            raise LinkError(f"parameter name {name!r} is longer than 16 characters")
        self.params.pop(name, None)
        deadline = self.clock() + _finite(timeout_s, "set_param")
        while True:
            msg = MAV.MAVLink_param_set_message(self.channel.sysid or 0, self.channel.compid, name.encode("ascii"),
                                                float(value), MAV_PARAM_TYPE_REAL32)
            try:
                self.channel.send_raw(msg)
            except LinkError:
                return None
            remaining = deadline - self.clock()
            if remaining <= 0 or self.wait_for(lambda: name in self.params, min(0.5, remaining)):
                return self.params.get(name)

    def read_param(self, name: str, timeout_s: float = 3.0) -> float | None:
        """PARAM_REQUEST_READ (re-sent every 0.5 s) and the value the vehicle reports; None if it never does."""
        self.params.pop(name, None)
        deadline = self.clock() + _finite(timeout_s, "read_param")
        while True:
            msg = MAV.MAVLink_param_request_read_message(self.channel.sysid or 0, self.channel.compid,
                                                         name.encode("ascii"), -1)
            try:
                self.channel.send_raw(msg)
            except LinkError:
                return None
            remaining = deadline - self.clock()
            if remaining <= 0 or self.wait_for(lambda: name in self.params, min(0.5, remaining)):
                return self.params.get(name)

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Pump messages until `predicate()` holds or `timeout_s` (s) passes."""
        deadline = self.clock() + _finite(timeout_s, "wait_for")
        while not predicate():
            remaining = deadline - self.clock()
            if remaining <= 0:
                return False
            self.pump(remaining)
        return True

    def wait_heartbeat(self, timeout_s: float, expected_sysid: int | None = None) -> bool:
        """Wait up to `timeout_s` (s) for the vehicle's heartbeat. Besides sending ours, asks for one
        (REQUEST_MESSAGE HEARTBEAT every 0.5 s, to `expected_sysid` until the vehicle is known): a vehicle
        sends its own only once a second, so waiting alone costs half a second on average."""
        deadline = self.clock() + _finite(timeout_s, "wait_heartbeat")
        next_request = self.clock()
        while self.heartbeat is None:
            now = self.clock()
            if now >= deadline:
                return False
            if now >= next_request:
                next_request = now + _HEARTBEAT_REQUEST_PERIOD_S
                self.keepalive()
                self._request_heartbeat(expected_sysid)
            self.pump(min(deadline, next_request) - now)
        return True

    def confirm_disarmed(self, timeout_s: float) -> bool:
        """True once a heartbeat received after this call says disarmed (an older one may predate the arming);
        asks for heartbeats every 0.5 s meanwhile. False after `timeout_s` (s)."""
        before = self.heartbeat
        deadline = self.clock() + _finite(timeout_s, "confirm_disarmed")
        next_request = self.clock()
        while not (self.heartbeat is not before and not self.armed):
            now = self.clock()
            if now >= deadline:
                return False
            if now >= next_request:
                next_request = now + _HEARTBEAT_REQUEST_PERIOD_S
                self._request_heartbeat(None)
            self.pump(min(deadline, next_request) - now)
        return True

    def fresh_position(self, timeout_s: float) -> Any | None:
        """A GLOBAL_POSITION_INT received after this call (asked for every 0.5 s with REQUEST_MESSAGE: the
        stream rate may be low), or None after `timeout_s` (s). An older one may predate a move."""
        before = self.position
        deadline = self.clock() + _finite(timeout_s, "fresh_position")
        next_request = self.clock()
        while self.position is before:
            now = self.clock()
            if now >= deadline:
                return None
            if now >= next_request:
                next_request = now + _HEARTBEAT_REQUEST_PERIOD_S
                self.channel.command_long(MAV_CMD_REQUEST_MESSAGE, MSG_GLOBAL_POSITION_INT)
            self.pump(min(deadline, next_request) - now)
        return self.position

    def request_heartbeat(self) -> None:
        """Ask for a heartbeat now (REQUEST_MESSAGE HEARTBEAT): the vehicle's own come only once a second."""
        self._request_heartbeat(None)

    def _request_heartbeat(self, expected_sysid: int | None) -> None:
        target = self.channel.sysid if self.channel.sysid is not None else (expected_sysid or 0)
        msg = MAV.MAVLink_command_long_message(target, self.channel.compid, MAV_CMD_REQUEST_MESSAGE, 0,
                                               MSG_HEARTBEAT, 0, 0, 0, 0, 0, 0)
        try:
            self.channel.link.send_to(target, msg)
        except LinkError:
            pass

    # -- transfers and commands -------------------------------------------------------------------------------
    def run(self, transfer: Transfer, max_duration_s: float | None = None) -> TransferResult:
        """Drive `transfer` to its end; `max_duration_s` (s) bounds a vehicle that keeps re-requesting forever."""
        start = self.clock()
        limit = _finite(max_duration_s, "run") if max_duration_s is not None else _default_bound(transfer)
        self._send_all(transfer.start(start))
        overran = False
        while not transfer.done:
            now = self.clock()
            if max_duration_s is None:  # a download's item count is known only once its MISSION_COUNT arrived
                limit = _default_bound(transfer)
            if now - start > limit:
                self._send_all(transfer.cancel(now))
                overran = True
                break
            deadline = transfer.deadline_s if transfer.deadline_s is not None else now + 0.1
            if now >= deadline:
                self._send_all(transfer.poll(now))
                continue
            msg = self.pump(deadline - now)
            if msg is None:
                continue
            value = decode(msg)
            if value is not None:
                self._send_all(transfer.receive(value, self.clock()))
        result = transfer.result
        assert result is not None
        if overran:
            result = replace(result, result=TIMEOUT,
                             reason=f"transfer still not finished after its bound of {limit:g} s; cancelled")
        return result

    def _send_all(self, values: tuple) -> None:
        for v in values:
            self.channel.send(v)

    def command(self, command: int, *params: float, timeout_s: float = 1.5, retries: int = 3) -> int | None:
        """COMMAND_LONG and wait for its COMMAND_ACK; returns MAV_RESULT, or None when never acknowledged."""
        for attempt in range(retries + 1):
            self.command_acks.pop(command, None)
            self.channel.command_long(command, *params, confirmation=attempt)
            if self.wait_for(lambda: self.command_acks.get(command, MAV_RESULT_IN_PROGRESS) != MAV_RESULT_IN_PROGRESS,
                             timeout_s):
                return self.command_acks[command]
        return None

    def request_capabilities(self, timeout_s: float) -> int | None:
        """AUTOPILOT_VERSION.capabilities via REQUEST_MESSAGE (512), alternating with the older
        REQUEST_AUTOPILOT_CAPABILITIES (520) and asked again every <= 1 s (a lossy link drops requests and
        answers alike); None when the vehicle sends neither within `timeout_s` (s)."""
        if self.capabilities is not None:
            return self.capabilities
        _finite(timeout_s, "request_capabilities")
        interval = min(1.0, max(timeout_s / 4, 0.05))
        deadline = self.clock() + timeout_s
        requests = ((MAV_CMD_REQUEST_MESSAGE, (MSG_AUTOPILOT_VERSION,)), (MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,)))
        attempt = 0
        while True:
            remaining = deadline - self.clock()
            if remaining <= 0:
                return None
            cmd, params = requests[attempt % 2]
            attempt += 1
            self.channel.command_long(cmd, *params)
            if self.wait_for(lambda: self.capabilities is not None, min(interval, remaining)):
                return self.capabilities


def _finite(timeout_s: float, what: str) -> float:
    """`timeout_s` if finite: an infinite wait hangs and a NaN deadline never expires."""
    if not math.isfinite(timeout_s):
        raise LinkError(f"{what}: timeout must be a finite number of seconds, got {timeout_s!r}")
    return timeout_s


def _default_bound(transfer: Transfer) -> float:
    """Hard cap on one transfer (s). Stop-and-wait moves one item per round trip, so the cap grows with the item
    count times the per-message timeout: a slow link (200 ms latency each way) must not be cut off mid-upload;
    only a vehicle that never lets a transfer end is."""
    cfg = transfer.config
    n = max(transfer._count(), 1)  # upload: items to send; download: MISSION_COUNT once received
    rounds = 1 + (cfg.restarts if isinstance(transfer, Upload) else 0)  # an upload may start over
    return cfg.no_space_wait_s + rounds * (cfg.timeout_s * (cfg.retries + 1) * 3 + cfg.timeout_s * n) + 10.0


def mode_auto_params(firmware: str) -> tuple[float, float, float]:
    """DO_SET_MODE parameters for AUTO/mission: ArduCopter custom mode 3; PX4 main mode AUTO (4), sub MISSION (4)."""
    if firmware == Firmware.ARDUPILOT:
        return (1.0, 3.0, 0.0)  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, AUTO
    return (1.0, 4.0, 4.0)


__all__ = ["CAP_MISSION_FENCE", "CAP_MISSION_RALLY", "MAV", "MAV_CMD_COMPONENT_ARM_DISARM", "MAV_CMD_DO_SET_MODE",
           "MAV_LANDED_STATE_ON_GROUND", "MSG_EXTENDED_SYS_STATE", "MSG_GLOBAL_POSITION_INT", "MSG_MISSION_CURRENT",
           "MSG_SYS_STATUS",
           "MAV_CMD_MISSION_START", "MAV_CMD_NAV_LAND", "MAV_RESULT_ACCEPTED", "MISSION_STATE_NO_MISSION",
           "VehicleSession", "mode_auto_params"]
