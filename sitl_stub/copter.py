"""ArduCopter-like mission motion for the ardupilot profile (pure: local ENU metres, simulated seconds).

What ArduCopter 4.7 SITL was measured to do (`../shared/ardupilot/README.md`, `paper5-legs-flown.csv` and the
calibration flights in `docs/bench/arducopter-calibration`), and how it is imitated here:

* its navigator moves a target along each leg with a rest-to-rest speed profile whose jerk rises and falls as
  raised-cosine pulses (rise time ATC_INPUT_TC), capped by WPNAV_JERK, WPNAV_ACCEL and the leg's speed, with the
  horizontal and vertical caps (WPNAV_SPEED_UP / _DN, WPNAV_ACCEL_Z) projected on the leg's direction. Here each
  leg's profile is tabulated by integrating its jerk numerically (`LegTable`), the peak speed of a short leg found
  by bisection;
* through a waypoint without a hold the next leg starts while this one slows down, once the middle of the turn
  is within WPNAV_RADIUS of the waypoint, slower than either leg's speed cap and within the corner acceleration;
  the vehicle is at the sum of both legs' displacements, and the waypoint is reached at the middle of the turn.
  That is why a 1.5 m leg takes ~2 s at any commanded speed and a long leg flies at its speed;
* take-off: nothing for TAKEOFF_DELAY_S (spool-up), then a vertical climb (WPNAV_SPEED_UP, WPNAV_ACCEL_Z,
  PSC_JERK_Z); a hold stops at its waypoint for param1 whole seconds and reports the waypoint reached when the
  hold ends; the last waypoint before NAV_LAND is a stop;
* NAV_LAND descends at WPNAV_SPEED_DN (LAND_SPEED_HIGH if set) to LAND_ALT_LOW, then at LAND_SPEED, takes
  LAND_EXTRA_S more, and disarms DISARM_DELAY_S after touching down; no MISSION_ITEM_REACHED for the NAV_LAND.

RTL and fence breaches keep the point-mass behaviour of `flight.Flight`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from sitl_stub.flight import Flight, NavStep

TABLE_DT_S = 0.002
TURN_TEST_DT_S = 0.01
TAKEOFF_DELAY_S = 1.7  # MISSION_START to lift-off, armed >= 3 s before (measured 1.65-1.75 s; 3.5-4.2 s when
# started right after arming)
TAKEOFF_SETTLE_S = 0.65  # the climb counts as done this long after its profile ends (measured 0.6-0.7 s)
BLEND_DELAY_S = 0.15  # a blended corner's next leg starts this much later (measured ~0.15 s per corner)
STOP_EXTRA_S = 0.6  # a stop at a waypoint counts as reached this much later (measured 0.5-0.6 s)
LAND_EXTRA_S = 1.8  # a descent took its two constant-rate phases plus this (measured 1.7-2.0 s)
DISARM_DELAY_S = 2.1  # touch-down to disarmed (measured 2-3 s)

# ArduPilot parameter defaults (ArduCopter 4.7), in ArduPilot's units
DEFAULT_PARAMS: dict[str, float] = {
    "WPNAV_SPEED": 1000.0, "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0, "WPNAV_ACCEL": 250.0,
    "WPNAV_ACCEL_Z": 100.0, "WPNAV_ACCEL_C": 0.0, "WPNAV_JERK": 1.0, "WPNAV_RADIUS": 200.0, "ATC_INPUT_TC": 0.15,
    "PSC_JERK_Z": 5.0, "LAND_SPEED": 50.0, "LAND_SPEED_HIGH": 0.0, "LAND_ALT_LOW": 1000.0,
}


def _direction_cap(h: float, z: float, horizontal: float, up: float, down: float) -> float:
    """The largest magnitude along (h, z) whose horizontal part is within `horizontal` and vertical part within
    `up` / `down`."""
    n = math.hypot(h, z)
    if n < 1e-9:
        return horizontal
    caps = []
    if h > 1e-9 * n:
        caps.append(horizontal * n / h)
    if z > 1e-9 * n:
        caps.append(up * n / z)
    if z < -1e-9 * n:
        caps.append(down * n / -z)
    return min(caps) if caps else horizontal


def _speed_up_jerk(dv: float, accel: float, jerk: float, tc: float) -> tuple[float, float, float, float]:
    """(peak jerk, pulse rise time, constant-jerk time, constant-acceleration time) of a speed-up by dv."""
    if accel >= jerk * tc:
        t2 = accel / jerk - tc
        t4 = dv / accel - (2.0 * tc + t2)
        if t4 >= 0:
            return jerk, tc, t2, t4
    peak = 0.5 * jerk * (math.sqrt(tc * tc + 4.0 * dv / jerk) - tc)  # dv = A (tc + A / jerk), no flat accel
    if peak >= jerk * tc:
        return jerk, tc, peak / jerk - tc, 0.0
    snap = jerk * math.pi / (2.0 * tc)  # tiny change: shorter pulses at the same snap
    tc2 = (dv * math.pi / (4.0 * snap)) ** (1.0 / 3.0)
    return 2.0 * snap * tc2 / math.pi, tc2, 0.0, 0.0


def _speed_up_table(dv: float, accel: float, jerk: float, tc: float) -> tuple[np.ndarray, np.ndarray]:
    """Speed and distance every TABLE_DT_S of a speed-up from rest by dv (numerically integrated jerk)."""
    if dv <= 0:
        return np.zeros(1), np.zeros(1)
    j, rise, t2, t4 = _speed_up_jerk(dv, accel, jerk, tc)
    pulse = 2.0 * rise + t2
    total = 2.0 * pulse + t4
    n = max(2, int(math.ceil(total / TABLE_DT_S)) + 1)
    t = (np.arange(n - 1) + 0.5) * (total / (n - 1))  # midpoints

    def shape(x: np.ndarray) -> np.ndarray:  # one jerk pulse: raised-cosine rise, flat, raised-cosine fall
        out = np.zeros_like(x)
        up = (x >= 0) & (x < rise)
        out[up] = 0.5 * (1.0 - np.cos(math.pi * x[up] / rise))
        out[(x >= rise) & (x < rise + t2)] = 1.0
        down = (x >= rise + t2) & (x < pulse)
        out[down] = 0.5 * (1.0 + np.cos(math.pi * (x[down] - rise - t2) / rise))
        return out

    jk = j * (shape(t) - shape(t - pulse - t4))
    step = total / (n - 1)
    acc = np.concatenate([[0.0], np.cumsum(jk) * step])
    vel = np.concatenate([[0.0], np.cumsum(0.5 * (acc[1:] + acc[:-1])) * step])
    if vel[-1] > 0:
        vel *= dv / vel[-1]  # exact end speed (integration error)
    dist = np.concatenate([[0.0], np.cumsum(0.5 * (vel[1:] + vel[:-1])) * step])
    return vel, dist


class LegTable:
    """One leg's rest-to-rest profile: distance and speed against time, tabulated every TABLE_DT_S."""

    def __init__(self, length_m: float, speed_mps: float, accel_mps2: float, jerk_mps3: float, tc_s: float) -> None:
        self.length_m = max(0.0, length_m)
        vel, dist = _speed_up_table(speed_mps, accel_mps2, jerk_mps3, tc_s)
        if 2.0 * dist[-1] > self.length_m:  # too short to reach the speed: bisect the peak speed
            lo, hi = 0.0, speed_mps
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if 2.0 * _speed_up_table(mid, accel_mps2, jerk_mps3, tc_s)[1][-1] <= self.length_m:
                    lo = mid
                else:
                    hi = mid
            vel, dist = _speed_up_table(lo, accel_mps2, jerk_mps3, tc_s)
        self.peak_mps = float(vel[-1])
        up_s = (len(vel) - 1) * TABLE_DT_S if len(vel) > 1 else 0.0
        step = up_s / (len(vel) - 1) if len(vel) > 1 else TABLE_DT_S
        cruise_m = max(0.0, self.length_m - 2.0 * float(dist[-1]))
        cruise_s = cruise_m / self.peak_mps if self.peak_mps > 0 else 0.0
        self.accel_end_s = up_s
        self.decel_start_s = up_s + cruise_s
        self.duration_s = 2.0 * up_s + cruise_s
        self._up_t = np.arange(len(vel)) * step
        self._vel, self._dist = vel, dist
        self._cruise_s, self._up_m = cruise_s, float(dist[-1])

    def at_scalar(self, tau: float) -> tuple[float, float]:
        """(distance, speed) at one local time tau (the stepping loop's path: no array overhead)."""
        t = min(max(tau, 0.0), self.duration_s)
        if t <= self.accel_end_s:
            return float(np.interp(t, self._up_t, self._dist)), float(np.interp(t, self._up_t, self._vel))
        if t < self.decel_start_s:
            return self._up_m + (t - self.accel_end_s) * self.peak_mps, self.peak_mps
        back = self.duration_s - t
        return (self.length_m - float(np.interp(back, self._up_t, self._dist)),
                float(np.interp(back, self._up_t, self._vel)))

    def at(self, tau: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(distance, speed) at local time(s) tau, clamped to [0, duration]."""
        t = np.clip(np.asarray(tau, dtype=float), 0.0, self.duration_s)
        up = self.accel_end_s
        s = np.empty_like(t)
        v = np.empty_like(t)
        a = t <= up
        s[a] = np.interp(t[a], self._up_t, self._dist)
        v[a] = np.interp(t[a], self._up_t, self._vel)
        c = (t > up) & (t < self.decel_start_s)
        s[c] = self._up_m + (t[c] - up) * self.peak_mps
        v[c] = self.peak_mps
        d = t >= self.decel_start_s
        back = self.duration_s - t[d]
        s[d] = self.length_m - np.interp(back, self._up_t, self._dist)
        v[d] = np.interp(back, self._up_t, self._vel)
        return s, v


class ClimbTable:
    """A take-off climb at `slow_mps` up to `slow_m` above the pad, then at `fast_mps` to `height_m`, with
    constant accelerations (PX4 climbs at MPC_TKO_SPEED near the ground, then at MPC_Z_V_AUTO_UP)."""

    def __init__(self, height_m: float, slow_mps: float, slow_m: float, fast_mps: float, accel_mps2: float) -> None:
        self.length_m = max(0.0, height_m)
        a, h = accel_mps2, self.length_m
        v1 = min(slow_mps, math.sqrt(a * h)) if h > 0 else 0.0
        ramp = v1 * v1 / (2.0 * a)
        slow_end = max(slow_m, ramp)
        if h <= slow_end + ramp or fast_mps <= v1:
            spans = [(v1 / a, a), (max(0.0, h - 2.0 * ramp) / v1 if v1 > 0 else 0.0, 0.0), (v1 / a, -a)]
        else:
            v2 = min(fast_mps, math.sqrt(a * (h - slow_end) + 0.5 * v1 * v1))
            up = (v2 * v2 - v1 * v1) / (2.0 * a)
            spans = [(v1 / a, a), ((slow_end - ramp) / v1, 0.0), ((v2 - v1) / a, a),
                     (max(0.0, h - slow_end - up - v2 * v2 / (2.0 * a)) / v2, 0.0), (v2 / a, -a)]
        self._phases: list[tuple[float, float, float, float]] = []  # (start, distance, speed, acceleration)
        t = d = v = 0.0
        for span, acc in spans:
            self._phases.append((t, d, v, acc))
            d += v * span + 0.5 * acc * span * span
            v += acc * span
            t += span
        self.duration_s = t

    def at_scalar(self, tau: float) -> tuple[float, float]:
        t = min(max(tau, 0.0), self.duration_s)
        t0, d0, v0, acc = next(ph for ph in reversed(self._phases) if ph[0] <= t)
        dt = t - t0
        return min(self.length_m, d0 + v0 * dt + 0.5 * acc * dt * dt), max(0.0, v0 + acc * dt)


class _Active:
    """A leg being flown: its table, direction, origin and start time on the flight's clock."""

    def __init__(self, table: LegTable, origin: np.ndarray, unit: np.ndarray, cap_mps: float, start_s: float,
                 seq: int) -> None:
        self.table, self.origin, self.unit, self.cap_mps, self.start_s, self.seq = \
            table, origin, unit, cap_mps, start_s, seq


class CopterFlight(Flight):
    """Flight of an ArduCopter-like vehicle; `params` are ArduPilot parameter values (see DEFAULT_PARAMS). The
    calibration constants are class attributes so that another autopilot's flight (`Px4Flight`) can set its own."""

    takeoff_delay_s = TAKEOFF_DELAY_S
    takeoff_settle_s = TAKEOFF_SETTLE_S
    blend_delay_s = BLEND_DELAY_S
    stop_extra_s = STOP_EXTRA_S
    land_extra_s = LAND_EXTRA_S
    disarm_delay_s = DISARM_DELAY_S
    time_scale = 1.0  # horizontal-and-vertical legs take this many times their profile's time
    speed_factor = 1.0  # flies this many times the commanded cruise speed (a test's slow or fast vehicle)
    cruise_scale = 1.0  # calibration: a leg cruises at this many times the commanded speed
    vertical_time_scale = 0.0  # calibration: a vertical leg's time_scale (0: the same)
    accept_radius_m = 0.0  # > 0: a waypoint this close to the one flown to before it is reached at once (PX4)

    def __init__(self, home_enu_m: tuple[float, float, float], params: Mapping[str, float] | None = None) -> None:
        super().__init__(home_enu_m)
        self.params = dict(DEFAULT_PARAMS)
        if params:
            self.params.update(params)
        self.clock_s = 0.0
        self._legs: list[_Active] = []
        self._target = np.array(home_enu_m, dtype=float)  # where the last leg ends
        self._stage = ""  # "lift", "climb", "leg", "hold", "descend"
        self._stage_end_s = 0.0
        self._climb: tuple[LegTable, float] | None = None
        self._descent: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._disarm_at_s: float | None = None
        self._blend_from: _Active | None = None
        self._blend_next_index = 0
        self._pending_next: tuple[LegTable, np.ndarray, float, np.ndarray] | None = None
        self._pending_for: _Active | None = None  # the leg whose next leg _pending_next is
        self._touchdown_s = 0.0
        self.cruise_mps = self.params["WPNAV_SPEED"] / 100.0

    # ------------------------------------------------------------ parameters
    def _p(self, name: str, scale: float = 0.01) -> float:
        return float(self.params.get(name, DEFAULT_PARAMS[name])) * scale

    def _table(self, origin: np.ndarray, dest: np.ndarray) -> tuple[LegTable, np.ndarray, float]:
        d = dest - origin
        length = float(np.linalg.norm(d))
        unit = d / length if length > 1e-9 else np.zeros(3)
        h, z = math.hypot(d[0], d[1]), float(d[2])
        speed = _direction_cap(h, z, self.cruise_mps * self.cruise_scale * self.speed_factor,
                               self._p("WPNAV_SPEED_UP"), self._p("WPNAV_SPEED_DN"))
        accel = _direction_cap(h, z, self._p("WPNAV_ACCEL"), self._p("WPNAV_ACCEL_Z"), self._p("WPNAV_ACCEL_Z"))
        k = self.time_scale  # a profile stretched in time by k: speed / k, acceleration / k^2, jerk / k^3
        if self.vertical_time_scale > 0 and length > 1e-9:  # a vertical leg's own stretch, blended by slant
            k = self.vertical_time_scale + (k - self.vertical_time_scale) * h / length
        return (LegTable(length, speed / k, accel / k ** 2, self._p("WPNAV_JERK", 1.0) / k ** 3,
                         self._p("ATC_INPUT_TC", 1.0) * k), unit, speed / k)

    # ------------------------------------------------------------ mission
    def start(self, steps: list[NavStep], first_index: int = 0) -> None:
        super().start(steps, first_index)
        self.clock_s = 0.0
        self._legs = []
        self._target = np.array(self.pos, dtype=float)
        self._stage = ""
        self._disarm_at_s = None
        self._blend_from = None

    def step(self, dt: float) -> list[tuple[str, int]]:
        if self.phase != "mission":
            return super().step(dt)
        events: list[tuple[str, int]] = []
        end = self.clock_s + dt
        guard = 0
        while self.phase == "mission" and self.clock_s < end - 1e-12 and guard < 64:
            guard += 1
            self._advance_to(end, events)
        self.clock_s = end
        return events

    def _advance_to(self, end: float, events: list[tuple[str, int]]) -> None:
        """Run the current stage until `end` or until it finishes (then set up the next one)."""
        if not self._stage:
            self._next_step(events)
            return
        if self._stage in ("lift", "hold"):
            t = min(end, self._stage_end_s)
            self._set_time(t)
            if t >= self._stage_end_s:
                if self._stage == "lift":
                    self._begin_climb()
                else:
                    self._finish_step(events)
            return
        if self._stage == "climb":
            table, t0 = self._climb  # type: ignore[misc]
            t = min(end, self._stage_end_s)
            s, v = table.at_scalar(t - t0)
            self._move_to((self.home[0], self.home[1], self.home[2] + float(s)), float(v), t)
            if t >= self._stage_end_s:
                self._target = np.array(self.pos, dtype=float)
                self._target[2] = self.home[2] + table.length_m
                self._reach_current(events)
            return
        if self._stage == "leg":
            self._fly_legs(end, events)
            return
        if self._stage == "approach":
            cur = self._legs[-1]
            t_end = cur.start_s + cur.table.duration_s
            t = min(end, t_end)
            p, v = self._position_at(t)
            self._move_to((float(p[0]), float(p[1]), float(p[2])), v, t)
            if t >= t_end:
                self._begin_descent()
            return
        if self._stage == "descend":
            self._descend(end, events)

    def _set_time(self, t: float) -> None:
        self.clock_s = t

    def _move_to(self, p: tuple[float, float, float], speed: float, t: float) -> None:
        self.path_m += math.dist(self.pos, p)  # sampled every step: corners and turns count as flown
        self.pos = [float(p[0]), float(p[1]), float(p[2])]
        self.speed_mps = speed
        self.max_alt_m = max(self.max_alt_m, self.alt_m)
        self.clock_s = t

    def _next_step(self, events: list[tuple[str, int]]) -> None:
        """Start the mission step at self.index (DO items are applied and skipped)."""
        while self.index < len(self.steps) and self.steps[self.index].kind in ("speed", "other"):
            st = self.steps[self.index]
            if st.kind == "speed" and st.speed_mps > 0:
                self.cruise_mps = st.speed_mps
            events.append(("do", st.seq))
            self._advance(events)
        if self.index >= len(self.steps):
            self.phase, self.completed = "done", True
            events.append(("complete", 0))
            return
        st = self.steps[self.index]
        if st.kind == "takeoff":
            self._stage, self._stage_end_s = "lift", self.clock_s + self.takeoff_delay_s
            z = st.target_enu_m[2] if st.target_enu_m is not None else self.home[2] + 5.0
            self._climb = (self._climb_table(max(0.0, z - self.pos[2])), 0.0)
        elif st.kind == "waypoint" and self._accepted_at_once(self.index):
            self.reached.append(st.seq)
            events.append(("reached", st.seq))
            self._advance(events)
        elif st.kind == "waypoint":
            dest = np.array(st.target_enu_m if st.target_enu_m is not None else self._target, dtype=float)
            table, unit, cap = self._table(self._target, dest)
            self._legs = [_Active(table, self._target.copy(), unit, cap, self.clock_s, st.seq)]
            self._target = dest
            self._stage = "leg"
        elif st.kind == "land":
            dest = st.target_enu_m
            if dest is not None and math.hypot(dest[0] - self.pos[0], dest[1] - self.pos[1]) > 0.1:
                # NAV_LAND somewhere else: fly there at the current altitude (a stop), then descend
                target = np.array([dest[0], dest[1], self._target[2]], dtype=float)
                table, unit, cap = self._table(self._target, target)
                self._legs = [_Active(table, self._target.copy(), unit, cap, self.clock_s, st.seq)]
                self._target = target
                self._stage = "approach"
            else:
                self._begin_descent()
        elif st.kind == "rtl":
            self.reached.append(st.seq)
            events.append(("reached", st.seq))
            self.rtl_reason = "mission"
            self.phase = "rtl_climb"
        else:
            self._advance(events)

    def _climb_table(self, height_m: float) -> LegTable | ClimbTable:
        return LegTable(height_m, self._p("WPNAV_SPEED_UP"), self._p("WPNAV_ACCEL_Z"), self._p("PSC_JERK_Z", 1.0),
                        self._p("ATC_INPUT_TC", 1.0))

    def _begin_climb(self) -> None:
        table, _ = self._climb  # type: ignore[misc]
        self._climb = (table, self.clock_s)
        self._stage = "climb"
        self._stage_end_s = self.clock_s + table.duration_s + self.takeoff_settle_s

    def end_hold(self) -> bool:
        """A hold at the current waypoint ends now (DO_SET_MISSION_CURRENT to the item after it, during the hold:
        the autopilots go on at once); False when the vehicle is not holding."""
        if self._stage != "hold":
            return False
        self._stage_end_s = self.clock_s
        return True

    def _reach_current(self, events: list[tuple[str, int]]) -> None:
        """The current step is done (take-off done, or a waypoint stopped at): settle and hold, then go on."""
        st = self.steps[self.index]
        if st.kind == "waypoint":
            hold = float(math.floor(st.hold_s)) if st.hold_s > 0 else 0.0
            self._stage, self._stage_end_s = "hold", self.clock_s + self.stop_extra_s + hold
            early = self._hold_ends_early(self._legs[-1]) if self._legs else None
            if early is not None:
                self._stage_end_s = max(self.clock_s, early)
            return
        self._finish_step(events)

    def _finish_step(self, events: list[tuple[str, int]]) -> None:
        st = self.steps[self.index]
        self.reached.append(st.seq)
        events.append(("reached", st.seq))
        self._stage = ""
        self._advance(events)

    def _next_waypoint(self) -> tuple[int, NavStep] | None:
        """The next NAV step after the current one, skipping DO items (what the navigator looks ahead to) and the
        waypoints it will reach at once (`_accepted_at_once`)."""
        for k in range(self.index + 1, len(self.steps)):
            if self.steps[k].kind not in ("speed", "other") and not self._accepted_at_once(k):
                return k, self.steps[k]
        return None

    def _accepted_at_once(self, k: int) -> bool:
        """Step k is a waypoint without a hold within accept_radius_m of the waypoint flown to before it (the
        current target), neither the first after the take-off nor the last: PX4 is inside its acceptance radius
        already and heads for the next one."""
        st = self.steps[k]
        if self.accept_radius_m <= 0 or st.kind != "waypoint" or st.hold_s > 0 or st.target_enu_m is None:
            return False
        if not self._after_first(k):  # the first waypoint after the take-off is flown to
            return False
        after = next((s for s in self.steps[k + 1:] if s.kind not in ("speed", "other")), None)
        if after is None or after.kind != "waypoint":  # so is the last before the landing
            return False
        return float(np.linalg.norm(np.asarray(st.target_enu_m, dtype=float) - self._target)) < self.accept_radius_m

    def _hold_ends_early(self, cur: _Active) -> float | None:
        """When the current waypoint's hold ends if PX4's timer runs from the moment it became the current one
        (its leg's start): a held waypoint within accept_radius_m of the one before is inside the acceptance
        radius at once (not the first after the take-off). None: the hold runs from the stop."""
        st = self.steps[self.index]
        if self.accept_radius_m <= 0 or st.kind != "waypoint" or st.hold_s <= 0 or not self._after_first(self.index):
            return None
        if cur.table.length_m >= self.accept_radius_m:
            return None
        return cur.start_s + float(math.floor(st.hold_s))

    def _after_first(self, k: int) -> bool:
        """A waypoint step comes before step k since the take-off (k is not the first waypoint)."""
        for s in reversed(self.steps[:k]):
            if s.kind == "waypoint":
                return True
            if s.kind == "takeoff":
                return False
        return False

    def _position_at(self, t: float) -> tuple[np.ndarray, float]:
        pos = self._legs[0].origin.copy()
        vel = np.zeros(3)
        for leg in self._legs:
            s, v = leg.table.at_scalar(t - leg.start_s)
            pos += leg.unit * s
            vel += leg.unit * v
        return pos, float(np.linalg.norm(vel))

    def _fly_legs(self, end: float, events: list[tuple[str, int]]) -> None:
        if self._blend_from is not None:  # in a blended turn: the waypoint is reached half-way through it
            cur, nleg = self._blend_from, self._legs[-1]
            finish = 0.5 * (cur.start_s + cur.table.duration_s + nleg.start_s)
            t = min(end, finish)
            p, v = self._position_at(t)
            self._move_to((float(p[0]), float(p[1]), float(p[2])), v, t)
            if t >= finish:
                self._finish_waypoint(events)
            return
        cur = self._legs[-1]
        st = self.steps[self.index]
        nxt = self._next_waypoint()
        t_end = cur.start_s + cur.table.duration_s
        if st.hold_s <= 0 and nxt is not None and nxt[1].kind == "waypoint":
            t_blend = self._blend_time(cur, nxt[1], self.clock_s, min(end, t_end))
            if t_blend is not None:
                self._start_next(cur, nxt, t_blend)
                return
        leave = self._hold_ends_early(cur)
        if leave is not None and leave < t_end and nxt is not None and nxt[1].kind == "waypoint":
            if leave <= end:  # its hold is over before the vehicle got there: it leaves on the way
                self._prepare_next(cur, nxt[1])
                self._start_next(cur, nxt, max(self.clock_s, leave - self.blend_delay_s))
                return
        t = min(end, t_end)
        p, v = self._position_at(t)
        self._move_to((float(p[0]), float(p[1]), float(p[2])), v, t)
        if t >= t_end:  # stopped at the waypoint
            self._legs = [self._legs[-1]]
            self._reach_current(events)

    def _blend_time(self, cur: _Active, nxt_step: NavStep, t_from: float, t_to: float) -> float | None:
        """The first turn-test instant in [t_from, t_to] at which the next leg may start, else None."""
        table = cur.table
        ntable, nunit, ncap, _ = self._prepare_next(cur, nxt_step)
        lo = max(t_from, cur.start_s + table.decel_start_s, cur.start_s + table.duration_s - ntable.accel_end_s)
        hi = min(t_to, cur.start_s + table.duration_s)
        if hi <= lo - 1e-12:
            return None
        grid = np.arange(lo, hi + 1e-12, TURN_TEST_DT_S)
        if grid.size == 0:
            return None
        rem = cur.start_s + table.duration_s - grid
        s1, v1 = table.at(grid - cur.start_s + 0.5 * rem)
        s2, v2 = ntable.at(0.5 * rem)
        pos = cur.unit[None, :] * (s1 - table.length_m)[:, None] + nunit[None, :] * s2[:, None]
        vel = cur.unit[None, :] * v1[:, None] + nunit[None, :] * v2[:, None]
        # acceleration of each leg from its speed table (finite difference over the test step)
        s1b, v1b = table.at(grid - cur.start_s + 0.5 * rem + TURN_TEST_DT_S)
        s2b, v2b = ntable.at(0.5 * rem + TURN_TEST_DT_S)
        acc = (cur.unit[None, :] * (v1b - v1)[:, None] + nunit[None, :] * (v2b - v2)[:, None]) / TURN_TEST_DT_S
        corner = self._p("WPNAV_ACCEL_C") or 2.0 * self._p("WPNAV_ACCEL")
        ok = ((np.linalg.norm(pos, axis=1) < self._p("WPNAV_RADIUS"))
              & (np.linalg.norm(vel, axis=1) < min(cur.cap_mps, ncap) - 1e-6)
              & (np.hypot(acc[:, 0], acc[:, 1]) < corner) & (np.abs(acc[:, 2]) < self._p("WPNAV_ACCEL_Z")))
        hit = np.flatnonzero(ok)
        return float(grid[hit[0]]) if hit.size else None

    def _prepare_next(self, cur: _Active, nxt_step: NavStep) -> tuple[LegTable, np.ndarray, float, np.ndarray]:
        """The leg after `cur` (to nxt_step), computed once per leg."""
        if self._pending_next is None or self._pending_for is not cur:
            nxt_dest = np.array(nxt_step.target_enu_m if nxt_step.target_enu_m is not None else self._target, float)
            self._pending_next = (*self._table(self._target, nxt_dest), nxt_dest)
            self._pending_for = cur
        return self._pending_next

    def _start_next(self, cur: _Active, nxt: tuple[int, NavStep], t_start: float) -> None:
        assert self._pending_next is not None
        ntable, nunit, ncap, dest = self._pending_next
        p, v = self._position_at(t_start)
        self._move_to(tuple(p), v, t_start)
        self._legs.append(_Active(ntable, self._target.copy(), nunit, ncap, t_start + self.blend_delay_s, nxt[1].seq))
        self._target = dest
        self._blend_from = cur
        self._blend_next_index = nxt[0]

    def _finish_waypoint(self, events: list[tuple[str, int]]) -> None:
        """A blended waypoint is reached (middle of the turn): the next leg becomes the current one."""
        st = self.steps[self.index]
        self.reached.append(st.seq)
        events.append(("reached", st.seq))
        while self.index < self._blend_next_index:  # DO items between the two waypoints run now
            self._advance(events)
            s = self.steps[self.index]
            if s.kind in ("speed", "other"):
                events.append(("do", s.seq))
            elif s.kind == "waypoint" and self.index < self._blend_next_index:  # reached at once on the way
                self.reached.append(s.seq)
                events.append(("reached", s.seq))
            if s.kind == "speed" and s.speed_mps > 0:
                self.cruise_mps = s.speed_mps
        self._legs = [leg for leg in self._legs[:-1] if leg.start_s + leg.table.duration_s > self.clock_s] + \
            [self._legs[-1]]
        self._blend_from = None
        self._stage = "leg"

    # ------------------------------------------------------------ landing
    def _begin_descent(self) -> None:
        # our missions land where the last waypoint is (above the pad): the descent is vertical
        z0 = self.pos[2] - self.home[2]
        low_alt = self._p("LAND_ALT_LOW")
        fast = self._p("LAND_SPEED_HIGH") or self._p("WPNAV_SPEED_DN")
        high = max(0.0, z0 - low_alt)
        self._descent = (self.clock_s, z0, high / fast, fast)
        self._stage = "descend"
        self._touchdown_s = self.clock_s + high / fast + (z0 - high) / self._p("LAND_SPEED") + self.land_extra_s
        self.rtl_reason = "mission"

    def _descend(self, end: float, events: list[tuple[str, int]]) -> None:
        t0, z0, t_high, fast = self._descent
        t = min(end, self._touchdown_s)
        dt = t - t0
        z = z0 - fast * dt if dt < t_high else max(0.0, z0 - fast * t_high - (dt - t_high) * self._p("LAND_SPEED"))
        if t >= self._touchdown_s:
            z = 0.0
        self._move_to((self.pos[0], self.pos[1], self.home[2] + z), 0.0, t)
        if t >= self._touchdown_s:
            if self._disarm_at_s is None:
                self._disarm_at_s = self._touchdown_s + self.disarm_delay_s
            t2 = min(end, self._disarm_at_s)
            self.clock_s = t2
            if t2 >= self._disarm_at_s:
                self.phase = "ground"
                self.armed = False
                self.speed_mps = 0.0
                self.completed = True
                self._stage = ""
                events.append(("landed", 0))
