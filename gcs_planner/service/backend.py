"""The upload backend seam and the native (pymavlink + our protocol core) backend.

A backend uploads one vehicle's fence, rally and mission and answers a `VehicleResult`; `upload_fleet` calls it
from one thread per vehicle. Another backend (e.g. MAVSDK) only has to implement `Backend`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from typing import Any, Protocol

from gcs_planner.errors import LinkError
from gcs_planner.link.connection import MavLink, parse_connection
from gcs_planner.link.driver import CAP_MISSION_FENCE, CAP_MISSION_RALLY, VehicleSession
from gcs_planner.mission.encode import VehicleMissions, mission_for_firmware
from gcs_planner.mission.items import Firmware, MissionItem, MissionType, describe
from gcs_planner.protocol.mission_state import MissionVerdict, mission_verdict
from gcs_planner.protocol.readback import compare_readback, strip_vehicle_home
from gcs_planner.protocol.round_trip import RoundTripTimer
from gcs_planner.protocol.transfer import (
    TIMEOUT,
    UNCONFIRMED,
    Download,
    TransferConfig,
    TransferResult,
    Upload,
    mission_type_name,
)
from gcs_planner.service.results import TransferSummary, UploadOptions, VehicleResult, VehicleTarget

# a read-back that stalls (a vehicle too loaded to answer for a while: ten PX4 SITL instances on two cores, round
# trips of 1 s, one answered no item request for 14 s) or that the vehicle ends with a generic MISSION_ACK ERROR
# (one of ten loaded PX4 SITL instances, 2026-12-24, right after ACCEPTED) is made again: reading a list changes
# nothing on the vehicle
READBACK_TRIES = 2
READBACK_RETRIED = (TIMEOUT, "ERROR")
MEASURE_LINK_S = 2.0  # (s) at most, for the first round trips of a vehicle's link (TIMESYNC)


class Backend(Protocol):
    """Uploads to one vehicle; must be safe to call from one thread per vehicle."""

    name: str

    def upload(self, vehicle: VehicleTarget, missions: VehicleMissions) -> VehicleResult: ...

    def close(self) -> None: ...


class _Rejected(Exception):
    """Internal: ends one vehicle's upload with a verdict."""

    def __init__(self, result: str, reason: str, mission_type: int | None = None, seq: int | None = None,
                 item: str = "", *, forgotten: bool = False) -> None:
        super().__init__(reason)
        self.result, self.reason, self.mission_type, self.seq, self.item = result, reason, mission_type, seq, item
        self.forgotten = forgotten  # the vehicle lost what it had accepted (empty read-back, mission dropped)


def _just_booted(sess: VehicleSession) -> bool:
    """Still initialising: prearm checks failing, no position yet (PX4 streams them unasked once it has an
    estimate), or up for less than JUST_BOOTED_S on its own clock."""
    uptime = sess.vehicle_time()
    return sess.prearm_ok is False or uptime is None or uptime < JUST_BOOTED_S


class NativeBackend:
    """pymavlink links + the sans-I/O protocol core. Vehicles sharing a connection string share one link and
    are told apart by sysid; sessions stay open after upload so `flight.fly_fleet` can arm and start them."""

    name = "native"

    def __init__(self, targets: Sequence[VehicleTarget], options: UploadOptions | None = None) -> None:
        self.options = options or UploadOptions()
        self._targets = {t.vehicle_id: t for t in targets}
        self._links: dict[str, MavLink] = {}
        self.sessions: dict[int, VehicleSession] = {}
        self._lock = threading.Lock()
        counts: dict[str, int] = {}
        for t in targets:
            key = str(parse_connection(t.connection))
            counts[key] = counts.get(key, 0) + 1
        self._shared = {k for k, n in counts.items() if n > 1}

    def session(self, target: VehicleTarget) -> VehicleSession:
        """The vehicle's session (opening its link on first use)."""
        with self._lock:
            if target.vehicle_id in self.sessions:
                return self.sessions[target.vehicle_id]
            key = str(parse_connection(target.connection))
            link = self._links.get(key)
            if link is None:
                link = MavLink(key, gcs_sysid=self.options.gcs_sysid, gcs_compid=self.options.gcs_compid,
                               signing_key=self.options.signing_key)
                self._links[key] = link
            shared = key in self._shared
            if shared and target.sysid is None:
                raise LinkError(f"vehicle {target.vehicle_id}: several vehicles share {key}; each needs a sysid")
            ch = link.channel(target.sysid if shared else None)
            o = self.options
            s = VehicleSession(ch, timer=RoundTripTimer(initial_s=o.timeout_s), stall_s=o.stall_s)
            self.sessions[target.vehicle_id] = s
            return s

    def close(self) -> None:
        with self._lock:
            for link in self._links.values():
                link.close()
            self._links.clear()

    # -- one vehicle ------------------------------------------------------------------------------------------
    def upload(self, vehicle: VehicleTarget, missions: VehicleMissions) -> VehicleResult:
        t0 = time.monotonic()
        transfers: list[TransferSummary] = []
        sess: VehicleSession | None = None
        sent = 0
        try:
            sess = self.session(vehicle)
            opt = self.options
            if not sess.wait_heartbeat(opt.heartbeat_timeout_s, vehicle.sysid):
                raise _Rejected("TIMEOUT", f"no HEARTBEAT from the vehicle at {vehicle.connection} within "
                                           f"{opt.heartbeat_timeout_s:g} s (is it running? right port? "
                                           + ("same signing key as the vehicle?)" if opt.signing_key is not None
                                              else "a vehicle that requires MAVLink signing ignores unsigned "
                                                   "ground stations: --signing-key-file)"))
            firmware = sess.firmware
            if not sess.timer.measured:
                sess.measure_link(min(opt.heartbeat_timeout_s, MEASURE_LINK_S))
            caps = None
            if not opt.mission_only:
                caps = sess.request_capabilities(opt.capability_timeout_s)
                uptime = sess.vehicle_time()
                if caps is None and (sess.prearm_ok is False or (uptime is not None and uptime < JUST_BOOTED_S)):
                    # still starting, by its own word or clock (ten PX4 SITL instances booting on two cores: one
                    # answered nothing for 10 s): asked on for as long as a vehicle gets to become ready
                    caps = sess.request_capabilities(NOT_READY_WAIT_S)
                if caps is None:
                    raise _Rejected("NO_FENCE_SUPPORT", "vehicle sent no AUTOPILOT_VERSION, so its fence support is "
                                                        "unknown; not flying without a fence (use --mission-only to "
                                                        "upload the mission alone)", MissionType.FENCE)
                if not caps & CAP_MISSION_FENCE:
                    raise _Rejected("NO_FENCE_SUPPORT", f"vehicle does not advertise MISSION_FENCE (capabilities "
                                                        f"{caps:#x}); not flying without a fence (use "
                                                        f"--mission-only to upload the mission alone)",
                                    MissionType.FENCE)
            plan: list[tuple[int, tuple[MissionItem, ...]]] = []
            if not opt.mission_only:
                plan.append((MissionType.FENCE, missions.fence))
                if caps is not None and caps & CAP_MISSION_RALLY:
                    plan.append((MissionType.RALLY, missions.rally))
            plan.append((MissionType.MISSION, mission_for_firmware(missions, firmware, vehicle.home)))
            for mtype, items in plan:
                sent += self._upload_one(sess, mtype, items, firmware, transfers)
            fence = None
            if not opt.mission_only and firmware == Firmware.ARDUPILOT:
                fence = _enable_fence(sess, missions.ceiling_m, opt.stall_s)
        except _Rejected as r:
            return VehicleResult(
                vehicle_id=vehicle.vehicle_id,
                sysid=sess.sysid if sess is not None and sess.sysid is not None else vehicle.sysid,
                connection=vehicle.connection, accepted=False, result=r.result,
                firmware=sess.firmware if sess and sess.heartbeat is not None else None,
                mission_type=None if r.mission_type is None else mission_type_name(r.mission_type), seq=r.seq,
                item=r.item, reason=r.reason, statustext=tuple(sess.statustexts[-5:]) if sess else (),
                transfers=tuple(transfers), items_sent=sent, elapsed_s=time.monotonic() - t0,
                link=link_figures(sess))
        return VehicleResult(vehicle_id=vehicle.vehicle_id, sysid=sess.sysid, connection=vehicle.connection,
                             accepted=True, result="ACCEPTED", firmware=sess.firmware,
                             statustext=tuple(sess.statustexts[-5:]), transfers=tuple(transfers), items_sent=sent,
                             elapsed_s=time.monotonic() - t0, fence=fence, link=link_figures(sess))

    def _config(self) -> TransferConfig:
        o = self.options
        return TransferConfig(timeout_s=o.timeout_s, retries=o.retries, stall_s=o.stall_s,
                              no_space_wait_s=o.no_space_wait_s)

    def _upload_one(self, sess: VehicleSession, mtype: int, items: tuple[MissionItem, ...], firmware: str,
                    transfers: list[TransferSummary]) -> int:
        """`_upload_once`, made again when a PX4 that has just booted forgets what it accepted.

        Measured on PX4 SITL a few seconds after boot: a mission ACCEPTED, then read back as 0 items. Its
        navigator starts after the link and publishes the (empty) stored mission over ours; an empty read-back or
        a dropped mission from such a vehicle is no refusal: upload again, bounded by NOT_READY_WAIT_S."""
        t0 = sess.clock()
        for attempt in range(1, FORGOTTEN_RETRIES + 2):
            try:
                return self._upload_once(sess, mtype, items, firmware, transfers)
            except _Rejected as exc:
                if not (exc.forgotten and firmware != Firmware.ARDUPILOT and attempt <= FORGOTTEN_RETRIES
                        and _just_booted(sess) and sess.clock() - t0 < NOT_READY_WAIT_S):
                    raise
                sess.wait_for(lambda: False, FORGOTTEN_PAUSE_S)
        raise AssertionError("unreachable")

    def _upload_once(self, sess: VehicleSession, mtype: int, items: tuple[MissionItem, ...], firmware: str,
                     transfers: list[TransferSummary]) -> int:
        """Upload, read back, compare, (px4 mission) feasibility window. Raises _Rejected."""
        texts_before = len(sess.statustexts)
        watch_px4 = (mtype == MissionType.MISSION and firmware != Firmware.ARDUPILOT
                     and self.options.feasibility_wait_s > 0)
        seen: list[tuple[float, int, int, int]] = []  # (time, mission_state, mission_id, total) per MISSION_CURRENT

        def record(s: VehicleSession, msg: Any) -> None:
            if msg.get_type() == "MISSION_CURRENT":
                seen.append((s.clock(), int(msg.mission_state), s.mission_current_opaque_id, int(msg.total)))

        if watch_px4:
            sess.observers.append(record)
        try:
            up = sess.run(Upload(items, mtype, self._config(), timer=sess.timer))
            ack_at = sess.clock()
            texts_at_ack = len(sess.statustexts)
            transfers.append(_summary(up))
            if up.result == UNCONFIRMED and self.options.readback:
                # The vehicle's ERROR may answer a re-sent copy of our last item after it had stored the list:
                # the read-back decides. Holding exactly our items is success; anything else is the ERROR.
                try:
                    self._readback(sess, mtype, items, firmware, up, transfers)
                except _Rejected as exc:
                    raise _Rejected("ERROR", f"{up.reason}; read back: {exc.reason}", mtype, up.seq,
                                    describe(items[-1])) from None
            elif not up.ok:
                item = describe(items[up.seq]) if up.seq is not None and 0 <= up.seq < len(items) else ""
                reason = up.reason
                if up.result != "TIMEOUT":  # the vehicle usually explains a refusal in a STATUSTEXT
                    sess.wait_for(lambda: len(sess.statustexts) > texts_before, 0.2)
                news = [t for t in sess.statustexts[texts_before:] if t]
                if news:
                    reason += f"; vehicle says: {news[-1]}"
                if (firmware == Firmware.ARDUPILOT and mtype != MissionType.FENCE
                        and (up.seq is not None or up.restarts > 0)):
                    # The vehicle took our COUNT (it asked for items): ArduPilot truncated its list there.
                    reason += (f"; ArduPilot uploads are not atomic: the vehicle's {mission_type_name(mtype)} is "
                               f"now incomplete (cut at MISSION_COUNT and partly overwritten), re-upload it "
                               f"before flying")
                raise _Rejected(up.result, reason, mtype, up.seq, item)
            elif self.options.readback:
                self._readback(sess, mtype, items, firmware, up, transfers)
            if watch_px4:
                self._feasibility(sess, up, ack_at, seen, texts_at_ack)
        finally:
            if watch_px4:
                sess.observers.remove(record)
        return len(items)

    def _readback(self, sess: VehicleSession, mtype: int, items: tuple[MissionItem, ...], firmware: str,
                  up: TransferResult, transfers: list[TransferSummary]) -> None:
        # late answers owed to the upload: ERRORs to copies of its last item, INVALID_SEQUENCEs to any copy of an
        # item the link delayed or duplicated (at most one per copy we sent, and per item for the link's own)
        reads = 0
        while True:
            down = sess.run(Download(mtype, self._config(), timer=sess.timer, stale_acks=up.unanswered_copies,
                                     stale_invalid_sequence=max(up.sent, up.count)))
            transfers.append(_summary(down))
            reads += 1
            if down.ok or down.result not in READBACK_RETRIED or reads >= READBACK_TRIES:
                break
        if not down.ok:
            tries = f" ({reads} read-backs)" if reads > 1 else ""
            raise _Rejected(down.result, f"read-back failed{tries}: {down.reason}", mtype, down.seq)
        mismatch = compare_readback(strip_vehicle_home(items, firmware, mtype),
                                    strip_vehicle_home(down.items, firmware, mtype), firmware)
        if mismatch is not None:
            seq = mismatch.seq
            if seq is not None and firmware == Firmware.ARDUPILOT and mtype == MissionType.MISSION:
                seq += 1  # back to wire numbering
            raise _Rejected("READBACK_MISMATCH", mismatch.reason, mtype, seq,
                            forgotten=not down.items and bool(items))
        if up.opaque_id and down.opaque_id and up.opaque_id != down.opaque_id:
            raise _Rejected("OPAQUE_ID_MISMATCH", f"ACK opaque_id {up.opaque_id:#x} differs from the download's "
                                                  f"{down.opaque_id:#x}: the vehicle holds another "
                                                  f"{mission_type_name(mtype)}", mtype)

    def _feasibility(self, sess: VehicleSession, up: TransferResult, ack_at: float,
                     seen: list[tuple[float, int, int, int]], texts_at_ack: int) -> None:
        """PX4 checks a mission after ACCEPTED: accepted once a MISSION_CURRENT shows it valid (early), refused
        when it says "Mission rejected: ..." or reports the mission dropped, or still names it not valid
        (mission_state NO_MISSION) at the end of feasibility_wait_s after the ACK (protocol.mission_state)."""

        def verdict() -> MissionVerdict:
            return mission_verdict([(state, mid, total) for _t, state, mid, total in seen], up.count, up.opaque_id)

        def said_rejected() -> bool:
            return any("mission rejected" in x.lower() for x in sess.statustexts[texts_at_ack:])

        def settled() -> bool:
            return said_rejected() or verdict() in (MissionVerdict.VALID, MissionVerdict.DROPPED)

        remaining = ack_at + self.options.feasibility_wait_s - sess.clock()
        if remaining > 0:
            sess.wait_for(settled, remaining)
        not_ready = (_just_booted(sess)
                     or any("preflight fail" in x.lower() for x in sess.statustexts[texts_at_ack:]))
        if verdict() is MissionVerdict.NOT_VALID and not_ready:
            # PX4 validates a mission only once it is ready (home set, estimator up): right after boot it says
            # "Preflight Fail: ..." (not always before our verdict: no position yet, or a young clock, tell too)
            # and the mission stays NO_MISSION until then. Wait for that, bounded.
            sess.wait_for(settled, NOT_READY_WAIT_S)
        final = verdict()
        if said_rejected() or final is MissionVerdict.DROPPED:
            texts = [x for x in sess.statustexts[texts_at_ack:] if "reject" in x.lower()] or \
                sess.statustexts[texts_at_ack:]
            why = texts[-1] if texts else "MISSION_CURRENT.mission_state fell to NO_MISSION"
            raise _Rejected("FEASIBILITY", f"vehicle dropped the mission after accepting it: {why}",
                            MissionType.MISSION, forgotten=not said_rejected())
        if final is MissionVerdict.NOT_VALID:
            texts = sess.statustexts[texts_at_ack:]
            raise _Rejected("FEASIBILITY", (
                f"the vehicle holds the mission but reports it not valid (MISSION_CURRENT mission_state NO_MISSION) "
                f"{sess.clock() - ack_at:.0f} s after accepting it"
                + (f"; vehicle says: {texts[-1]}" if texts else "")), MissionType.MISSION)


NOT_READY_WAIT_S = 60.0  # (s) a vehicle still initialising gets this long to validate an accepted mission
FORGOTTEN_RETRIES = 3  # uploads made again to a just-booted PX4 that forgot an accepted list
FORGOTTEN_PAUSE_S = 1.0  # (s) before each: its navigator is starting
JUST_BOOTED_S = 30.0  # (s, its clock) a PX4 up for less, or with no position yet, is taken as still initialising
# (measured: 3/5 per-port uploads 3 s after boot were NO_MISSION for 2 s, before any "Preflight Fail" arrived)
FENCE_TYPE_ALT_MAX_POLYGON = 5.0  # FENCE_TYPE bits: 1 altitude ceiling, 4 polygons (not 2: no home circle)


def _enable_fence(sess: VehicleSession, ceiling_m: float | None, wait_s: float) -> dict[str, Any]:
    """ArduPilot stores an uploaded fence but keeps it off (FENCE_ENABLE 0): turn it on with the plan's ceiling
    and only the uploaded polygons, and read every value back. Raises _Rejected (FENCE_NOT_ENABLED) when the
    vehicle does not confirm a value: flying over a crowd with the fence off is not an option."""
    wanted: list[tuple[str, float]] = [("FENCE_TYPE", FENCE_TYPE_ALT_MAX_POLYGON)]
    if ceiling_m is not None:
        wanted.append(("FENCE_ALT_MAX", float(ceiling_m)))
    wanted.append(("FENCE_ENABLE", 1.0))  # last: enabled only once its limits are the plan's
    got: dict[str, Any] = {}
    wait = wait_s  # per value: each PARAM_SET / PARAM_REQUEST_READ is re-sent at the link's timeout meanwhile
    for name, value in wanted:
        back = sess.set_param(name, value, timeout_s=wait)
        if back is None or abs(back - value) > 1e-3 * max(1.0, abs(value)):
            why = "no PARAM_VALUE came back" if back is None else f"the vehicle reports {back:g}"
            raise _Rejected("FENCE_NOT_ENABLED", f"setting {name} to {value:g}: {why}; the fence is stored but "
                                                 f"not enabled, not flying", MissionType.FENCE)
        got[name] = back
    # read again: what the vehicle now holds, not what it echoed while being set
    for name, _ in wanted:
        value = sess.read_param(name, timeout_s=wait)
        if value is None:
            raise _Rejected("FENCE_NOT_ENABLED", f"{name} could not be read back", MissionType.FENCE)
        got[name] = value
    got["enabled"] = got.get("FENCE_ENABLE") == 1.0
    return got


def _summary(r: TransferResult) -> TransferSummary:
    return TransferSummary(mission_type_name(r.mission_type), r.kind, r.count, r.result, round(r.elapsed_s, 4),
                           r.retries + r.restarts, r.opaque_id, r.sent)


def link_figures(sess: VehicleSession | None) -> dict[str, Any] | None:
    """What the session's timer learnt about the link (ms), for the vehicle's result."""
    if sess is None:
        return None
    t = sess.timer
    return {"round_trip_ms": None if t.srtt_s is None else round(t.srtt_s * 1000, 2),
            "variation_ms": None if t.srtt_s is None else round(t.rttvar_s * 1000, 2),
            "timeout_ms": round(t.rto_s * 1000, 1), "samples": t.samples, "timeouts": t.timeouts}
