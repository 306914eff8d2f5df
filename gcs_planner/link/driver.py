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
from gcs_planner.protocol.round_trip import RoundTripTimer
from gcs_planner.protocol.transfer import DEFAULT_STALL_S, TIMEOUT, Transfer, TransferResult, Upload

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_MISSION_START = 300
MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MAV_CMD_DO_SET_MISSION_CURRENT = 224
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
_HEARTBEAT_REQUEST_PERIOD_S = 0.5  # the slowest re-ask of a heartbeat / position / parameter ...
_MIN_REQUEST_PERIOD_S = 0.1  # ... and the fastest: a telemetry request is not worth flooding a radio for
PROBE_PERIOD_S = 0.05  # TIMESYNC probes name their answers: sending them quickly costs a few bytes, no ambiguity
MSG_HEARTBEAT = 0


class VehicleSession:
    """One vehicle as seen from the ground: a channel plus what its messages told us. `timer` learns the link's
    round trip from every exchange (transfers, commands, parameters); `stall_s` is how long a command or request
    may go without an answer before it fails."""

    def __init__(self, channel: VehicleChannel, clock: Callable[[], float] = time.monotonic,
                 timer: RoundTripTimer | None = None, stall_s: float = DEFAULT_STALL_S) -> None:
        self.channel = channel
        self.clock = clock
        self.timer = timer if timer is not None else RoundTripTimer()
        self.stall_s = _finite(stall_s, "stall_s")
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
        self._timesync_answers: dict[int, float] = {}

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
        elif kind == "TIMESYNC":
            if int(msg.tc1) != 0:  # an answer to one of our probes (a request from the vehicle has tc1 0)
                self._timesync_answers[int(msg.ts1)] = self.clock()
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

    def set_message_interval(self, message_id: int, rate_hz: float, within_s: float | None = None) -> int | None:
        """Ask the vehicle to stream message_id at rate_hz (its clock); MAV_RESULT, None when unanswered."""
        return self.command(MAV_CMD_SET_MESSAGE_INTERVAL, float(message_id), 1e6 / rate_hz, within_s=within_s)

    def set_param(self, name: str, value: float, timeout_s: float | None = None) -> float | None:
        """PARAM_SET and wait for the vehicle's PARAM_VALUE of that name (re-sent at the link's timeout); returns
        the value it reports now (which may differ from `value` if it refused), None when it never answered within
        `timeout_s` (default: the session's stall time)."""
        if len(name) > 16:
            raise LinkError(f"parameter name {name!r} is longer than 16 characters")
        msg = MAV.MAVLink_param_set_message(self.channel.sysid or 0, self.channel.compid, name.encode("ascii"),
                                            float(value), MAV_PARAM_TYPE_REAL32)
        return self._param_exchange(name, msg, timeout_s, "set_param")

    def read_param(self, name: str, timeout_s: float | None = None) -> float | None:
        """PARAM_REQUEST_READ (re-sent at the link's timeout) and the value the vehicle reports; None if it never
        does within `timeout_s` (default: the session's stall time)."""
        msg = MAV.MAVLink_param_request_read_message(self.channel.sysid or 0, self.channel.compid,
                                                     name.encode("ascii"), -1)
        return self._param_exchange(name, msg, timeout_s, "read_param")

    def _param_exchange(self, name: str, msg: Any, timeout_s: float | None, what: str) -> float | None:
        self.params.pop(name, None)
        window = self.stall_s if timeout_s is None else _finite(timeout_s, what)
        deadline = self.clock() + window
        sends: list[float] = []
        while True:
            try:
                self.channel.send_raw(msg)
            except LinkError:
                return None
            sends.append(self.clock())
            remaining = deadline - self.clock()
            if remaining > 0 and self.wait_for(lambda: name in self.params,
                                               min(self.timer.resend_s(window), remaining)):
                self.timer.answered([self.clock() - t for t in sends])
                return self.params.get(name)
            if deadline - self.clock() <= 0:
                return self.params.get(name)
            self.timer.timed_out()

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Pump messages until `predicate()` holds or `timeout_s` (s) passes."""
        deadline = self.clock() + _finite(timeout_s, "wait_for")
        while not predicate():
            remaining = deadline - self.clock()
            if remaining <= 0:
                return False
            self.pump(remaining)
        return True

    def request_period_s(self) -> float:
        """How often to re-ask for telemetry (a heartbeat, a position): the link's timeout, within 0.1-0.5 s."""
        return min(_HEARTBEAT_REQUEST_PERIOD_S, max(_MIN_REQUEST_PERIOD_S, self.timer.rto_s))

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
        asks for heartbeats at the link's pace meanwhile. False after `timeout_s` (s)."""
        before = self.heartbeat
        deadline = self.clock() + _finite(timeout_s, "confirm_disarmed")
        next_request = self.clock()
        while not (self.heartbeat is not before and not self.armed):
            now = self.clock()
            if now >= deadline:
                return False
            if now >= next_request:
                next_request = now + self.request_period_s()
                self._request_heartbeat(None)
            self.pump(min(deadline, next_request) - now)
        return True

    def fresh_position(self, timeout_s: float) -> Any | None:
        """A GLOBAL_POSITION_INT received after this call (asked for at the link's pace with REQUEST_MESSAGE: the
        stream rate may be low), or None after `timeout_s` (s). An older one may predate a move."""
        before = self.position
        deadline = self.clock() + _finite(timeout_s, "fresh_position")
        next_request = self.clock()
        while self.position is before:
            now = self.clock()
            if now >= deadline:
                return None
            if now >= next_request:
                next_request = now + self.request_period_s()
                self.channel.command_long(MAV_CMD_REQUEST_MESSAGE, MSG_GLOBAL_POSITION_INT)
            self.pump(min(deadline, next_request) - now)
        return self.position

    def measure_link(self, within_s: float, samples: int = 3) -> int:
        """Round trips before any transfer, so the first one need not wait the spec's 1.5 s per loss: TIMESYNC
        probes (ArduPilot and PX4 echo ts1, so every answer names its probe and no re-send is ambiguous), one
        every PROBE_PERIOD_S (a lossy link must not leave the timer unmeasured: at 30 % loss each way half the
        probes come back), until `samples` answers or `within_s` (s). Returns the samples taken (0: the vehicle
        does not answer TIMESYNC; the timer then starts from the spec's timeout)."""
        deadline = self.clock() + _finite(within_s, "measure_link")
        sent: dict[int, float] = {}
        got = 0
        next_probe = self.clock()
        while got < samples:
            now = self.clock()
            if now >= deadline:
                break
            if now >= next_probe:
                tag = time.monotonic_ns() + len(sent)  # unique, and never 0 (tc1 0 means a request)
                sent[tag] = now
                try:
                    self.channel.send_raw(MAV.MAVLink_timesync_message(0, tag))
                except LinkError:
                    break
                next_probe = now + PROBE_PERIOD_S
            self.pump(max(0.0, min(deadline, next_probe) - self.clock()))
            for tag in [t for t in self._timesync_answers if t in sent]:
                self.timer.sample(self._timesync_answers.pop(tag) - sent.pop(tag))
                got += 1
        self._timesync_answers.clear()
        return got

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

    def command(self, command: int, *params: float, within_s: float | None = None) -> int | None:
        """COMMAND_LONG, re-sent at the link's timeout (`confirmation` counting up) until its COMMAND_ACK;
        returns MAV_RESULT, or None when no ACK came within `within_s` (default: the session's stall time). An
        ACK IN_PROGRESS keeps it waiting for the final one without re-sending (the vehicle is working on it)."""
        limit = self.stall_s if within_s is None else _finite(within_s, "command")
        self.command_acks.pop(command, None)
        progress_at = self.clock()
        sends: list[float] = []
        in_progress = False
        while True:
            if not in_progress:
                self.channel.command_long(command, *params, confirmation=min(len(sends), 255))
                sends.append(self.clock())
            remaining = progress_at + limit - self.clock()
            if remaining <= 0:
                return None
            if self.wait_for(lambda: self.command_acks.get(command, MAV_RESULT_IN_PROGRESS) != MAV_RESULT_IN_PROGRESS,
                             min(self.timer.resend_s(limit), remaining)):
                if not in_progress:
                    self.timer.answered([self.clock() - t for t in sends])
                return self.command_acks[command]
            if self.command_acks.get(command) == MAV_RESULT_IN_PROGRESS:
                del self.command_acks[command]  # consumed: only a new one extends the wait again
                in_progress = True
                progress_at = self.clock()
            elif not in_progress:
                self.timer.timed_out()

    def request_capabilities(self, timeout_s: float) -> int | None:
        """AUTOPILOT_VERSION.capabilities via REQUEST_MESSAGE (512), alternating with the older
        REQUEST_AUTOPILOT_CAPABILITIES (520) and asked again at the link's pace (request_period_s: a lossy link
        drops requests and answers alike); None when the vehicle sends neither within `timeout_s` (s)."""
        if self.capabilities is not None:
            return self.capabilities
        _finite(timeout_s, "request_capabilities")
        deadline = self.clock() + timeout_s
        requests = ((MAV_CMD_REQUEST_MESSAGE, (MSG_AUTOPILOT_VERSION,)), (MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,)))
        sends: list[float] = []
        while True:
            remaining = deadline - self.clock()
            if remaining <= 0:
                return None
            cmd, params = requests[len(sends) % 2]
            self.channel.command_long(cmd, *params)
            sends.append(self.clock())
            if self.wait_for(lambda: self.capabilities is not None, min(self.request_period_s(), remaining)):
                self.timer.answered([self.clock() - t for t in sends])
                return self.capabilities


def _finite(timeout_s: float, what: str) -> float:
    """`timeout_s` if finite: an infinite wait hangs and a NaN deadline never expires."""
    if not math.isfinite(timeout_s):
        raise LinkError(f"{what}: timeout must be a finite number of seconds, got {timeout_s!r}")
    return timeout_s


def _default_bound(transfer: Transfer) -> float:
    """Hard cap on one transfer (s), above its own progress rule: a vehicle that keeps a transfer creeping
    forward (one item per stall period) is still stopped. Stop-and-wait moves one item per round trip, so the
    cap grows with the item count times a generous time per item: a slow link must not be cut off mid-upload."""
    cfg = transfer.config
    n = max(transfer._count(), 1)  # upload: items to send; download: MISSION_COUNT once received
    rounds = 1 + (cfg.restarts if isinstance(transfer, Upload) else 0)  # an upload may start over
    per_item = max(2.0, 4.0 * transfer.timer.base_s)
    return cfg.no_space_wait_s + rounds * (transfer.stall_bound_s + per_item * n) + 10.0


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
