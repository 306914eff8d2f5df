"""Arm, start and watch a fleet that has accepted its missions, as a whole.

One thread per vehicle (the same sessions the upload used). Every vehicle arms first; only when all are armed
does any start (a barrier), because the plan's separation guarantee assumes every drone flies its part. If one
fails to arm, the armed ones are disarmed and nobody starts. MISSION_START goes to all in one burst; a vehicle
that has not confirmed its start within START_CONFIRM_S is never started late on its own: the whole fleet is
stopped (started vehicles land where they are, the others are disarmed).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import replace

from gcs_planner.geo import Origin, geodetic_to_enu
from gcs_planner.link.driver import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_MISSION_START,
    MAV_CMD_NAV_LAND,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_IN_PROGRESS,
    VehicleSession,
    mode_auto_params,
)
from gcs_planner.mission.encode import VehicleMissions, mission_for_firmware
from gcs_planner.mission.items import Firmware
from gcs_planner.service.backend import NativeBackend
from gcs_planner.service.results import FleetResult, FlightOutcome, VehicleTarget

PAD_TOLERANCE_M = 3.0  # (m) horizontal: how far from its fleet.json home a vehicle may stand and still arm
PAD_POSITION_WAIT_S = 3.0  # (s) for a fresh GLOBAL_POSITION_INT before arming
START_CONFIRM_S = 1.0  # (s) after the burst; at a simulated 200x a second late is 200 s of someone else's flight
START_QUIET_S = 0.5  # (s) after the burst with nothing sent: an ACK normally takes milliseconds
START_HEARTBEAT_PERIOD_S = 0.15  # (s) then heartbeat requests until START_CONFIRM_S


class StartVerdict:
    """Whether every vehicle confirmed the burst's MISSION_START in time: all of them fly, or none does."""

    def __init__(self, vehicle_ids: Sequence[int]) -> None:
        self.confirmed: dict[int, bool] = {}
        self.broken = False  # a thread failed before reporting: treated as a late vehicle
        self._lock = threading.Lock()
        self.barrier = threading.Barrier(len(vehicle_ids))

    def report(self, vehicle_id: int, confirmed: bool) -> None:
        with self._lock:
            self.confirmed[vehicle_id] = confirmed

    @property
    def late(self) -> list[int]:
        with self._lock:
            return sorted(v for v, ok in self.confirmed.items() if not ok)


class SeparationTracker:
    """The fleet's minimum pairwise distance (m) from each vehicle's latest GLOBAL_POSITION_INT."""

    def __init__(self, origin: Origin) -> None:
        self.origin = origin
        self.min_m = math.inf
        self._pos: dict[int, tuple[float, float, float]] = {}
        self._lock = threading.Lock()

    def update(self, vehicle_id: int, lat_deg: float, lon_deg: float, alt_rel_m: float) -> None:
        x, y, _ = geodetic_to_enu(self.origin, lat_deg, lon_deg, self.origin.alt_amsl_m)
        p = (x, y, alt_rel_m)
        with self._lock:
            self._pos[vehicle_id] = p
            for other, q in self._pos.items():
                if other != vehicle_id:
                    self.min_m = min(self.min_m, math.dist(p, q))


def fly_fleet(backend: NativeBackend, targets: Sequence[VehicleTarget], uploaded: FleetResult,
              missions: Mapping[int, VehicleMissions], *, timeout_s: float,
              pad_tolerance_m: float | None = None) -> FleetResult:
    """Fly every target (all must have accepted); returns `uploaded` with each vehicle's FlightOutcome and the
    minimum separation seen. `timeout_s` (s) bounds the whole flight. With `pad_tolerance_m` (m; upload_fleet
    passes PAD_TOLERANCE_M) nobody arms unless every vehicle reports a position that close to its target's home:
    a swapped connection would otherwise fly drone A's mission from pad B."""
    if not targets:
        return uploaded
    h = targets[0].home
    tracker = SeparationTracker(Origin(h[0], h[1], h[2]))
    sessions = [backend.sessions[t.vehicle_id] for t in targets]

    def start_all() -> None:
        # Run by the last thread to arm: every MISSION_START leaves within microseconds of the others. At a
        # simulated 200x, 10 ms of skew would be 2 s of flight, i.e. metres of lost separation.
        packets = []
        for s in sessions:
            s.command_acks.pop(MAV_CMD_MISSION_START, None)
            ch = s.channel
            packets.append((ch.link, ch.link.pack_for(ch.sysid or 0, ch.command_long_message(MAV_CMD_MISSION_START))))
        for link, packet in packets:  # packed beforehand: the burst is only sendto calls
            link.send_packed(packet)

    pads = threading.Barrier(len(targets))
    barrier = threading.Barrier(len(targets), action=start_all)
    verdict = StartVerdict([t.vehicle_id for t in targets])
    outcomes: dict[int, FlightOutcome] = {}
    lock = threading.Lock()

    def work(t: VehicleTarget) -> None:
        sess = backend.sessions[t.vehicle_id]
        last_seq = len(mission_for_firmware(missions[t.vehicle_id], sess.firmware, t.home)) - 1

        def on_msg(s: VehicleSession, msg: object) -> None:
            if msg.get_type() == "GLOBAL_POSITION_INT":  # type: ignore[attr-defined]
                tracker.update(t.vehicle_id, msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1000.0)  # type: ignore

        sess.observers.append(on_msg)
        try:
            out = None
            if pad_tolerance_m is not None:
                out = _check_pad(sess, t, pads, pad_tolerance_m)
            if out is None:
                out = _fly_one(sess, t.vehicle_id, barrier, verdict, last_seq, timeout_s)
        except Exception as exc:  # keep the other vehicles' outcomes
            pads.abort()
            barrier.abort()
            verdict.barrier.abort()
            out = FlightOutcome(False, False, False, reason=f"{type(exc).__name__}: {exc}")
        finally:
            sess.observers.remove(on_msg)
        with lock:
            outcomes[t.vehicle_id] = out

    threads = [threading.Thread(target=work, args=(t,), name=f"fly-{t.vehicle_id}", daemon=True) for t in targets]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    vehicles = tuple(replace(v, flight=outcomes.get(v.vehicle_id)) for v in uploaded.vehicles)
    sep = tracker.min_m if math.isfinite(tracker.min_m) else None
    note = uploaded.note
    off_pad = sorted(vid for vid, o in outcomes.items()
                     if o.reason.startswith(("not on its pad", "no GLOBAL_POSITION_INT")))
    if off_pad:
        vehicles = tuple(replace(v, flight=outcomes.get(v.vehicle_id)) for v in uploaded.vehicles)
        return replace(uploaded, vehicles=vehicles, flown=False, note=(
            f"not flown: vehicle(s) {', '.join(map(str, off_pad))} not shown on their pads (fleet.json home within "
            f"{pad_tolerance_m:g} m); nobody was armed"))
    late = verdict.late
    if late or verdict.broken:
        note = (f"start aborted: vehicle(s) {', '.join(map(str, late)) or '?'} did not confirm MISSION_START within "
                f"{START_CONFIRM_S:g} s of the burst; the fleet flies only as a whole, so every vehicle was "
                f"stopped (started ones landed, the others disarmed)")
    return replace(uploaded, vehicles=vehicles, flown=True, min_separation_m=sep, note=note)


def _check_pad(sess: VehicleSession, t: VehicleTarget, pads: threading.Barrier,
               tolerance_m: float) -> FlightOutcome | None:
    """None when this vehicle and every other one stand on their pads; else why this one is not armed."""
    pos = sess.fresh_position(PAD_POSITION_WAIT_S)
    why = ""
    if pos is None:
        why = f"no GLOBAL_POSITION_INT within {PAD_POSITION_WAIT_S:g} s: cannot tell it is on its pad"
    else:
        x, y, _ = geodetic_to_enu(Origin(*t.home), pos.lat / 1e7, pos.lon / 1e7, t.home[2])
        off = math.hypot(x, y)
        if not off <= tolerance_m:
            why = (f"not on its pad: it reports {pos.lat / 1e7:.7f}, {pos.lon / 1e7:.7f}, {off:.1f} m from "
                   f"fleet.json's home {t.home[0]:.7f}, {t.home[1]:.7f} (limit {tolerance_m:g} m; a swapped "
                   f"connection?)")
    if why:
        pads.abort()
        return FlightOutcome(False, False, False, reason=f"{why}: nobody armed")
    try:
        pads.wait(timeout=PAD_POSITION_WAIT_S + 5.0)
    except threading.BrokenBarrierError:
        return FlightOutcome(False, False, False, reason="another vehicle is not on its pad: nobody armed")
    return None


def _fly_one(sess: VehicleSession, vehicle_id: int, barrier: threading.Barrier, verdict: StartVerdict,
             last_seq: int, timeout_s: float) -> FlightOutcome:
    arm = sess.command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    armed = arm == MAV_RESULT_ACCEPTED
    if not armed:
        barrier.abort()
        # A lost ACK (None) may hide an armed vehicle, and a refusal may be stale: disarm either way, and
        # believe only a heartbeat received afterwards.
        state = "disarmed" if _disarm(sess) else "STILL ARMED (disarm not confirmed)"
        return FlightOutcome(False, False, False, reason=(f"arming refused (COMMAND_ACK result {arm})"
                                                          if arm is not None else "arming not acknowledged")
                             + f": disarm sent, {state}")
    try:
        barrier.wait(timeout=max(8.0, timeout_s / 4))  # longer than one vehicle's worst-case arming (4 x 1.5 s)
    except threading.BrokenBarrierError:
        state = "disarmed" if _disarm(sess) else "STILL ARMED (disarm not confirmed)"
        return FlightOutcome(True, False, False, reason=f"another vehicle failed to arm: {state}, not started")
    # start_all() has sent MISSION_START to every vehicle at once. No retry on our own: a start seconds after
    # the others' is a different (unverified) schedule. Either all confirm within START_CONFIRM_S or all stop.
    def answered() -> bool:
        return (sess.command_acks.get(MAV_CMD_MISSION_START, MAV_RESULT_IN_PROGRESS) != MAV_RESULT_IN_PROGRESS
                or _mission_running(sess))

    deadline = sess.clock() + START_CONFIRM_S
    # Normally the ACK is back within milliseconds and nothing else is sent: extra traffic right at the start
    # costs the simulated fleet its timing. Only a missing ACK makes us ask for heartbeats (a started vehicle
    # shows the mission mode in them).
    wait_s = START_QUIET_S
    while not sess.wait_for(answered, min(wait_s, max(0.0, deadline - sess.clock()))):
        if sess.clock() >= deadline:
            break
        sess.request_heartbeat()
        wait_s = START_HEARTBEAT_PERIOD_S
    confirmed = sess.command_acks.get(MAV_CMD_MISSION_START) == MAV_RESULT_ACCEPTED or _mission_running(sess)
    verdict.report(vehicle_id, confirmed)
    try:
        verdict.barrier.wait(timeout=START_CONFIRM_S + 5.0)  # every thread arrives within START_CONFIRM_S
    except threading.BrokenBarrierError:
        verdict.broken = True
    late = verdict.late
    if late or verdict.broken or not confirmed:
        why = (f"fleet start aborted (vehicle(s) {', '.join(map(str, late or [vehicle_id]))} did not confirm "
               f"MISSION_START within {START_CONFIRM_S:g} s, ACK result "
               f"{sess.command_acks.get(MAV_CMD_MISSION_START)} here)")
        return _stop(sess, confirmed, timeout_s, why)
    sess.was_armed = True

    def done() -> bool:
        return bool(sess.reached) and max(sess.reached) >= last_seq and not sess.armed

    finished = sess.wait_for(done, timeout_s)
    reached = tuple(sorted(set(sess.reached)))
    if finished:
        return FlightOutcome(True, True, True, reached)
    if not sess.armed and sess.heartbeat is not None:
        why = f"disarmed before the last item (reached up to seq {max(reached) if reached else 'none'} of {last_seq})"
    else:
        why = f"flight not finished within {timeout_s:.0f} s"
    return FlightOutcome(True, True, False, reached, reason=why)


def _mission_running(sess: VehicleSession) -> bool:
    """Armed in the mission (AUTO) mode per the latest heartbeat: the start took even if its ACK was lost."""
    hb = sess.heartbeat
    if hb is None or not sess.armed:
        return False
    _, main, sub = mode_auto_params(sess.firmware)
    auto = int(main) if sess.firmware == Firmware.ARDUPILOT else (int(main) << 16) | (int(sub) << 24)
    return int(hb.custom_mode) == auto


def _disarm(sess: VehicleSession, attempts: int = 2) -> bool:
    """Disarm a vehicle on the ground; True once a fresh heartbeat shows it disarmed."""
    for _ in range(attempts):
        sess.command(MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
        if sess.confirm_disarmed(2.0):
            return True
    return False


def _stop(sess: VehicleSession, started: bool, timeout_s: float, why: str) -> FlightOutcome:
    """Bring a vehicle of an aborted start back to rest: land a started one where it is (above its own pad,
    it has only just left it), disarm one on the ground; confirmed from its heartbeat within `timeout_s` (s)."""
    disarmed = False
    if not started:
        sess.command(MAV_CMD_COMPONENT_ARM_DISARM, 0.0)  # refused by a flying vehicle: then it lands below
        disarmed = sess.confirm_disarmed(2.0)
    if not disarmed:
        sess.command(MAV_CMD_NAV_LAND, 0.0)
        disarmed = sess.confirm_disarmed(timeout_s)  # auto-disarm after touch-down
        if not disarmed:
            sess.command(MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
            disarmed = sess.confirm_disarmed(2.0)
    state = "STILL ARMED" if not disarmed else ("landed and disarmed" if started else "disarmed on the ground")
    return FlightOutcome(True, started, False, tuple(sorted(set(sess.reached))), reason=f"{why}: {state}")
