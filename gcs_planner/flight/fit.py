"""Turn a verified plan into missions a firmware flies on the plan's clock, and verify the motion it will fly.

Why: a time-coordinated plan is only safe if the vehicles keep its times, and they do not keep a planner's times:
ArduCopter flew paper-5's 1.5 m legs in ~2 s each whatever DO_CHANGE_SPEED said (581 s of legs for 221 s
planned) and the drones drifted apart by 75-91 s. So the plan's schedule is made from what the vehicle will do:

1. each trajectory is thinned to long legs (`path.thin_path`, `MERGE_TOL_M`), the camera's start and stop kept;
2. the mission flies them at one cruise speed (the plan's speed limit) and its motion is modelled
   (`wpnav.ModelledFlight`: take-off, jerk-limited legs, blended corners, landing, from `MotionParams`);
3. every drone holds at its sync waypoint above its pad until one common departure (whole seconds, as ArduPilot
   stores holds), so the fleet leaves together whatever each climb took;
4. the modelled flights are checked by the independent verifier (`verify_plan(flown=True)`: clearance, band,
   area, no-fly zones, range, separation in continuous time), and what fails is mended and modelled again:
   a turn that cuts too close becomes a stop, a leg that strays too far is split back towards the trajectory,
   and two drones that meet leave at different times (the later one holds longer at its sync waypoint).
   Separation is mended up to `FIRMWARE_MARGIN_M` beyond separation_m (the room the vehicles' own tracking and
   timing errors need), but the verdict is on separation_m itself.

The result, `FlightPlan`, says per drone what to command and when each waypoint will be reached; its `verified`
is the verifier's verdict on the modelled flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from gcs_planner.errors import PlanningError
from gcs_planner.flight.params import MOTION, MotionParams
from gcs_planner.flight.path import Shape, shape_of, takeoff_geometry, thin_path
from gcs_planner.flight.wpnav import MissionPath, ModelledFlight, flown_waypoints, leg_duration_s, sync_arrival_s
from gcs_planner.planning.timed import interval_distances
from gcs_planner.planning.trajectories import DroneFlight, DroneTrajectory, FlightPlan, Plan
from gcs_planner.planning.verify import DroneVerdicts, VerifyReport, Violation, verify_plan

MODEL = "arducopter-wpnav-scurve"
# the model (wpnav: S-curve legs, blended corners) with each firmware's parameters (flight.params.MOTION)
MODELS = {"ardupilot": MODEL, "px4": "px4-wpnav-scurve"}
MERGE_TOL_M = 0.25  # a dropped waypoint lies this close (3-D) to its leg
SYNC_MIN_HOLD_S = 1.0  # every drone holds at least this long at its sync waypoint
# ... a PX4 drone longer: its flight is paced (service.flight), and the whole fleet is released from the sync
# RELEASE_EARLY_S before the schedule's departure, while every vehicle is still holding there (one that arrived
# early would otherwise have left early on its own). PX4 times a hold from its acceptance radius, which it enters
# while it is still climbing there: with a 3 s hold released 2 s early, five of ten PX4 SITL vehicles had left on
# their own 1-3 s before the release came (paper-10, 2026-12-24). So the hold is 8 s and the release 5 s early:
# 3 s after the last modelled arrival (a vehicle whose take-off was up to 3 s late is released with the others),
# and still 2 s before the timer of a vehicle that entered its radius 3 s early. A release that is lost lets the
# vehicle leave 5 s after the others, within the fit's timing tolerance (TIMING_TOLERANCE_S).
FIRMWARE_SYNC_HOLD_S = {"px4": 8.0}
RELEASE_EARLY_S = 5.0
SEPARATION_MARGIN_M = 1.0  # mended separation target beyond separation_m (tracking and timing errors) ...
# ... per firmware: ArduCopter SITL keeps the model's schedule within ~1.3 s, PX4 SITL only within ~4 s (rms 1.5 s,
# fitted on two paper-5 flights), which at the fleet's speeds is metres: PX4's missions are kept further apart
FIRMWARE_MARGIN_M = {"ardupilot": SEPARATION_MARGIN_M, "px4": 3.0}
# ... and their schedules are made robust to that error: separation must hold however much one vehicle runs up to
# this early or late against another (s; 0: not required). Measured on PX4 SITL: every waypoint pass within 4.0 s
# of the model (20 vehicle flights), so two vehicles may be 8 s apart; a fleet whose modelled separation was 9 m
# flew within 4.1 m, one vehicle 3.0 s late and the other 1.9 s early where they crossed.
TIMING_TOLERANCE_S = {"ardupilot": 0.0, "px4": 8.0}
# ... and the closest approach a flight is judged against should not hinge on exact timing either: however much one
# vehicle runs up to STEADY_TIMING_S (s) early or late against another, no pair is to come more than STEADY_LOSS_M
# (m) closer than the modelled closest approach. Mended last, by waits alone, in at most STEADY_ROUNDS rounds
# after MAX_ROUNDS; a wait that costs any other check is undone and the fit stops there.
STEADY_TIMING_S = {"ardupilot": 0.0, "px4": 3.0}
STEADY_LOSS_M = 0.8
STEADY_ROUNDS = 16
TIMING_TRACK_M = 1.0  # ... with this much room beyond separation_m for the vehicles' tracks (PX4: within ~1.7 m)
TIMING_STEP_S = 0.2
STOP_HOLD_S = 1.0  # a turn made a stop: the shortest hold ArduPilot stores
MAX_ROUNDS = 80
MAX_EXTRA_WAIT_S = 180.0  # per drone, added to its sync hold to keep it apart from the others
TRACK_STEP_S = 0.1
TRACK_TOL_M = 0.02
_TURN_WINDOW_S = 3.0  # a violation this close in time to a blended waypoint is the turn's


@dataclass
class _Drone:
    traj: DroneTrajectory
    shape: Shape
    points: np.ndarray  # sync waypoint, then the trajectory's waypoints from the climb's top to the descent
    keep: set[int]  # indices into points always kept (camera start/stop, mended legs)
    capture: tuple[int, int] | None  # indices into points
    stops: set[int] = field(default_factory=set)  # indices into points flown as stops
    extra_wait_s: float = 0.0
    takeoff_alt_m: float = 0.0
    index: list[int] = field(default_factory=list)  # points kept, in order (commanded waypoints)
    _thinned: dict[frozenset[int], list[int]] = field(default_factory=dict)

    def thinned(self, tol_m: float) -> list[int]:
        forced = frozenset(self.keep | self.stops)
        if forced not in self._thinned:
            self._thinned[forced] = thin_path(self.points, tol_m, sorted(forced))
        return self._thinned[forced]


def _prepare(plan: Plan, d: DroneTrajectory) -> _Drone:
    sh = shape_of(d)
    to_z, sync_z = takeoff_geometry(plan, sh.top_z)
    body = [sh.wps[t] for t in range(sh.start_index + 1, sh.descent_start + 1)]
    points = np.array([(sh.pad[0], sh.pad[1], sync_z), *body], dtype=float)
    swept = [t for t in range(sh.start_index + 1, sh.descent_start + 1) if d.presets_m[t] is not None]
    capture = None
    keep: set[int] = set()
    if swept:
        capture = (swept[0] - sh.start_index, swept[-1] - sh.start_index)  # body index t -> points index t - start
        keep |= set(capture)
    return _Drone(d, sh, points, keep, capture, takeoff_alt_m=to_z)


def _path(dr: _Drone, cruise_mps: float, sync_hold_s: float, tol_m: float, params: MotionParams) -> MissionPath:
    dr.index = dr.thinned(tol_m)
    holds = [_stop_hold_s(dr.points[a], dr.points[b], cruise_mps, params) if b in dr.stops else 0.0
             for a, b in zip([dr.index[0], *dr.index], dr.index, strict=False)]
    holds[0] = sync_hold_s
    holds[-1] = 0.0
    return MissionPath(dr.shape.pad, dr.takeoff_alt_m, tuple(tuple(map(float, dr.points[i])) for i in dr.index),
                       tuple(holds), cruise_mps)


def _stop_hold_s(before: np.ndarray, at: np.ndarray, cruise_mps: float, params: MotionParams) -> float:
    """The hold that makes a stop at `at` (after the waypoint `before`): STOP_HOLD_S, or, when `at` is within the
    acceptance radius of `before` (PX4), whose hold timer runs from the moment `at` is the current waypoint and
    so would end before the vehicle got there (wpnav), enough whole seconds to fly that leg too and stop."""
    if math.dist(before, at) >= params.accept_radius_m:
        return STOP_HOLD_S
    return STOP_HOLD_S + math.ceil(leg_duration_s(before, at, cruise_mps, params) - 1e-6)


START_TOLERANCE_MAX_S = 2.0  # (s) no vehicle is started later than this after the others, whatever the plan allows
START_TOLERANCE_STEP_S = 0.1


def fit_flight(plan: Plan, params: MotionParams | None = None, *, firmware: str = "ardupilot",
               tol_m: float = MERGE_TOL_M, margin_m: float | None = None) -> FlightPlan:
    """The fleet's missions and their modelled, verified flight (see the module docstring), for `firmware`'s
    motion (`params`, default MOTION[firmware]). Raises EncodingError for a trajectory that cannot be flown as a
    mission; an unsafe modelled flight is returned with verified False and the verifier's findings in
    `violations`."""
    if firmware not in MODELS:
        raise PlanningError(f"no motion model for firmware {firmware!r} (known: {', '.join(MODELS)})")
    params = params if params is not None else MOTION[firmware]
    margin_m = margin_m if margin_m is not None else FIRMWARE_MARGIN_M[firmware]
    if plan.metrics is not None and plan.metrics.verified is not True:
        raise PlanningError("only a verified plan is fitted to a vehicle's motion (the trajectories failed the "
                            "verifier)")
    drones = [_prepare(plan, d) for d in plan.drones]
    cruise = float(plan.speed_mps)
    report: VerifyReport | None = None
    flights: list[ModelledFlight] = []
    # a mending round changes one or two drones: the others' modelled flights, tracks and single-drone verdicts
    # are the same as in the round before, so they are kept by their mission path (and trajectory) and reused
    modelled: dict[MissionPath, tuple[ModelledFlight, Track]] = {}
    verdicts: DroneVerdicts = {}

    def flight_of(path: MissionPath) -> tuple[ModelledFlight, Track]:
        if path not in modelled:
            fl = ModelledFlight(path, params)
            modelled[path] = (fl, fl.track(TRACK_STEP_S, TRACK_TOL_M))
        return modelled[path]

    def model() -> tuple[list[ModelledFlight], list[Track], VerifyReport]:
        # arrival at each sync waypoint (the hold does not change it), then one common departure
        arrivals = [sync_arrival_s(_path(dr, cruise, 0.0, tol_m, params), params) for dr in drones]
        depart = max(arrivals) + FIRMWARE_SYNC_HOLD_S.get(firmware, SYNC_MIN_HOLD_S)
        pairs = [flight_of(_path(dr, cruise, float(math.ceil(depart + dr.extra_wait_s - a - 1e-6)), tol_m, params))
                 for dr, a in zip(drones, arrivals, strict=True)]
        tracks = [tr for _, tr in pairs]
        return [fl for fl, _ in pairs], tracks, verify_plan(_flown_plan(plan, tracks), flown=True, memo=verdicts)

    tolerance_s = TIMING_TOLERANCE_S.get(firmware, 0.0)
    steady_s = STEADY_TIMING_S.get(firmware, 0.0)
    steady_left = STEADY_ROUNDS if steady_s > 0 else 0
    kept: list[float] | None = None  # steady phase: the waits of the last state that passed everything else
    kept_tolerant = False  # ... and whether it kept separation_m under tolerance_s of timing error

    def steady_need(tracks: list[Track], report: VerifyReport) -> tuple[int, int, float] | None:
        return _timing_shortfall(plan, tracks, steady_s,
                                 report.min_separation_m - STEADY_LOSS_M - plan.limits.separation_m)

    for round_ in range(MAX_ROUNDS + steady_left):
        flights, tracks, report = model()
        need = _separation_shortfall(plan, tracks, margin_m)
        passed = need is None and report.ok
        if kept is not None:
            if not passed or (kept_tolerant and _timing_shortfall(plan, tracks, tolerance_s) is not None):
                for dr, wait in zip(drones, kept, strict=True):  # the last wait cost another check: undone
                    dr.extra_wait_s = wait
                flights, tracks, report = model()
                break
            need = steady_need(tracks, report) if steady_left > 0 else None
        elif passed:
            need = _timing_shortfall(plan, tracks, tolerance_s, TIMING_TRACK_M) if round_ < MAX_ROUNDS - 1 else None
            if need is None and steady_left > 0:
                need = steady_need(tracks, report)
                if need is not None:  # the steady phase begins
                    kept_tolerant = _timing_shortfall(plan, tracks, tolerance_s) is None
                    kept = []
        if passed and need is None:
            break
        if kept is not None:
            kept = [dr.extra_wait_s for dr in drones]
            steady_left -= 1
        if not _mend(drones, flights, tracks, report, need) or (kept is None and round_ >= MAX_ROUNDS - 1):
            break
    assert report is not None
    out = []
    for dr, fl in zip(drones, flights, strict=True):
        times, pts = flight_of(fl.path)[1]  # the track verified is the one stored
        # only the waypoints a leg is flown to are commanded (with PX4's acceptance radius the model reaches a
        # waypoint that close to the one before at once; PX4 switches past it into a corner the model does not
        # fly): the same modelled flight, rebuilt from what is stored
        flown = flown_waypoints(fl.path, params.accept_radius_m)
        cap = None
        if dr.capture is not None:
            first, last = dr.index.index(dr.capture[0]), dr.index.index(dr.capture[1])
            # the camera on at the flown waypoint at or before the sweep's first, off at or after its last
            cap = (max(k for k, w in enumerate(flown) if w <= first), min(k for k, w in enumerate(flown) if w >= last))
        out.append(DroneFlight(
            id=dr.traj.id, takeoff_alt_m=dr.takeoff_alt_m, waypoints_m=tuple(fl.path.waypoints_m[k] for k in flown),
            holds_s=tuple(fl.path.holds_s[k] for k in flown), cruise_mps=cruise, capture=cap,
            reach_s=tuple(float(fl.reach_s[k]) for k in flown),
            land_start_s=float(fl.land_start_s), touchdown_s=float(fl.touchdown_s), disarm_s=float(fl.disarm_s),
            track_times_s=tuple(float(t) for t in times), track_m=tuple(tuple(map(float, p)) for p in pts)))
    tolerance = start_tolerance_s([flight_of(fl.path)[1] for fl in flights], plan.limits.separation_m,
                                  max_s=max(START_TOLERANCE_MAX_S, TIMING_TOLERANCE_S.get(firmware, 0.0)))
    return FlightPlan(firmware=firmware, model=MODELS[firmware], motion=params.to_json(), drones=tuple(out),
                      verified=report.ok, min_separation_m=report.min_separation_m,
                      min_clearance_m=report.min_clearance_m,
                      violations=tuple(f"drone {v.drone_id} {v.kind}: {v.detail}" for v in report.violations[:10]),
                      start_tolerance_s=tolerance)


def start_tolerance_s(tracks: list[Track], separation_m: float, *, max_s: float = START_TOLERANCE_MAX_S,
                      step_s: float = START_TOLERANCE_STEP_S) -> float:
    """The largest delay d (a multiple of step_s, at most max_s) such that every pair of modelled flights keeps
    separation_m however their starts differ within [-d, d]: how late a vehicle may start (a lost MISSION_START
    re-sent) without the fleet's separation depending on luck. Before its start a vehicle stands on its pad,
    after its flight on its landing point. 0 when even a step's offset is unsafe."""
    if len(tracks) < 2:
        return max_s
    end = max(float(t[-1]) for t, _ in tracks) + max_s
    grid = np.arange(0.0, end + step_s, step_s)
    pos = _on_grid(tracks, grid)
    shifts = int(round(max_s / step_s))
    ok_up_to = shifts
    sep2 = separation_m * separation_m
    steps = np.arange(len(grid))
    for i in range(len(pos)):
        for j in range(i + 1, len(pos)):
            a, b = pos[i], pos[j]
            # row k - 1: one of the two starts k steps late (at grid time t it is where it would be at t - k steps)
            late = np.maximum(steps[None, :] - np.arange(1, ok_up_to + 1)[:, None], 0)
            d_b = a[None, :, :] - b[late]
            d_a = a[late] - b[None, :, :]
            close = ((np.einsum("kti,kti->kt", d_b, d_b).min(axis=1) < sep2)
                     | (np.einsum("kti,kti->kt", d_a, d_a).min(axis=1) < sep2))
            if close.any():
                ok_up_to = int(np.argmax(close))  # the first k that fails, minus one
            if ok_up_to == 0:
                return 0.0
    return round(ok_up_to * step_s, 6)


Track = tuple[np.ndarray, np.ndarray]


def _on_grid(tracks: list[Track], grid: np.ndarray) -> list[np.ndarray]:
    """Each track's positions at the grid's times (before its first sample where it starts, after its last where
    it ends)."""
    return [np.stack([np.interp(grid, t, p[:, k]) for k in range(3)], axis=1) for t, p in tracks]


def _flown_plan(plan: Plan, tracks: list[Track]) -> Plan:
    """The plan with each drone's trajectory replaced by its modelled flight (no presets: nothing to deviate)."""
    drones = []
    for d, (t, p) in zip(plan.drones, tracks, strict=True):
        drones.append(DroneTrajectory(d.id, d.pad_m, tuple(map(tuple, p)), tuple(t), (None,) * len(t)))
    return replace(plan, drones=tuple(drones), metrics=None, flight=None)


def _separation_shortfall(plan: Plan, tracks: list[Track], margin_m: float) -> tuple[int, int, float] | None:
    """(i, j, time) of the closest pair whose modelled distance is below separation_m + margin_m, else None."""
    target = plan.limits.separation_m + margin_m
    worst: tuple[float, int, int, float] | None = None
    for i in range(len(tracks)):
        for j in range(i + 1, len(tracks)):
            (ta, pa), (tb, pb) = tracks[i], tracks[j]
            t, dist = interval_distances(ta, pa, tb, pb)
            k = int(np.argmin(dist))
            if dist[k] < target and (worst is None or dist[k] < worst[0]):
                worst = (float(dist[k]), i, j, float(t[k]))
    return None if worst is None else (worst[1], worst[2], worst[3])


def _timing_shortfall(plan: Plan, tracks: list[Track], tolerance_s: float, extra_m: float = 0.0,
                      step_s: float = TIMING_STEP_S) -> tuple[int, int, float] | None:
    """(i, j, time) of the closest pair that would come within separation_m + extra_m if one of them ran up to
    tolerance_s (s) ahead of or behind the other at any moment (every offset in steps of step_s), else None.
    Before its start a vehicle stands on its pad, after its flight on its landing point."""
    if tolerance_s <= 0 or len(tracks) < 2:
        return None
    end = max(float(t[-1]) for t, _ in tracks) + tolerance_s
    grid = np.arange(-tolerance_s, end + step_s, step_s)
    pos = _on_grid(tracks, grid)
    shifts = int(round(tolerance_s / step_s))
    n = len(grid)
    worst: tuple[float, int, int, float] | None = None
    for i in range(len(pos)):
        for j in range(i + 1, len(pos)):
            a, b = pos[i], pos[j]
            for k in range(-shifts, shifts + 1):  # b k steps behind a (k < 0: ahead)
                d = a[max(0, -k):n - max(0, k)] - b[max(0, k):n - max(0, -k)]
                dist = np.sqrt(np.einsum("ij,ij->i", d, d))
                m = int(np.argmin(dist))
                if dist[m] < plan.limits.separation_m + extra_m and (worst is None or dist[m] < worst[0]):
                    worst = (float(dist[m]), i, j, float(grid[m + max(0, -k)]))
    return None if worst is None else (worst[1], worst[2], worst[3])


def _leg_at(fl: ModelledFlight, t_s: float) -> int:
    """Index of the commanded waypoint the vehicle is flying towards (or holding at) at time t_s."""
    for k, r in enumerate(fl.reach_s):
        if t_s <= fl.depart_s[k] + 1e-9 or t_s <= r:
            return k
    return len(fl.reach_s) - 1


def _mend(drones: list[_Drone], flights: list[ModelledFlight], tracks: list[Track], report: VerifyReport,
          need: tuple[int, int, float] | None) -> bool:
    """Change one thing per violation found; False when nothing can be changed any more."""
    changed = False
    by_id = {dr.traj.id: k for k, dr in enumerate(drones)}
    done: set[tuple[int, int]] = set()
    for v in report.violations:
        if v.kind == "separation":
            continue
        k = by_id.get(v.drone_id)
        if k is None:
            continue
        changed |= _mend_drone(drones[k], flights[k], tracks[k][0], v, done)
    if need is not None:
        i, j, _t = need
        late = max(i, j, key=lambda n: drones[n].traj.id)
        if drones[late].extra_wait_s + 1.0 <= MAX_EXTRA_WAIT_S:
            drones[late].extra_wait_s += 1.0
            changed = True
    return changed


def _mend_drone(dr: _Drone, fl: ModelledFlight, times: np.ndarray, v: Violation,
                done: set[tuple[int, int]]) -> bool:
    seg = min(max(v.segment, 0), len(times) - 1)
    t = float(times[seg])
    leg = _leg_at(fl, t)
    key = (dr.traj.id, leg)
    if key in done:
        return False
    done.add(key)
    # a blended turn near the violation: fly it as a stop (no corner is cut)
    for k in (leg - 1, leg):
        if 0 < k < len(fl.reach_s) - 1 and fl.path.holds_s[k] == 0 and abs(t - fl.reach_s[k]) <= _TURN_WINDOW_S:
            point = dr.index[k]
            if point not in dr.stops:
                dr.stops.add(point)
                return True
    # otherwise put the trajectory's own waypoints of that leg back
    if leg <= 0:
        return False
    a, b = dr.index[leg - 1], dr.index[leg]
    missing = set(range(a + 1, b)) - dr.keep
    if not missing:
        return False
    dr.keep |= missing
    return True


def motion_of(flight: FlightPlan) -> MotionParams:
    """The motion parameters a stored flight was fitted with (PlanningError for a model this code lacks)."""
    if flight.model not in MODELS.values():
        raise PlanningError(f"flight model {flight.model!r} is not known here (known: {', '.join(MODELS.values())}); "
                            "re-plan")
    try:
        return MotionParams(**flight.motion)
    except TypeError as exc:
        raise PlanningError(f"flight.motion does not fit model {flight.model}: {exc}; re-plan") from None


def modelled_flights(plan: Plan) -> list[ModelledFlight]:
    """The modelled flight of every drone, rebuilt from the stored missions (not from the stored tracks), in
    plan.drones order; PlanningError when the plan has no flight."""
    if plan.flight is None:
        raise PlanningError("the plan has no fitted flight (plan it with --firmware ardupilot or px4)")
    params = motion_of(plan.flight)
    out = []
    for d in plan.drones:
        f = plan.flight.of(d.id)
        if f is None:
            raise PlanningError(f"the plan's flight has no mission for drone {d.id}")
        path = MissionPath(d.pad_m, f.takeoff_alt_m, f.waypoints_m, f.holds_s, f.cruise_mps)
        out.append(ModelledFlight(path, params))
    return out


def check_flight(plan: Plan) -> VerifyReport:
    """The verifier's verdict on the plan's stored missions as the model flies them (the stored tracks and
    verdict are only claims: both are made again)."""
    flights = modelled_flights(plan)
    return verify_plan(_flown_plan(plan, [fl.track(TRACK_STEP_S, TRACK_TOL_M) for fl in flights]), flown=True)
