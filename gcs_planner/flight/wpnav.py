"""The motion of a multicopter flying a take-off / waypoints / land mission, as ArduCopter's navigator flies it.

What is modelled (each from a measured ArduCopter SITL behaviour, `../shared/ardupilot/README.md` and
`docs/bench/arducopter-calibration`):

* take-off: nothing moves for `takeoff_delay_s` after the start (spool-up), then a vertical climb at
  WPNAV_SPEED_UP / WPNAV_ACCEL_Z; it counts as done `takeoff_settle_s` after its profile ends;
* every leg is a rest-to-rest jerk-limited profile (`scurve.leg_profile`) towards the next waypoint, its speed and
  acceleration caps projected onto the leg's direction (horizontal caps for the horizontal part, climb / descent
  caps for the vertical part, whichever binds first);
* a waypoint without a hold is flown through: the next leg's profile starts while this one is still slowing down,
  as soon as the middle of the resulting turn lies within WPNAV_RADIUS of the waypoint, is slower than either leg's
  speed cap and needs no more than the corner / vertical acceleration; the vehicle's position is the sum of both
  legs' motions, and the waypoint counts as reached half-way through the overlap (the middle of the turn). If the
  turn never qualifies, the vehicle stops at the waypoint and the next leg starts from rest;
* a hold (NAV_WAYPOINT param1) stops the vehicle at the waypoint for that many whole seconds; so does the last
  waypoint before the landing;
* with `accept_radius_m` (PX4's NAV_ACC_RAD: it switches to the next waypoint on entering that radius) a waypoint
  without a hold that close to the one flown to before it is reached at once (`flown_waypoints`), and a held one
  that close is held from the moment it becomes the current one (PX4's hold timer runs from the acceptance
  radius): the vehicle leaves it when the hold is over, on its way to it or stopped there;
* PX4's take-off climbs at two speeds (`TwoSpeedClimb`: MPC_TKO_SPEED near the ground, faster above);
* the landing descends at WPNAV_SPEED_DN (or LAND_SPEED_HIGH) down to LAND_ALT_LOW, then at LAND_SPEED, plus
  `land_extra_s`; the vehicle disarms `disarm_delay_s` after touching down.

Calibration (MotionParams, fitted on ArduCopter SITL flights of paper-5): lift-off `takeoff_delay_s` after the
start (the fleet is armed >= 3 s before it, so every vehicle has spooled up alike), the climb done
`takeoff_settle_s` after its profile, each blended corner's next leg `blend_delay_s` later and each stop
`stop_extra_s` later than the profiles alone (the navigator slows its target while the vehicle lags it), every
horizontal leg's profile stretched by `time_scale`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gcs_planner.errors import EncodingError
from gcs_planner.flight.params import MotionParams
from gcs_planner.flight.scurve import LegProfile, leg_profile

BLEND_STEP_S = 0.01  # the navigator's corner test runs every loop (400 Hz); 10 ms resolves the start well enough
_EPS = 1e-9


@dataclass(frozen=True)
class MissionPath:
    """What a vehicle is told to fly: take off at the pad to takeoff_alt_m, then each waypoint (x, y, z, hold_s),
    the last one above the pad, then land there. All in local metres (z above the pad)."""

    pad_m: tuple[float, float]
    takeoff_alt_m: float
    waypoints_m: tuple[tuple[float, float, float], ...]
    holds_s: tuple[float, ...]
    cruise_mps: float

    def __post_init__(self) -> None:
        if len(self.waypoints_m) != len(self.holds_s) or not self.waypoints_m:
            raise EncodingError("a mission path needs at least one waypoint and one hold per waypoint")
        if not (math.isfinite(self.cruise_mps) and self.cruise_mps > 0):
            raise EncodingError(f"cruise speed must be > 0 m/s, got {self.cruise_mps!r}")
        if not (math.isfinite(self.takeoff_alt_m) and self.takeoff_alt_m > 0):
            raise EncodingError(f"take-off altitude must be > 0 m, got {self.takeoff_alt_m!r}")


def kinematic_limit(h_m: float, z_m: float, horizontal: float, up: float, down: float) -> float:
    """The largest magnitude along direction (h horizontal, z vertical) whose horizontal part stays within
    `horizontal` and whose vertical part within `up` (climbing) or `down` (descending)."""
    n = math.hypot(h_m, z_m)
    if n <= _EPS:
        return horizontal
    out = math.inf
    if h_m / n > 1e-9:
        out = min(out, horizontal * n / h_m)
    if z_m / n > 1e-9:
        out = min(out, up * n / z_m)
    if -z_m / n > 1e-9:
        out = min(out, down * n / -z_m)
    return out


@dataclass(frozen=True)
class _Leg:
    origin: np.ndarray
    unit: np.ndarray
    length_m: float
    profile: LegProfile
    scale: float  # time stretch of the profile
    speed_cap_mps: float
    start_s: float  # global time the profile starts

    @property
    def duration_s(self) -> float:
        return self.profile.duration_s * self.scale

    def state(self, tau_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(distance, speed, acceleration) at local times tau_s (s), with the time stretch applied."""
        s, v, a = self.profile.at(np.asarray(tau_s, dtype=float) / self.scale)
        return s, v / self.scale, a / (self.scale * self.scale)


def _make_leg(origin: np.ndarray, dest: np.ndarray, cruise_mps: float, p: MotionParams, start_s: float,
              scale: float) -> _Leg:
    delta = dest - origin
    length = float(np.linalg.norm(delta))
    unit = delta / length if length > _EPS else np.zeros(3)
    h, z = math.hypot(delta[0], delta[1]), float(delta[2])
    speed = kinematic_limit(h, z, min(cruise_mps * p.cruise_scale, p.max_speed_mps), p.speed_up_mps, p.speed_down_mps)
    accel = kinematic_limit(h, z, p.accel_mps2, p.accel_z_mps2, p.accel_z_mps2)
    prof = leg_profile(length, speed, accel, p.jerk_mps3, p.rise_s)
    if p.vertical_time_scale > 0 and length > _EPS:
        share = h / length
        scale = p.vertical_time_scale + (scale - p.vertical_time_scale) * share
    return _Leg(origin, unit, length, prof, scale, speed, start_s)


def leg_duration_s(origin: Sequence[float] | np.ndarray, dest: Sequence[float] | np.ndarray, cruise_mps: float,
                   p: MotionParams) -> float:
    """How long a rest-to-rest leg from origin to dest takes (s)."""
    return _make_leg(np.asarray(origin, dtype=float), np.asarray(dest, dtype=float), cruise_mps, p, 0.0,
                     p.time_scale).duration_s


def _blend_start(leg: _Leg, nxt: _Leg, earliest_tau_s: float, p: MotionParams) -> float | None:
    """Local time (s) in `leg` at which `nxt` starts (the first test instant at which the turn qualifies), or
    None when it never does and the vehicle stops at the waypoint."""
    d = leg.duration_s
    first = max(earliest_tau_s, leg.profile.decel_start_s * leg.scale, d - nxt.profile.accel_end_s * nxt.scale)
    if first > d - _EPS:
        return None
    tau = np.arange(first, d, BLEND_STEP_S)
    if tau.size == 0:
        return None
    rem = d - tau
    s1, v1, a1 = leg.state(tau + 0.5 * rem)
    s2, v2, a2 = nxt.state(0.5 * rem)
    pos = leg.unit[None, :] * (s1 - leg.length_m)[:, None] + nxt.unit[None, :] * s2[:, None]
    vel = leg.unit[None, :] * v1[:, None] + nxt.unit[None, :] * v2[:, None]
    acc = leg.unit[None, :] * a1[:, None] + nxt.unit[None, :] * a2[:, None]
    ok = ((np.linalg.norm(pos, axis=1) < p.radius_m)
          & (np.linalg.norm(vel, axis=1) < min(leg.speed_cap_mps, nxt.speed_cap_mps) / leg.scale - 1e-6)
          & (np.hypot(acc[:, 0], acc[:, 1]) < p.corner_accel_mps2) & (np.abs(acc[:, 2]) < p.accel_z_mps2))
    hit = np.flatnonzero(ok)
    return float(tau[hit[0]]) if hit.size else None


class TwoSpeedClimb:
    """A climb that runs at `slow_mps` up to `slow_m`, then speeds up to `fast_mps` and stops at `height_m`, with
    constant accelerations of `accel_mps2` (PX4: MPC_TKO_SPEED near the ground, then MPC_Z_V_AUTO_UP). Same
    interface as a LegProfile where the flight uses it (`duration_s`, `at`)."""

    def __init__(self, height_m: float, slow_mps: float, slow_m: float, fast_mps: float, accel_mps2: float) -> None:
        a = accel_mps2
        phases: list[tuple[float, float]] = []  # (duration s, acceleration)
        v1 = min(slow_mps, math.sqrt(a * height_m))  # a short climb never gets to its slow speed
        up_m = v1 * v1 / (2 * a)
        phases.append((v1 / a, a))
        slow_end_m = max(slow_m, up_m)  # where the speed-up to fast_mps may begin
        if height_m <= slow_end_m + up_m or fast_mps <= v1:  # done at the slow speed: cruise, then stop
            phases += [(max(0.0, height_m - 2 * up_m) / v1, 0.0), (v1 / a, -a)]
        else:
            rest = height_m - slow_end_m
            v2 = min(fast_mps, math.sqrt(a * rest + 0.5 * v1 * v1))
            speed_up_m = (v2 * v2 - v1 * v1) / (2 * a)
            phases += [((slow_end_m - up_m) / v1, 0.0), ((v2 - v1) / a, a),
                       (max(0.0, rest - speed_up_m - v2 * v2 / (2 * a)) / v2, 0.0), (v2 / a, -a)]
        rows = []  # (start s, distance, speed, acceleration) of each phase
        t = dist = v = 0.0
        for span, acc in phases:
            rows.append((t, dist, v, acc))
            dist += v * span + 0.5 * acc * span * span
            v += acc * span
            t += span
        self._rows = np.array(rows)
        self.length_m = height_m
        self.duration_s = t

    def at(self, t_s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, self.duration_s)
        k = np.clip(np.searchsorted(self._rows[:, 0], t, side="right") - 1, 0, len(self._rows) - 1)
        p = self._rows[k]
        dt = t - p[..., 0]
        s = np.minimum(p[..., 1] + p[..., 2] * dt + 0.5 * p[..., 3] * dt * dt, self.length_m)
        v = np.maximum(p[..., 2] + p[..., 3] * dt, 0.0)
        return s, v, np.where(t < self.duration_s, p[..., 3], 0.0)


def _climb(path: MissionPath, p: MotionParams) -> tuple[LegProfile | TwoSpeedClimb, float]:
    """The take-off climb's profile and when the take-off counts as done (s from the start)."""
    climb: LegProfile | TwoSpeedClimb
    if p.takeoff_speed_mps > 0 and p.takeoff_slow_alt_m > 0:
        climb = TwoSpeedClimb(path.takeoff_alt_m, p.takeoff_speed_mps, p.takeoff_slow_alt_m,
                              p.takeoff_fast_mps or p.speed_up_mps, p.takeoff_accel_mps2 or p.accel_z_mps2)
    else:
        climb = leg_profile(path.takeoff_alt_m, p.climb_mps, p.accel_z_mps2, p.jerk_z_mps3, p.rise_s)
    return climb, p.takeoff_delay_s + climb.duration_s + p.takeoff_settle_s


def sync_arrival_s(path: MissionPath, params: MotionParams) -> float:
    """When the vehicle arrives at its first waypoint, flown as a stop (s from the start): the cheap part of
    ModelledFlight that does not depend on the first waypoint's hold."""
    _, done = _climb(path, params)
    top = np.array([path.pad_m[0], path.pad_m[1], path.takeoff_alt_m])
    leg = _make_leg(top, np.asarray(path.waypoints_m[0], dtype=float), path.cruise_mps, params, done,
                    params.time_scale)
    return done + leg.duration_s + params.stop_extra_s


def flown_waypoints(path: MissionPath, accept_radius_m: float) -> list[int]:
    """Indices of the waypoints a leg is flown to: all of them, except (accept_radius_m > 0) one without a hold,
    neither the first nor the last, within accept_radius_m of the waypoint flown to before it: the vehicle is
    inside its acceptance radius already, so it is reached at once and the vehicle heads for the next one."""
    keep = [0]
    n = len(path.waypoints_m)
    for k in range(1, n):
        close = math.dist(path.waypoints_m[k], path.waypoints_m[keep[-1]]) < accept_radius_m
        if k == n - 1 or path.holds_s[k] > 0 or not close:
            keep.append(k)
    return keep


class ModelledFlight:
    """The modelled motion of one vehicle from the mission start (t = 0, armed on the pad) to disarming."""

    def __init__(self, path: MissionPath, params: MotionParams) -> None:
        self.path = path
        self.params = params
        p = params
        pad = np.array([path.pad_m[0], path.pad_m[1], 0.0])
        top = np.array([path.pad_m[0], path.pad_m[1], path.takeoff_alt_m])
        climb, self.takeoff_done_s = _climb(path, p)
        self._climb = _Leg(pad, np.array([0.0, 0.0, 1.0]), path.takeoff_alt_m, climb, 1.0, p.climb_mps,
                           p.takeoff_delay_s)
        legs: list[_Leg] = []
        reach: list[float] = []
        depart: list[float] = []
        origin = top
        start = self.takeoff_done_s
        earliest = 0.0  # local time in the current leg at which it became the current one
        flown = flown_waypoints(path, p.accept_radius_m)  # the waypoints a leg is flown to
        wps = [np.asarray(path.waypoints_m[k], dtype=float) for k in flown]
        holds = [float(path.holds_s[k]) for k in flown]
        leg = _make_leg(origin, wps[0], path.cruise_mps, p, start, p.time_scale)
        for i in range(len(wps)):
            legs.append(leg)
            last = i == len(wps) - 1
            hold = holds[i]
            nxt = None if last else _make_leg(wps[i], wps[i + 1], path.cruise_mps, p, 0.0, p.time_scale)
            tau = None if (last or hold > 0 or nxt is None) else _blend_start(leg, nxt, earliest, p)
            # a held waypoint within the acceptance radius of the one before is inside it as soon as it is the
            # current one: PX4's hold timer runs from then, and the vehicle leaves when it is over, stopped or not
            inside = p.accept_radius_m > 0 and i > 0 and hold > 0 and nxt is not None \
                and leg.length_m < p.accept_radius_m
            if inside and hold < leg.duration_s:
                tau = hold - p.blend_delay_s  # left on the way: a turn that begins when the hold is over
            if tau is None:  # stop at the waypoint (and hold there)
                arrive = leg.start_s + leg.duration_s + p.stop_extra_s
                leave = max(arrive, leg.start_s + hold) if inside else arrive + hold
                reach.append(arrive)
                depart.append(leave)
                if nxt is not None:
                    leg = _Leg(nxt.origin, nxt.unit, nxt.length_m, nxt.profile, nxt.scale, nxt.speed_cap_mps,
                               leave)
                earliest = 0.0
            else:
                nstart = leg.start_s + tau + p.blend_delay_s
                finished = 0.5 * (leg.start_s + leg.duration_s + nstart)  # the middle of the turn
                reach.append(finished)
                depart.append(finished)
                assert nxt is not None
                leg = _Leg(nxt.origin, nxt.unit, nxt.length_m, nxt.profile, nxt.scale, nxt.speed_cap_mps, nstart)
                earliest = finished - nstart
        self._legs = legs
        # a waypoint reached at once counts as reached when the one before it was left (or its turn finished)
        full_reach: list[float] = []
        full_depart: list[float] = []
        at = 0
        for k in range(len(path.waypoints_m)):
            if at < len(flown) and flown[at] == k:
                full_reach.append(reach[at])
                full_depart.append(depart[at])
                at += 1
            else:
                full_reach.append(full_depart[-1])
                full_depart.append(full_depart[-1])
        self.reach_s = tuple(full_reach)
        self.depart_s = tuple(full_depart)
        self.land_start_s = depart[-1]
        last_z = float(wps[-1][2])
        high = max(0.0, last_z - p.land_alt_low_m)
        low = last_z - high
        self._descent = (self.land_start_s, last_z, high / p.descent_mps, low / p.land_speed_mps)
        self.touchdown_s = self.land_start_s + high / p.descent_mps + low / p.land_speed_mps + p.land_extra_s
        self.disarm_s = self.touchdown_s + p.disarm_delay_s
        self._last = wps[-1]

    @property
    def duration_s(self) -> float:
        """Mission start to disarmed (s)."""
        return self.disarm_s

    def positions(self, t_s: np.ndarray | Sequence[float]) -> np.ndarray:
        """Modelled positions (N x 3, local metres) at times t_s (s from the mission start)."""
        t = np.asarray(t_s, dtype=float)
        out = np.empty((t.size, 3))
        pad = self._climb.origin
        out[:] = pad
        s, _, _ = self._climb.state(t - self._climb.start_s)
        out[:, 2] = s
        airborne = t >= self.takeoff_done_s
        if np.any(airborne):
            ta = t[airborne]
            pos = np.tile(np.array([pad[0], pad[1], self.path.takeoff_alt_m]), (ta.size, 1))
            for leg in self._legs:
                d, _, _ = leg.state(ta - leg.start_s)
                pos += leg.unit[None, :] * d[:, None]
            out[airborne] = pos
        land = t >= self.land_start_s
        if np.any(land):
            t0, z0, t_high, t_low = self._descent
            dt = t[land] - t0
            p = self.params
            z = np.where(dt < t_high, z0 - dt * p.descent_mps,
                         np.maximum(0.0, z0 - t_high * p.descent_mps - (dt - t_high) * p.land_speed_mps))
            out[land, 0], out[land, 1] = self._last[0], self._last[1]
            out[land, 2] = np.where(t[land] >= self.touchdown_s, 0.0, z)
        return out

    def samples(self, step_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
        """(times, points): the modelled motion every step_s (s) from the start to disarming, plus the instants
        where it changes character (take-off done, each waypoint reached, landing start, touch-down)."""
        end = self.disarm_s
        n = int(math.ceil(end / step_s)) + 1
        t = np.linspace(0.0, end, n)
        keys = np.unique(np.concatenate([t, [self.takeoff_done_s, self.land_start_s, self.touchdown_s],
                                         self.reach_s, self.depart_s]))
        keys = keys[(keys >= 0) & (keys <= end)]
        return keys, self.positions(keys)

    def track(self, step_s: float = 0.1, tol_m: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
        """samples(step_s) thinned to those a linear interpolation in time needs to stay within tol_m (m) of
        every dropped sample (what is stored in trajectories.json)."""
        keys, pts = self.samples(step_s)
        keep = thin(keys, pts, tol_m)
        return keys[keep], pts[keep]


def thin(t: np.ndarray, pts: np.ndarray, tol_m: float) -> np.ndarray:
    """Indices of the samples to keep so that linear interpolation in time between kept samples is within tol_m
    of every sample (greedy: each run extended as far as it holds, bracketed from the last run's length, then
    bisected; runs are alike from one to the next, so few checks are made)."""
    n = len(t)
    if n <= 2:
        return np.arange(n)
    tol2 = tol_m * tol_m

    def fits(a: int, b: int) -> bool:
        if b - a < 2:
            return True
        w = (t[a + 1:b] - t[a]) / max(t[b] - t[a], _EPS)
        off = pts[a + 1:b] - pts[a] - w[:, None] * (pts[b] - pts[a])
        return bool(np.einsum("ij,ij->i", off, off).max() <= tol2)

    keep = [0]
    a, run = 0, 2
    while a < n - 1:
        step = max(2, run)
        good, bad = a + 1, min(a + step, n - 1)  # fits(a, good); the run's end lies in [good, bad]
        while fits(a, bad):
            good = bad
            if bad == n - 1:
                break
            step *= 2
            bad = min(a + step, n - 1)
        while bad - good > 1:
            mid = (good + bad) // 2
            if fits(a, mid):
                good = mid
            else:
                bad = mid
        keep.append(good)
        run, a = good - a, good
    return np.asarray(keep)
