"""Arm, start and watch a fleet that has accepted its missions, as a whole.

One thread per vehicle (the same sessions the upload used). Every vehicle arms first; only when all are armed
does any start (a barrier), because the plan's separation guarantee assumes every drone flies its part. If one
fails to arm, the armed ones are disarmed and nobody starts.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import replace

from gcs_planner.geo import Origin, geodetic_to_enu
from gcs_planner.link.driver import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_MISSION_START,
    MAV_RESULT_ACCEPTED,
    VehicleSession,
    mode_auto_params,
)
from gcs_planner.mission.encode import VehicleMissions, mission_for_firmware
from gcs_planner.service.backend import NativeBackend
from gcs_planner.service.results import FleetResult, FlightOutcome, VehicleTarget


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
              missions: Mapping[int, VehicleMissions], *, timeout_s: float) -> FleetResult:
    """Fly every target (all must have accepted); returns `uploaded` with each vehicle's FlightOutcome and the
    minimum separation seen. `timeout_s` (s) bounds the whole flight."""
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

    barrier = threading.Barrier(len(targets), action=start_all)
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
            out = _fly_one(sess, barrier, last_seq, timeout_s)
        except Exception as exc:  # keep the other vehicles' outcomes
            barrier.abort()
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
    return replace(uploaded, vehicles=vehicles, flown=True, min_separation_m=sep)


def _fly_one(sess: VehicleSession, barrier: threading.Barrier, last_seq: int, timeout_s: float) -> FlightOutcome:
    arm = sess.command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    armed = arm == MAV_RESULT_ACCEPTED
    if not armed:
        barrier.abort()
        return FlightOutcome(False, False, False, reason=f"arming refused (COMMAND_ACK result {arm})"
                             if arm is not None else "arming not acknowledged")
    try:
        barrier.wait(timeout=max(8.0, timeout_s / 4))  # longer than one vehicle's worst-case arming (4 x 1.5 s)
    except threading.BrokenBarrierError:
        sess.command(MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
        return FlightOutcome(True, False, False, reason="another vehicle failed to arm: disarmed, not started")
    # start_all() has sent MISSION_START; wait for its ACK, then retry on our own if it got lost.
    sess.wait_for(lambda: MAV_CMD_MISSION_START in sess.command_acks, 1.5)
    start = sess.command_acks.get(MAV_CMD_MISSION_START)
    if start is None:
        start = sess.command(MAV_CMD_MISSION_START, 0.0, 0.0)
    if start != MAV_RESULT_ACCEPTED:
        start = sess.command(MAV_CMD_DO_SET_MODE, *mode_auto_params(sess.firmware))
    if start != MAV_RESULT_ACCEPTED:
        sess.command(MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
        return FlightOutcome(True, False, False, reason=f"mission start refused (COMMAND_ACK result {start})")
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
