"""The fleet's state while it uploads and flies, from what the ground station hears (for the console's stream).

A `FleetWatch` reads the upload's own vehicle sessions (`NativeBackend.sessions`: the latest HEARTBEAT,
GLOBAL_POSITION_INT, MISSION_CURRENT, EXTENDED_SYS_STATE and STATUSTEXT of each vehicle) on a sampler thread, so
the flight code is not changed and a real fleet is watched the same way as the stub. Each sample says per vehicle
where it is (lat/lon and the plan's local frame), its mission progress, its lateness against the modelled
schedule and its distance from the modelled track (both on the vehicle's own clock, from its MISSION_START
acknowledgement), whether it is inside the fence the plan defines, and for the fleet the closest pair now and the
closest seen. Alarms name a refusal, a late or off-track vehicle, a fence breach, lost contact and a separation
near (within NEAR_SEPARATION_M) or below the limit. The final verdict is the flight code's own FleetResult.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_planner.flight.schedule import local_point, place_on_schedule, schedules
from gcs_planner.link.driver import MAV_CMD_MISSION_START, MAV_LANDED_STATE_ON_GROUND, MAV_RESULT_ACCEPTED
from gcs_planner.mission.encode import VehicleMissions, mission_for_firmware
from gcs_planner.planning.trajectories import Plan
from gcs_planner.service.results import FleetResult, VehicleTarget

SAMPLE_PERIOD_S = 0.1  # (s, ours) between samples of the sessions
NEAR_SEPARATION_M = 1.0  # (m) above separation_m: "near the limit" (the fit keeps this margin for tracking)
LATE_ALARM_S = 2.0  # (s, vehicle clock) |lateness - the fleet's common lateness| that raises an alarm
LATE_ALARM_ABS_S = 5.0  # (s) |lateness| that raises one whatever the others do
CONTACT_ALARM_S = 3.0  # (s, ours) without a message from a vehicle that has started
FENCE_CEILING_MARGIN_M = 1.0  # the vehicles' ceiling: FENCE_ALT_MAX = altitude_max_m + 1 m (service/upload)
TRAIL_STEP_M = 0.5  # a vehicle's trail keeps a point every this far
MAX_TRAIL = 5000


def fence_problem(plan: Plan, point: np.ndarray) -> str:
    """Why a local point is outside the fence the plan is flown with ("" when inside): the operating area, the
    ceiling (altitude_max_m + 1 m, the FENCE_ALT_MAX set at upload) and the no-fly zones."""
    (x0, y0), (x1, y1) = plan.area_m
    x, y, z = float(point[0]), float(point[1]), float(point[2])
    if not (x0 <= x <= x1 and y0 <= y <= y1):
        return f"outside the operating area at ({x:.1f}, {y:.1f}) m"
    ceiling = plan.limits.altitude_max_m + FENCE_CEILING_MARGIN_M
    if z > ceiling:
        return f"above the fence ceiling: {z:.1f} m > {ceiling:g} m"
    for k, zone in enumerate(plan.no_fly_zones):
        if _inside(zone, x, y):
            return f"inside no-fly zone {k} at ({x:.1f}, {y:.1f}) m"
    return ""


def _inside(poly: Sequence[tuple[float, float]], x: float, y: float) -> bool:
    """Point in polygon (even-odd rule)."""
    inside = False
    n = len(poly)
    for i in range(n):
        (xa, ya), (xb, yb) = poly[i], poly[(i + 1) % n]
        if (ya > y) != (yb > y) and x < xa + (y - ya) * (xb - xa) / (yb - ya):
            inside = not inside
    return inside


@dataclass
class _Vehicle:
    """What the watch keeps per vehicle between samples (written by the sampler and the vehicle's thread)."""

    target: VehicleTarget
    upload: str = ""  # "" before its upload starts, "started", then ACCEPTED or the refusal's name
    start_vehicle_s: float | None = None  # its mission start on its own clock (see _attach)
    ack_vehicle_s: float | None = None
    bracketed: bool = False
    last_seq: int | None = None
    attached: bool = False
    trail: list[list[float]] | None = None
    final: dict[str, Any] | None = None


class FleetWatch:
    """Samples the sessions of an upload/flight into JSON-ready states; thread-safe.

    `on_upload` is upload_fleet's progress callback; `run_sampler(backend, stop)` runs on its own thread until
    `stop` is set; `snapshot()` is the latest state, `version` counts samples (the stream sends on a change)."""

    def __init__(self, plan: Plan, targets: Sequence[VehicleTarget], missions: Mapping[int, VehicleMissions],
                 firmware: str) -> None:
        self.plan = plan
        self.firmware = firmware
        self._missions = missions
        self._schedules = schedules(plan)
        self._vehicles = {t.vehicle_id: _Vehicle(t, trail=[]) for t in targets}
        self._lock = threading.Lock()
        self.version = 0
        self.phase = "starting"
        self._min_seen: tuple[float, tuple[int, int]] | None = None
        self._finished: FleetResult | None = None
        self._state: dict[str, Any] = self._fleet_state([], None, None)
        self.sample(None)  # every vehicle listed from the start, each "connecting"

    # -- inputs -----------------------------------------------------------------------------------------------
    def set_phase(self, phase: str) -> None:
        with self._lock:
            self.phase = phase
            self._state = {**self._state, "phase": phase}
            self.version += 1

    def on_upload(self, vehicle_id: int, result: str) -> None:
        v = self._vehicles.get(vehicle_id)
        if v is not None:
            v.upload = result

    def finish(self, result: FleetResult) -> None:
        """The flight code's verdict per vehicle (accepted, completed, why not) replaces the live phases."""
        for vr in result.vehicles:
            v = self._vehicles.get(vr.vehicle_id)
            if v is None:
                continue
            fl = vr.flight
            v.upload = vr.result
            v.final = {"accepted": vr.accepted, "result": vr.result, "reason": vr.reason,
                       "armed": None if fl is None else fl.armed, "started": None if fl is None else fl.started,
                       "completed": vr.completed, "flight_reason": "" if fl is None else fl.reason}
        self._finished = result

    # -- sampling ---------------------------------------------------------------------------------------------
    def run_sampler(self, backend: Any, stop: threading.Event, period_s: float = SAMPLE_PERIOD_S) -> None:
        while not stop.wait(period_s):
            self.sample(backend)

    def sample(self, backend: Any) -> None:
        """One sample of every vehicle's session (a vehicle without a session yet shows its upload phase)."""
        sessions: Mapping[int, Any] = dict(getattr(backend, "sessions", {}))
        now = time.monotonic()
        states: list[dict[str, Any]] = []
        points: dict[int, np.ndarray] = {}
        for vid, v in self._vehicles.items():
            sess = sessions.get(vid)
            if sess is not None and not v.attached:
                self._attach(v, sess)
            st = self._vehicle_state(v, sess, now)
            if st.get("local_m") is not None:
                points[vid] = np.asarray(st["local_m"], float)
            states.append(st)
        pair = _closest(points)
        started = any(v.start_vehicle_s is not None for v in self._vehicles.values())
        if pair is not None and started and (self._min_seen is None or pair[0] < self._min_seen[0]):
            self._min_seen = pair
        common = _median([s["lateness_s"] for s in states if s.get("lateness_s") is not None])
        for s in states:
            late = s.get("lateness_s")
            if late is not None and s["phase"] == "flying" and (
                    abs(late) > LATE_ALARM_ABS_S or (common is not None and abs(late - common) > LATE_ALARM_S)):
                s["alarms"].append(f"late {late:+.1f} s against the schedule (fleet {common:+.1f} s)"
                                   if common is not None else f"late {late:+.1f} s against the schedule")
        state = self._fleet_state(states, pair, common)
        with self._lock:
            self._state = state
            self.version += 1

    def _attach(self, v: _Vehicle, sess: Any) -> None:
        """Learn the vehicle's mission start on its own clock, as the flight code does: between the stamp of its
        last message before its MISSION_START acknowledgement and its first position after it (10 Hz of its
        clock), whatever the link's latency or the simulator's pace."""

        def on_msg(s: Any, msg: Any) -> None:
            kind = msg.get_type()
            if (v.ack_vehicle_s is None and kind == "COMMAND_ACK" and int(msg.command) == MAV_CMD_MISSION_START
                    and int(msg.result) == MAV_RESULT_ACCEPTED and s.vehicle_clock is not None):
                v.ack_vehicle_s = float(s.vehicle_clock[1])
                v.start_vehicle_s = v.ack_vehicle_s
            elif kind == "GLOBAL_POSITION_INT" and v.ack_vehicle_s is not None and not v.bracketed:
                after = int(msg.time_boot_ms) / 1000.0
                v.start_vehicle_s = 0.5 * (v.ack_vehicle_s + min(after, v.ack_vehicle_s + 1.0))
                v.bracketed = True

        sess.observers.append(on_msg)
        v.attached = True

    def _vehicle_state(self, v: _Vehicle, sess: Any, now: float) -> dict[str, Any]:
        t = v.target
        st: dict[str, Any] = {"id": t.vehicle_id, "sysid": t.sysid, "upload": v.upload or "waiting",
                              "phase": "connecting", "armed": False, "alarms": []}
        if v.upload and v.upload not in ("started", "ACCEPTED"):
            st["alarms"].append(f"refused: {v.upload}")
        if sess is None:
            st["phase"] = _upload_phase(v.upload)
            return self._with_final(v, st)
        hb, pos = sess.heartbeat, sess.position
        st["armed"] = bool(hb is not None and sess.armed)
        st["firmware"] = sess.firmware if hb is not None else None
        mc = sess.mission_current
        if v.last_seq is None and hb is not None and t.vehicle_id in self._missions:
            v.last_seq = len(mission_for_firmware(self._missions[t.vehicle_id], sess.firmware, t.home)) - 1
        st["mission"] = {"seq": None if mc is None else int(mc.seq), "last": v.last_seq,
                         "reached": len(set(sess.reached))}
        st["landed"] = (None if sess.landed_state is None else sess.landed_state == MAV_LANDED_STATE_ON_GROUND)
        st["statustext"] = list(sess.statustexts[-3:])
        elapsed = None  # at the latest position's own stamp, so that position and time agree
        if v.start_vehicle_s is not None and pos is not None:
            elapsed = int(pos.time_boot_ms) / 1000.0 - v.start_vehicle_s
        st["elapsed_s"] = None if elapsed is None else round(elapsed, 2)
        sched = self._schedules.get(t.vehicle_id)
        st["planned_s"] = None if sched is None else round(sched.planned_s, 2)
        if pos is not None and not (pos.lat == 0 and pos.lon == 0):
            lat, lon, rel = pos.lat / 1e7, pos.lon / 1e7, pos.relative_alt / 1000.0
            point = local_point(self.plan.origin, lat, lon, rel, t.home[2])
            st.update(lat=round(lat, 7), lon=round(lon, 7), alt_m=round(rel, 2),
                      local_m=[round(float(c), 2) for c in point])
            self._trail(v, point)
            fence = fence_problem(self.plan, point)
            st["fence"] = fence or "inside"
            if fence:
                st["alarms"].append(f"fence: {fence}")
            if elapsed is not None and sched is not None and elapsed >= 0:
                late, off = place_on_schedule(sched, elapsed, point)
                st["lateness_s"] = None if late is None else round(late, 2)
                st["deviation_m"] = None if off is None else round(off, 2)
                if off is not None and off > self.plan.limits.deviation_m and st["armed"]:
                    st["alarms"].append(f"off track {off:.1f} m (limit {self.plan.limits.deviation_m:g} m)")
        st["phase"] = self._flight_phase(v, sess, st)
        if v.start_vehicle_s is not None and st["phase"] == "flying" and sess.vehicle_clock is not None:
            silent = now - sess.vehicle_clock[0]
            if silent > CONTACT_ALARM_S:
                st["alarms"].append(f"no message for {silent:.0f} s")
        st["fence_texts"] = [x for x in sess.statustexts[-10:] if "fence" in x.lower()]
        for text in st["fence_texts"][-1:]:
            st["alarms"].append(f"vehicle says: {text}")
        return self._with_final(v, st)

    @staticmethod
    def _flight_phase(v: _Vehicle, sess: Any, st: dict[str, Any]) -> str:
        if v.upload != "ACCEPTED":
            return _upload_phase(v.upload)
        if v.start_vehicle_s is None:
            return "armed" if st["armed"] else "accepted"
        seq = (st.get("mission") or {}).get("seq")
        at_end = v.last_seq is not None and seq is not None and seq >= v.last_seq
        if not st["armed"] and (st.get("landed") is not False):
            return "landed" if at_end else "stopped"
        return "landing" if at_end else "flying"

    @staticmethod
    def _with_final(v: _Vehicle, st: dict[str, Any]) -> dict[str, Any]:
        if v.final is not None:
            st["final"] = v.final
            if v.final["completed"]:
                st["phase"] = "completed"
            elif not v.final["accepted"]:
                st["phase"] = "refused"
            else:
                st["phase"] = "failed"
                why = v.final["flight_reason"] or v.final["reason"]
                if why:
                    st["alarms"].append(f"failed: {why}")
        return st

    def _trail(self, v: _Vehicle, point: np.ndarray) -> None:
        trail = v.trail if v.trail is not None else []
        if not trail or math.dist(trail[-1], point) >= TRAIL_STEP_M:
            trail.append([round(float(c), 2) for c in point])
            if len(trail) > MAX_TRAIL:
                del trail[: len(trail) - MAX_TRAIL]
        v.trail = trail

    def _fleet_state(self, states: list[dict[str, Any]], pair: tuple[float, tuple[int, int]] | None,
                     common: float | None) -> dict[str, Any]:
        required = self.plan.limits.separation_m
        alarms = [f"vehicle {s['id']}: {a}" for s in states for a in s["alarms"]]
        sep: dict[str, Any] = {"required_m": required, "now_m": None, "now_pair": None, "seen_m": None,
                               "seen_pair": None, "state": "ok"}
        if pair is not None:
            sep.update(now_m=round(pair[0], 2), now_pair=list(pair[1]))
        if self._min_seen is not None:
            sep.update(seen_m=round(self._min_seen[0], 2), seen_pair=list(self._min_seen[1]))
        flying = any(s["phase"] in ("flying", "landing") for s in states)
        if pair is not None and flying:
            if pair[0] < required:
                sep["state"] = "below"
                alarms.append(f"separation {pair[0]:.1f} m between vehicles {pair[1][0]} and {pair[1][1]}: BELOW "
                              f"the limit {required:g} m")
            elif pair[0] < required + NEAR_SEPARATION_M:
                sep["state"] = "near"
                alarms.append(f"separation {pair[0]:.1f} m between vehicles {pair[1][0]} and {pair[1][1]}: near "
                              f"the limit {required:g} m")
        return {"phase": self.phase, "t_s": round(time.time(), 3), "vehicles": states,
                "separation": sep, "common_lateness_s": None if common is None else round(common, 2),
                "alarms": alarms}

    # -- outputs ----------------------------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return self._state

    def trails(self) -> dict[str, list[list[float]]]:
        return {str(vid): list(v.trail or []) for vid, v in self._vehicles.items()}


def _upload_phase(upload: str) -> str:
    if not upload:
        return "connecting"
    if upload == "started":
        return "uploading"
    return "accepted" if upload == "ACCEPTED" else "refused"


def _closest(points: Mapping[int, np.ndarray]) -> tuple[float, tuple[int, int]] | None:
    ids = sorted(points)
    best: tuple[float, tuple[int, int]] | None = None
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            d = float(np.linalg.norm(points[a] - points[b]))
            if best is None or d < best[0]:
                best = (d, (a, b))
    return best


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None
