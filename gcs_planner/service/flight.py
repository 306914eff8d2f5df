"""Arm, start and watch a fleet that has accepted its missions, as a whole.

One thread per vehicle (the same sessions the upload used). Each vehicle is first asked to stream its position
(GLOBAL_POSITION_INT at POSITION_HZ on its own clock, less from a fast simulation: `stream_rates`; ArduPilot sends
none unless asked), its mission progress and its landed state. Every vehicle arms first (ArduPilot in GUIDED: AUTO
is not armable; a vehicle still initialising is asked again until READY_WAIT_S); only when all are armed does any
start (a barrier), because the plan's separation guarantee assumes every drone flies its part. If one fails to arm,
the armed ones are disarmed and nobody starts. MISSION_START goes to all in one burst; a lost one is re-sent at the
link's timeout only while a start that late keeps the plan's separation (FlightPlan.start_tolerance_s, on the
vehicle's clock). A vehicle that has not confirmed its start by then is never started late on its own: the whole
fleet is stopped (started vehicles land where they are, the others are disarmed).

A vehicle has completed when it has started its last item (the landing), is on the ground and is disarmed
(ArduPilot sends no MISSION_ITEM_REACHED for a final NAV_LAND: it disarms on touch-down). Its flight is bounded
on its own clock (the modelled flight time x FLIGHT_LIMIT_FACTOR + FLIGHT_LIMIT_MARGIN_S, so a simulator slower
than its --speedup is not cut off) and by contact (CONTACT_LOST_S without a message). What was flown is judged
from the recorded positions (gcs_planner.flight.observed): separation, lateness against the modelled schedule,
track deviation, landing offset, flight time.

A vehicle that strays from its modelled track (farther than the plan's clearance, at least 3 m, for a second of its
clock: gcs_planner.flight.guard) is landed where it is while the others fly on; its outcome says why.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from gcs_planner.geo import Origin, geodetic_to_enu
from gcs_planner.link.driver import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MISSION_CURRENT,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_MISSION_START,
    MAV_CMD_NAV_LAND,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_IN_PROGRESS,
    MSG_EXTENDED_SYS_STATE,
    MSG_GLOBAL_POSITION_INT,
    MSG_MISSION_CURRENT,
    MSG_SYS_STATUS,
    VehicleSession,
    mode_auto_params,
)
from gcs_planner.mission.encode import SPEED_TYPE_GROUND, VehicleMissions, mission_for_firmware
from gcs_planner.mission.items import Command, Firmware
from gcs_planner.planning.trajectories import Plan
from gcs_planner.service.backend import NativeBackend
from gcs_planner.service.results import FleetResult, FlightOutcome, VehicleTarget

if TYPE_CHECKING:
    from gcs_planner.flight.guard import TrackGuard
    from gcs_planner.flight.pacing import Pacer
    from gcs_planner.flight.schedule import Schedule

PAD_TOLERANCE_M = 3.0  # (m) horizontal: how far from its fleet.json home a vehicle may stand and still arm
PAD_POSITION_WAIT_S = 3.0  # (s) for a fresh GLOBAL_POSITION_INT before arming
START_CONFIRM_S = 1.0  # (s) after the burst at least; at a simulated 200x a second late is 200 s of flight
START_HEARTBEAT_PERIOD_S = 0.05  # (s) the fastest re-send / heartbeat request while a start is unconfirmed
START_RESENDS_MIN = 4  # the first re-send comes within a quarter of the re-send window at the latest
START_TOLERANCE_WAIT_S = 5.0  # (s) slack for the other threads at the start barrier
POSITION_HZ = 10.0  # GLOBAL_POSITION_INT asked for, on the vehicle's clock ...
MIN_POSITION_HZ = 5.0  # ... but no less than this (the figures' floor) when a fast simulation caps it:
PROGRESS_HZ = 2.0  # MISSION_CURRENT, EXTENDED_SYS_STATE and SYS_STATUS (at least MIN_PROGRESS_HZ)
MIN_PROGRESS_HZ = 1.0
# messages per second of ours, per vehicle, above which a fast simulation's telemetry outruns the ground station
# (measured, 5 stub vehicles at 100x on 2 cores: 1600 messages/s each made the flight 2.6 s instead of 1.95 s)
WALL_POSITION_HZ = 500.0
WALL_PROGRESS_HZ = 100.0
READY_WAIT_S = 60.0  # (s) a vehicle refusing to arm (pre-arm checks still failing after boot) is asked again
ARM_RETRY_S = 1.0
DISARM_ASK_S = 0.05  # (s) landed at the end and still armed: a heartbeat is asked for this often
PREARM_REPORT_WAIT_S = 3.0  # (s) a vehicle that reports no pre-arm verdict in this time is taken as ready
ARM_SETTLE_S = 3.0  # (s, the vehicle's clock) armed before the start: ArduCopter's take-off spool-up then takes
# the same time on every vehicle (measured: 1.7 s after a settled arm, up to 4 s right after arming); below its
# DISARM_DELAY (10 s), after which an armed copter that has not taken off disarms itself
FLIGHT_LIMIT_FACTOR = 1.5  # a flight may take this many times its modelled time (vehicle clock) ...
FLIGHT_LIMIT_MARGIN_S = 60.0  # ... plus this
UNMODELLED_LIMIT_FACTOR = 4.0  # a plan without a modelled flight (px4, a trajectory flown as it is): looser
CONTACT_LOST_S = 30.0  # (s, ours) without any message from a flying vehicle: it is lost
PACE_PERIOD_S = 0.25  # (s, the vehicle's clock) between two pacing steps of a vehicle (and release checks)
LANDED_ALT_M = 0.3  # relative altitude below which a vehicle without EXTENDED_SYS_STATE counts as on the ground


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


@dataclass
class _Watch:
    """What one vehicle's thread learns about its flight (read by fly_fleet when every thread is done)."""

    start_vehicle_s: float | None = None  # its clock when it started the mission
    disarm_vehicle_s: float | None = None
    max_current_seq: int = -1
    # the start on its own clock lies between its last position before its MISSION_START ACK and its first
    # position after it (10 Hz on its clock: 0.1 s), whatever the link latency or the simulator's pace
    ack_position_s: float | None = None
    acked: bool = False
    after_position_s: float | None = None
    progress: list[tuple[float, int]] = field(default_factory=list)  # (its clock, mission seq) at each change
    start_resends: int = 0  # MISSION_START re-sent (lost, or its ACK lost)
    off_track: str = ""  # why its guard says it must be landed (flight.guard), once it does

    def bracketed_start(self) -> float | None:
        if self.ack_position_s is not None and self.after_position_s is not None:
            return 0.5 * (self.ack_position_s + min(self.after_position_s, self.ack_position_s + 1.0))
        return self.after_position_s


PACE_MAX_CLOCK_RATE = 10.0  # vehicles whose clock runs faster than ours by more are not paced (a fast simulation:
# a correction would come tens of its seconds late)
RELEASE_NEAR_M = 1.5  # (m) a vehicle this close to its sync waypoint, with it as current item, is holding there
RELEASE_TRIES = 5  # the release (both messages) sent at most this often (every PACE_PERIOD_S) until it has left


@dataclass
class _Release:
    """A paced vehicle's sync waypoint: it holds there until its hold ends, or until the ground station releases
    it at the schedule's departure (DO_SET_MISSION_CURRENT and MISSION_SET_CURRENT to the item after it),
    whichever comes first. The hold starts when the vehicle arrives (PX4: within its acceptance radius), so on its
    own a vehicle that took off late leaves late; released, the fleet leaves together (measured on PX4 SITL: sync
    departures up to 2.4 s apart on their own)."""

    sync_seq: int
    point_m: tuple[float, float, float]
    depart_s: float  # when it is released, s from the mission start (the modelled departure or before it)
    tries: int = 0
    released_at_s: float | None = None  # elapsed (its clock) of the first release sent


def _release_for(plan: Plan, vehicle_id: int, items: Sequence[Any], depart_s: float | None) -> _Release | None:
    """Where and when the vehicle is released: at the schedule's departure, or RELEASE_EARLY_S before it when
    every drone of the plan holds longer than that (PX4 plans: fit.FIRMWARE_SYNC_HOLD_S), so that the fleet leaves
    together even if some arrived early. Released early, the fleet runs early as a whole, which its separation
    does not mind."""
    from gcs_planner.flight.fit import RELEASE_EARLY_S

    flight = plan.flight.of(vehicle_id) if plan.flight is not None else None
    seq = next((it.seq for it in items if it.command == Command.NAV_WAYPOINT), None)
    if flight is None or plan.flight is None or seq is None or depart_s is None or flight.holds_s[0] <= 0:
        return None
    shortest = min(f.holds_s[0] for f in plan.flight.drones)
    early = RELEASE_EARLY_S if shortest >= RELEASE_EARLY_S + 1.0 else 0.0
    w = flight.waypoints_m[0]
    return _Release(int(seq), (float(w[0]), float(w[1]), float(w[2])), depart_s - early)


def _pacer(plan: Plan | None, targets: Sequence[VehicleTarget],
           pace: bool | None) -> tuple[Pacer | None, dict[int, Schedule]]:
    """(Pacer, schedules by vehicle) when the fleet is paced, else (None, {}). Default (pace None): a fleet of two
    or more flying a plan fitted for PX4, whose navigator keeps the model's schedule least well."""
    if plan is None or plan.flight is None or len(targets) < 2:
        return None, {}
    if pace is False or (pace is None and plan.flight.firmware != Firmware.PX4):
        return None, {}
    from gcs_planner.flight.pacing import PacedLeg, Pacer
    from gcs_planner.flight.schedule import schedules

    scheds = schedules(plan)
    legs = {}
    for t in targets:
        s = scheds.get(t.vehicle_id)
        if s is None or s.depart_s is None or s.land_start_s is None or s.cruise_mps is None:
            return None, {}
        legs[t.vehicle_id] = PacedLeg(s.depart_s, s.land_start_s, s.cruise_mps)
    return Pacer(legs), scheds


def _pace_step(sess: VehicleSession, vehicle_id: int, pacer: Pacer, sched: Schedule, watch: _Watch, origin: Origin,
               home_alt_m: float, release: _Release | None = None) -> None:
    """Release the vehicle from its sync waypoint on time (`_Release`); measure its lateness at its latest position
    and send the speed the pacer asks for (no wait for an ACK: an unchanged command is sent again later, and a lost
    one is re-sent by the pacer)."""
    from gcs_planner.flight.schedule import local_point, place_on_schedule

    pos = sess.position
    rate = sess.clock_rate
    if pos is None or watch.start_vehicle_s is None or (rate is not None and rate > PACE_MAX_CLOCK_RATE):
        return
    elapsed = int(pos.time_boot_ms) / 1000.0 - watch.start_vehicle_s
    point = local_point(origin, pos.lat / 1e7, pos.lon / 1e7, pos.relative_alt / 1000.0, home_alt_m)
    if release is not None and release.tries < RELEASE_TRIES and elapsed >= release.depart_s:
        mc = sess.mission_current
        holding = (mc is not None and int(mc.seq) == release.sync_seq
                   and math.dist(point, release.point_m) <= RELEASE_NEAR_M)
        if holding:
            release.tries += 1
            if release.released_at_s is None:
                release.released_at_s = elapsed
            # both ways: PX4 SITL (main of 2026-05) answers the command UNSUPPORTED and holds on, measured, and
            # goes on at once on the message; ArduPilot takes either (the same item: nothing is skipped twice)
            sess.channel.command_long(MAV_CMD_DO_SET_MISSION_CURRENT, float(release.sync_seq + 1))
            sess.channel.mission_set_current(release.sync_seq + 1)
        elif mc is not None and int(mc.seq) > release.sync_seq:
            release.tries = RELEASE_TRIES  # it has left: nothing more to release
    late, _off = place_on_schedule(sched, elapsed, point)
    now = sess.clock()
    if late is not None:
        pacer.observe(vehicle_id, elapsed, late, now)
    speed = pacer.command(vehicle_id, elapsed, now)
    if speed is not None:
        sess.channel.command_long(Command.DO_CHANGE_SPEED, SPEED_TYPE_GROUND, float(speed), -1.0)


def _guard_step(guard: TrackGuard, watch: _Watch, msg: Any, origin: Origin, home_alt_m: float) -> None:
    """A GLOBAL_POSITION_INT of a started vehicle to its guard (flight.guard), as it arrives: a flyaway is seen
    within a position of its limit, whatever the simulation's speed; the flight loop lands it."""
    from gcs_planner.flight.schedule import local_point

    if watch.start_vehicle_s is None or watch.off_track:
        return
    elapsed = int(msg.time_boot_ms) / 1000.0 - watch.start_vehicle_s
    why = guard.observe(elapsed, local_point(origin, msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1000.0,
                                             home_alt_m))
    if why:
        watch.off_track = why


def _guards(plan: Plan | None, targets: Sequence[VehicleTarget],
            scheds: Mapping[int, Schedule]) -> dict[int, TrackGuard]:
    """A TrackGuard per vehicle on its modelled track (`scheds`: the fitted flight's, else its trajectory)."""
    if plan is None:
        return {}
    from gcs_planner.flight.guard import TrackGuard, guard_limit_m

    limit = guard_limit_m(plan.limits)
    return {t.vehicle_id: TrackGuard(scheds[t.vehicle_id].points_m, limit) for t in targets
            if t.vehicle_id in scheds}


def fly_fleet(backend: NativeBackend, targets: Sequence[VehicleTarget], uploaded: FleetResult,
              missions: Mapping[int, VehicleMissions], *, timeout_s: float,
              pad_tolerance_m: float | None = None, plan: Plan | None = None,
              clock_rate: float | None = None) -> FleetResult:
    """Fly every target (all must have accepted); returns `uploaded` with each vehicle's FlightOutcome and what
    the recorded positions show (FleetResult.figures, min_separation_m). `timeout_s` (s, ours) bounds the whole
    flight; the flight is also bounded on each vehicle's clock by the modelled flight time of `plan.flight`
    (or the plan's last time). With `pad_tolerance_m` (m; upload_fleet passes PAD_TOLERANCE_M) nobody arms unless
    every vehicle reports a position that close to its target's home: a swapped connection would otherwise fly
    drone A's mission from pad B. `clock_rate`: the vehicles' clock rate where the caller knows it (a simulator's
    speed-up), for the telemetry rates asked for before it is measured (`stream_rates`)."""
    if not targets:
        return uploaded
    h = targets[0].home
    origin = Origin(h[0], h[1], h[2])
    sessions = [backend.sessions[t.vehicle_id] for t in targets]
    burst_at: list[float] = []

    def start_all() -> None:
        # Run by the last thread to arm: every MISSION_START leaves within microseconds of the others. At a
        # simulated 200x, 10 ms of skew would be 2 s of flight, i.e. metres of lost separation.
        packets = []
        for s in sessions:
            s.command_acks.pop(MAV_CMD_MISSION_START, None)
            ch = s.channel
            packets.append((ch.link, ch.link.pack_for(ch.sysid or 0, ch.command_long_message(MAV_CMD_MISSION_START))))
        burst_at.append(sessions[0].clock())
        for link, packet in packets:  # packed beforehand: the burst is only sendto calls
            link.send_packed(packet)

    ready_wait = min(READY_WAIT_S, max(8.0, timeout_s))
    pads = threading.Barrier(len(targets))
    ready = threading.Barrier(len(targets))
    barrier = threading.Barrier(len(targets), action=start_all)
    verdict = StartVerdict([t.vehicle_id for t in targets])
    outcomes: dict[int, FlightOutcome] = {}
    watches: dict[int, _Watch] = {}
    lock = threading.Lock()
    limits = _vehicle_limits(plan, [t.vehicle_id for t in targets])
    tolerance = plan.flight.start_tolerance_s if plan is not None and plan.flight is not None else 0.0
    pacer, scheds = _pacer(plan, targets, backend.options.pace)
    if plan is not None and not scheds:  # the modelled tracks, once: for the guards and the figures
        from gcs_planner.flight.schedule import schedules

        scheds = schedules(plan)
    guards = _guards(plan, targets, scheds)
    releases: dict[int, _Release | None] = {}
    frame = plan.origin if plan is not None else origin

    def work(t: VehicleTarget) -> None:
        sess = backend.sessions[t.vehicle_id]
        last_seq = len(mission_for_firmware(missions[t.vehicle_id], sess.firmware, t.home)) - 1
        watch = _Watch()

        def on_msg(s: VehicleSession, msg: Any) -> None:
            kind = msg.get_type()
            if kind == "MISSION_CURRENT" and watch.start_vehicle_s is not None:
                watch.max_current_seq = max(watch.max_current_seq, int(msg.seq))
                if (not watch.progress or watch.progress[-1][1] != int(msg.seq)) and s.vehicle_clock is not None:
                    watch.progress.append((s.vehicle_clock[1], int(msg.seq)))
            elif (kind == "COMMAND_ACK" and int(msg.command) == MAV_CMD_MISSION_START and burst_at
                  and not watch.acked):
                watch.acked = True
                watch.ack_position_s = None if s.vehicle_clock is None else s.vehicle_clock[1]
            elif kind == "GLOBAL_POSITION_INT":
                if watch.acked and watch.after_position_s is None:
                    watch.after_position_s = int(msg.time_boot_ms) / 1000.0
                guard = guards.get(t.vehicle_id)
                if guard is not None:
                    _guard_step(guard, watch, msg, frame, t.home[2])

        sess.observers.append(on_msg)
        try:
            _ask_streams(sess, clock_rate)
            out = None
            if pad_tolerance_m is not None:
                out = _check_pad(sess, t, pads, pad_tolerance_m, ready_wait)
            if out is None:
                out = _wait_ready(sess, ready, ready_wait)
            pace = None
            if pacer is not None and plan is not None:
                items = mission_for_firmware(missions[t.vehicle_id], sess.firmware, t.home)
                release = _release_for(plan, t.vehicle_id, items, scheds[t.vehicle_id].depart_s)
                releases[t.vehicle_id] = release

                def pace() -> None:
                    _pace_step(sess, t.vehicle_id, pacer, scheds[t.vehicle_id], watch, frame, t.home[2], release)
            if out is None:
                out = _fly_one(sess, t.vehicle_id, barrier, verdict, last_seq, timeout_s, ready_wait, watch,
                               burst_at, limits.get(t.vehicle_id), tolerance, pace)
            else:
                barrier.abort()
        except Exception as exc:  # keep the other vehicles' outcomes
            pads.abort()
            ready.abort()
            barrier.abort()
            verdict.barrier.abort()
            out = FlightOutcome(False, False, False, reason=f"{type(exc).__name__}: {exc}")
        finally:
            sess.observers.remove(on_msg)
            sess.recording = False
        with lock:
            outcomes[t.vehicle_id] = out
            watches[t.vehicle_id] = watch

    threads = [threading.Thread(target=work, args=(t,), name=f"fly-{t.vehicle_id}", daemon=True) for t in targets]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    note = uploaded.note
    off_pad = sorted(vid for vid, o in outcomes.items()
                     if o.reason.startswith(("not on its pad", "no GLOBAL_POSITION_INT")))
    if off_pad:
        vehicles = tuple(replace(v, flight=outcomes.get(v.vehicle_id)) for v in uploaded.vehicles)
        return replace(uploaded, vehicles=vehicles, flown=False, note=(
            f"not flown: vehicle(s) {', '.join(map(str, off_pad))} not shown on their pads (fleet.json home within "
            f"{pad_tolerance_m:g} m); nobody was armed"))
    figures = _figures(plan, targets, sessions, watches, origin, scheds)
    if figures is not None and pacer is not None:
        figures["pacing"] = {str(vid): {**v, "released_at_s": None if releases.get(vid) is None
                                        else releases[vid].released_at_s}  # type: ignore[union-attr]
                             for vid, v in pacer.summary().items()}
    outcomes = {vid: replace(o, positions=len(backend.sessions[vid].track),
                             flight_time_s=_flight_time(watches.get(vid)),
                             start_resends=watches[vid].start_resends if vid in watches else 0)
                for vid, o in outcomes.items()}
    vehicles = tuple(replace(v, flight=outcomes.get(v.vehicle_id)) for v in uploaded.vehicles)
    late = verdict.late
    if late or verdict.broken:
        note = (f"start aborted: vehicle(s) {', '.join(map(str, late)) or '?'} did not confirm MISSION_START in "
                f"time (re-sent only while a start that late keeps the plan's separation: "
                f"{tolerance:g} s of the vehicles' clock); the fleet flies only as a whole, so every vehicle was "
                f"stopped (started ones landed, the others disarmed)")
    sep = None if figures is None else figures.get("min_separation_m")
    return replace(uploaded, vehicles=vehicles, flown=True, min_separation_m=sep, note=note, figures=figures)


def start_window(burst_s: float, tolerance_s: float, clock_rate: float | None, rto_s: float) -> tuple[float, float]:
    """(re-send MISSION_START until, wait for its confirmation until), our clock: re-sent while the vehicle's
    clock has run at most tolerance_s since the burst, confirmed up to a timeout after the last re-send."""
    rate = clock_rate if clock_rate is not None and clock_rate > 0.01 else 1.0
    resend_until = burst_s + tolerance_s / rate
    return resend_until, max(burst_s + START_CONFIRM_S, resend_until + rto_s)


def stream_rates(clock_rate: float | None) -> tuple[float, float]:
    """(position Hz, progress Hz) to ask for, on the vehicle's clock, of a vehicle whose clock runs clock_rate
    times ours (None: as ours): POSITION_HZ and PROGRESS_HZ, lowered for a fast simulation so that it sends at
    most WALL_POSITION_HZ / WALL_PROGRESS_HZ of our seconds, but never below MIN_POSITION_HZ / MIN_PROGRESS_HZ."""
    rate = clock_rate if clock_rate is not None and clock_rate > 0 else 1.0
    return (max(MIN_POSITION_HZ, min(POSITION_HZ, WALL_POSITION_HZ / rate)),
            max(MIN_PROGRESS_HZ, min(PROGRESS_HZ, WALL_PROGRESS_HZ / rate)))


def _ask_streams(sess: VehicleSession, clock_rate: float | None) -> None:
    """Positions, mission progress and landed state, streamed on the vehicle's clock (`stream_rates` of its
    measured clock rate, else of the caller's `clock_rate`); a vehicle that does not acknowledge is not failed
    for it (it may stream them anyway, as PX4 does)."""
    position_hz, progress_hz = stream_rates(sess.clock_rate or clock_rate)
    for mid, hz in ((MSG_GLOBAL_POSITION_INT, position_hz), (MSG_MISSION_CURRENT, progress_hz),
                    (MSG_EXTENDED_SYS_STATE, progress_hz), (MSG_SYS_STATUS, progress_hz)):
        sess.set_message_interval(mid, hz, within_s=min(sess.stall_s, 3.0))


def _vehicle_limits(plan: Plan | None, ids: Sequence[int]) -> dict[int, float]:
    """Per vehicle: how long (s, its clock) its flight may take before it counts as not finished."""
    out: dict[int, float] = {}
    for vid in ids:
        if plan is not None and plan.flight is not None and plan.flight.of(vid) is not None:
            out[vid] = FLIGHT_LIMIT_FACTOR * plan.flight.of(vid).disarm_s + FLIGHT_LIMIT_MARGIN_S  # type: ignore
        elif plan is not None:  # no modelled flight: the trajectories' times are not what a vehicle flies
            planned = max((d.times_s[-1] for d in plan.drones if d.id == vid), default=None)
            if planned is not None:
                out[vid] = UNMODELLED_LIMIT_FACTOR * planned + 2 * FLIGHT_LIMIT_MARGIN_S
    return out


def _flight_time(w: _Watch | None) -> float | None:
    if w is None or w.start_vehicle_s is None or w.disarm_vehicle_s is None:
        return None
    return w.disarm_vehicle_s - w.start_vehicle_s


def _figures(plan: Plan | None, targets: Sequence[VehicleTarget], sessions: Sequence[VehicleSession],
             watches: Mapping[int, _Watch], origin: Origin, scheds: Mapping[int, Schedule]) -> dict | None:
    """The flight as the recorded positions show it (observed.compare against `scheds`, the modelled flights'
    samples), or only the closest approach when the plan has no modelled flight; None when nothing was
    recorded."""
    from gcs_planner.flight.observed import compare, min_separation, to_local

    if plan is not None:
        origin = plan.origin  # the plan's frame: tracks compare with its modelled flights
    tracks = {}
    for t, s in zip(targets, sessions, strict=True):
        w = watches.get(t.vehicle_id)
        if w is None or w.start_vehicle_s is None or not s.track:
            continue
        # altitudes are reported above each vehicle's own home; its home may stand higher than the origin
        offset = t.home[2] - origin.alt_amsl_m
        tracks[t.vehicle_id] = to_local(origin, s.track, w.start_vehicle_s, offset)
    if not tracks:
        return None
    flown = {str(vid): {"times_s": [round(float(x), 3) for x in tr.times_s],
                        "points_m": [[round(float(c), 3) for c in p] for p in tr.points_m],
                        "progress": [[round(t - (watches[vid].start_vehicle_s or 0.0), 3), seq]
                                     for t, seq in watches[vid].progress]}
             for vid, tr in tracks.items()}
    if plan is None or plan.flight is None or any(plan.flight.of(t.vehicle_id) is None for t in targets):
        sep = min_separation(tracks)
        return {"min_separation_m": None if sep is None else round(sep[0], 3),
                "min_separation_pair": None if sep is None else list(sep[1]),
                "min_separation_at_s": None if sep is None else round(sep[2], 3), "flown": flown}
    ids = [t.vehicle_id for t in targets]
    modelled = {vid: (scheds[vid].times_s, scheds[vid].points_m) for vid in ids}
    flights = {vid: plan.flight.of(vid) for vid in ids}
    pads = {d.id: d.pad_m for d in plan.drones}
    times = {vid: _flight_time(watches.get(vid)) for vid in ids}
    return {**compare(flights, modelled, tracks, pads, times).to_json(), "flown": flown}  # type: ignore[arg-type]


def _check_pad(sess: VehicleSession, t: VehicleTarget, pads: threading.Barrier, tolerance_m: float,
               ready_wait_s: float = PAD_POSITION_WAIT_S) -> FlightOutcome | None:
    """None when this vehicle and every other one stand on their pads; else why this one is not armed. A vehicle
    still without a position fix (it reports lat/lon 0, 0 while its EKF starts) is asked again until
    ready_wait_s (s)."""
    deadline = sess.clock() + max(ready_wait_s, PAD_POSITION_WAIT_S)
    pos = sess.fresh_position(PAD_POSITION_WAIT_S)
    while pos is not None and pos.lat == 0 and pos.lon == 0 and sess.clock() < deadline:
        sess.wait_for(lambda: False, 0.5)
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
        pads.wait(timeout=max(ready_wait_s, PAD_POSITION_WAIT_S) + 5.0)
    except threading.BrokenBarrierError:
        return FlightOutcome(False, False, False, reason="another vehicle is not on its pad: nobody armed")
    return None


def _wait_ready(sess: VehicleSession, ready: threading.Barrier, ready_wait_s: float) -> FlightOutcome | None:
    """Wait (up to ready_wait_s) until the vehicle's own pre-arm checks pass (a vehicle that does not report
    them is taken as ready), then until every vehicle is: the fleet arms together, so nobody sits armed on its pad
    long enough to disarm itself (ArduCopter DISARM_DELAY) while another one is still initialising."""
    t0 = sess.clock()
    # its verdict when it gives one (ArduPilot does, in SYS_STATUS); a vehicle silent about it for
    # PREARM_REPORT_WAIT_S is taken as ready (arming is then retried while it refuses)
    sess.wait_for(lambda: sess.prearm_ok is True or (sess.prearm_ok is None
                                                      and sess.clock() - t0 > PREARM_REPORT_WAIT_S), ready_wait_s)
    try:
        ready.wait(timeout=ready_wait_s + 5.0)
    except threading.BrokenBarrierError:
        return FlightOutcome(False, False, False, reason="another vehicle was not ready to arm: nobody armed")
    return None


def _settle(sess: VehicleSession, armed_at_vehicle_s: float | None) -> None:
    """Wait until the vehicle has been armed ARM_SETTLE_S on its own clock (bounded by our clock too)."""
    if armed_at_vehicle_s is None:
        return
    rate = sess.clock_rate or 1.0
    sess.wait_for(lambda: (sess.vehicle_time() or 0.0) >= armed_at_vehicle_s + ARM_SETTLE_S,
                  ARM_SETTLE_S / max(rate, 0.05) + 2.0)


def _arm(sess: VehicleSession, ready_wait_s: float) -> int | None:
    """Arm; while the vehicle refuses (pre-arm checks still failing after boot), ask again every ARM_RETRY_S
    until ready_wait_s (s). ArduPilot is put in GUIDED first: AUTO is not armable there. Returns the last
    MAV_RESULT (None: never acknowledged)."""
    deadline = sess.clock() + ready_wait_s
    result: int | None = None
    while True:
        if sess.firmware == Firmware.ARDUPILOT:
            sess.command(MAV_CMD_DO_SET_MODE, 1.0, 4.0, 0.0)  # GUIDED
        result = sess.command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        if result == MAV_RESULT_ACCEPTED or sess.clock() + ARM_RETRY_S > deadline:
            return result
        sess.wait_for(lambda: False, ARM_RETRY_S)


def _fly_one(sess: VehicleSession, vehicle_id: int, barrier: threading.Barrier, verdict: StartVerdict,
             last_seq: int, timeout_s: float, ready_wait_s: float, watch: _Watch, burst_at: list[float],
             limit_vehicle_s: float | None, start_tolerance_s: float = 0.0,
             pace: Callable[[], None] | None = None) -> FlightOutcome:
    arm = _arm(sess, ready_wait_s)
    armed = arm == MAV_RESULT_ACCEPTED
    if not armed:
        barrier.abort()
        # A lost ACK (None) may hide an armed vehicle, and a refusal may be stale: disarm either way, and
        # believe only a heartbeat received afterwards.
        state = "disarmed" if _disarm(sess) else "STILL ARMED (disarm not confirmed)"
        said = [x for x in sess.statustexts[-5:] if "arm" in x.lower()]
        return FlightOutcome(False, False, False, reason=(f"arming refused (COMMAND_ACK result {arm})"
                                                          if arm is not None else "arming not acknowledged")
                             + (f" ({said[-1]})" if said else "") + f": disarm sent, {state}")
    sess.track.clear()
    sess.recording = True
    _settle(sess, sess.vehicle_time())
    if not _still_armed(sess):
        # it disarmed itself while the others armed (ArduCopter DISARM_DELAY: 10 s armed on the ground)
        again = _arm(sess, ARM_RETRY_S * 3)
        if again != MAV_RESULT_ACCEPTED:
            barrier.abort()
            state = "disarmed" if _disarm(sess) else "STILL ARMED (disarm not confirmed)"
            return FlightOutcome(False, False, False, reason=f"disarmed itself before the start and re-arming was "
                                                             f"refused (result {again}): {state}")
    try:
        # longer than one vehicle's worst-case arming (its retries while still initialising, 4 x 1.5 s each)
        barrier.wait(timeout=max(8.0, timeout_s / 4, ready_wait_s + 8.0))
    except threading.BrokenBarrierError:
        state = "disarmed" if _disarm(sess) else "STILL ARMED (disarm not confirmed)"
        return FlightOutcome(True, False, False, reason=f"another vehicle failed to arm: {state}, not started")
    if burst_at:
        watch.start_vehicle_s = sess.vehicle_time(burst_at[0])  # refined below from the vehicle's own stamps
    # start_all() has sent MISSION_START to every vehicle at once. A lost one (or its lost ACK) is re-sent at
    # the link's timeout, but only while a start that late keeps the plan's separation (start_tolerance_s, on
    # the vehicle's clock: at a simulated 50x, 2 s of it is 40 ms of ours). Re-sending to a vehicle that did
    # start is harmless: ArduPilot resumes the running mission, and within the tolerance a PX4 told to start
    # from item 0 again is still taking off. Either all confirm within the window or all stop.
    def answered() -> bool:
        return (sess.command_acks.get(MAV_CMD_MISSION_START, MAV_RESULT_IN_PROGRESS) != MAV_RESULT_IN_PROGRESS
                or _mission_running(sess))

    burst = burst_at[0] if burst_at else sess.clock()
    resend_until, confirm_until = start_window(burst, start_tolerance_s, sess.clock_rate, sess.timer.rto_s)
    # the first re-send at the link's timeout, but early enough in the window for more to follow; then at the
    # fastest pace while the window lasts (30 % loss each way through a relay, ArduCopter at 5x: a 0.4 s window,
    # one re-send at the timeout's pace, and both lost: the fleet's start was aborted)
    window = max(0.0, resend_until - burst)
    next_try = burst + max(START_HEARTBEAT_PERIOD_S, min(sess.timer.rto_s, window / START_RESENDS_MIN))
    resends = 0
    while not answered():
        now = sess.clock()
        if now >= confirm_until:
            break
        if now >= next_try:
            resending = now <= resend_until
            if resending:
                resends += 1
                sess.channel.command_long(MAV_CMD_MISSION_START, confirmation=min(resends, 255))
            sess.request_heartbeat()  # a started vehicle shows the mission mode in it, if its ACK was lost
            next_try = now + (START_HEARTBEAT_PERIOD_S if resending
                              else max(sess.timer.rto_s, START_HEARTBEAT_PERIOD_S))
        sess.wait_for(answered, max(0.0, min(next_try, confirm_until) - now))
    watch.start_resends = resends
    confirmed = sess.command_acks.get(MAV_CMD_MISSION_START) == MAV_RESULT_ACCEPTED or _mission_running(sess)
    verdict.report(vehicle_id, confirmed)
    try:
        verdict.barrier.wait(timeout=confirm_until - sess.clock() + START_TOLERANCE_WAIT_S)
    except threading.BrokenBarrierError:
        verdict.broken = True
    late = verdict.late
    if late or verdict.broken or not confirmed:
        why = (f"fleet start aborted (vehicle(s) {', '.join(map(str, late or [vehicle_id]))} did not confirm "
               f"MISSION_START within {confirm_until - burst:.2g} s, {resends} re-send(s), ACK result "
               f"{sess.command_acks.get(MAV_CMD_MISSION_START)} here)")
        return _stop(sess, confirmed, timeout_s, why)
    sess.was_armed = True
    sess.wait_for(lambda: watch.after_position_s is not None, 1.0)
    bracket = watch.bracketed_start()
    if bracket is not None:
        watch.start_vehicle_s = bracket
    elif watch.start_vehicle_s is None:
        watch.start_vehicle_s = sess.vehicle_time()

    def landed() -> bool:
        if sess.landed_state is not None:
            return sess.landed_state == MAV_LANDED_STATE_ON_GROUND
        return sess.position is not None and sess.position.relative_alt / 1000.0 < LANDED_ALT_M

    def last_started() -> bool:
        return watch.max_current_seq >= last_seq or (bool(sess.reached) and max(sess.reached) >= last_seq)

    def done() -> bool:
        return last_started() and not sess.armed and landed()

    def ask_now() -> bool:  # on the ground at the end, still armed: time to ask for a heartbeat again
        return last_started() and landed() and sess.armed and sess.clock() - asked >= DISARM_ASK_S

    wall_deadline = sess.clock() + timeout_s
    why = ""
    asked = -1e9
    while not done():
        now = sess.clock()
        if now >= wall_deadline:
            why = f"flight not finished within {timeout_s:.0f} s"
            break
        elapsed = (sess.vehicle_time() or 0.0) - (watch.start_vehicle_s or 0.0)
        if limit_vehicle_s is not None and elapsed > limit_vehicle_s:
            why = (f"flight not finished after {elapsed:.0f} s of the vehicle's time (the plan's modelled flight "
                   f"allows {limit_vehicle_s:.0f} s)")
            break
        if sess.vehicle_clock is not None and now - sess.vehicle_clock[0] > CONTACT_LOST_S:
            why = f"contact lost: nothing from the vehicle for {now - sess.vehicle_clock[0]:.0f} s"
            break
        if ask_now():
            asked = now  # on the ground at the end: ask for heartbeats to see the disarm when it happens
            sess.request_heartbeat()
        if pace is not None:
            pace()
        if watch.off_track:  # a flyaway: land it where it is; the others fly on (the flight is reported failed)
            return _stop(sess, True, max(1.0, wall_deadline - now), f"{watch.off_track}; LAND sent")
        if not sess.armed and sess.heartbeat is not None and not last_started() and landed() and elapsed > 5.0:
            reached = sorted(set(sess.reached))
            why = (f"disarmed before its last item (mission item {watch.max_current_seq} of {last_seq}, reached "
                   f"up to seq {max(reached) if reached else 'none'})")
            break
        # wakes at the landing too (not only at the end of the half second): the disarm is seen when it happens,
        # which at 100x simulated speed is the difference between a flight time of 1.0 and 1.25 x the model
        rate = sess.clock_rate or 1.0
        period = PACE_PERIOD_S / max(1.0, rate) if pace is not None and rate <= PACE_MAX_CLOCK_RATE else 0.5
        sess.wait_for(lambda: done() or ask_now() or bool(watch.off_track), min(period, max(0.01, wall_deadline - now)))
    reached = tuple(sorted(set(sess.reached)))
    if not why:
        watch.disarm_vehicle_s = sess.vehicle_time()
        return FlightOutcome(True, True, True, reached)
    return FlightOutcome(True, True, False, reached, reason=why)


def _still_armed(sess: VehicleSession, timeout_s: float = 1.0) -> bool:
    """A heartbeat received now says armed (asked for: the vehicle's own come only once a second)."""
    before = sess.heartbeat
    deadline = sess.clock() + timeout_s
    while sess.heartbeat is before and sess.clock() < deadline:
        sess.request_heartbeat()
        sess.wait_for(lambda: sess.heartbeat is not before, 0.2)
    return sess.armed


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
