"""Point-mass multicopter flying a mission on the simulated clock (pure: positions in local ENU metres).

Takeoff climbs vertically, legs fly towards each waypoint at the commanded DO_CHANGE_SPEED speed with the speed
changing at most ACCEL_MPS2, a waypoint counts as reached within its acceptance radius (param2, else
DEFAULT_RADIUS_M; hold waypoints and the last one are stopped on), NAV_WAYPOINT param1 holds, NAV_LAND descends and
disarms, NAV_RETURN_TO_LAUNCH and fence breaches climb to the return altitude, fly home and land.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

CRUISE_MPS = 5.0
CLIMB_MPS = 2.5
LAND_MPS = 1.5
ACCEL_MPS2 = 3.0
DEFAULT_RADIUS_M = 0.5
RTL_ALT_M = 15.0
TAKEOFF_TOL_M = 0.1


@dataclass(frozen=True)
class NavStep:
    """One executable mission item. kind: takeoff, waypoint, land, rtl, speed (speed_mps), other (skipped)."""

    seq: int
    kind: str
    target_enu_m: tuple[float, float, float] | None = None  # None: "here" (lat/lon 0)
    hold_s: float = 0.0
    radius_m: float = DEFAULT_RADIUS_M
    speed_mps: float = 0.0


class Flight:
    """State of one vehicle in the air or on the ground; `step` advances it by dt simulated seconds."""

    def __init__(self, home_enu_m: tuple[float, float, float]) -> None:
        self.home = home_enu_m
        self.pos = list(home_enu_m)
        self.speed_mps = 0.0
        self.cruise_mps = CRUISE_MPS
        self.steps: list[NavStep] = []
        self.index = 0
        self.phase = "ground"  # ground, mission, done, hover (paused), rtl_climb, rtl_home, landing
        self.hold_left_s = 0.0
        self.armed = False
        self.started = False
        self.completed = False
        self.breaches = 0
        self.max_alt_m = 0.0
        self.path_m = 0.0
        self.reached: list[int] = []
        self.current_seq = 0
        self.rtl_reason = ""
        self.ceiling_m: float | None = None

    @property
    def alt_m(self) -> float:
        return self.pos[2] - self.home[2]

    @property
    def airborne(self) -> bool:
        return self.alt_m > 0.05

    @property
    def flying(self) -> bool:
        return self.phase not in ("ground",)

    def start(self, steps: list[NavStep], first_index: int = 0) -> None:
        self.steps = steps
        self.index = max(0, min(first_index, len(steps)))
        self.started, self.completed = True, False
        self.phase = "mission"
        self.hold_left_s = 0.0
        self.reached = []
        self.rtl_reason = ""
        if self.index < len(self.steps):
            self.current_seq = self.steps[self.index].seq

    def return_to_launch(self, reason: str) -> None:
        self.rtl_reason = reason
        self.phase = "rtl_climb" if self.airborne else "ground"
        if self.phase == "ground":
            self.armed = False

    def land_here(self) -> None:
        self.rtl_reason = "land command"
        self.phase = "landing" if self.airborne else "ground"

    # ------------------------------------------------------------ kinematics
    def _move(self, target: tuple[float, float, float], v_max: float, stop: bool, dt: float) -> float:
        """Move towards target; returns the remaining distance."""
        d = [target[k] - self.pos[k] for k in range(3)]
        dist = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        if dist < 1e-9:
            if stop:
                self.speed_mps = 0.0
            return 0.0
        v_goal = min(v_max, math.sqrt(2.0 * ACCEL_MPS2 * dist)) if stop else v_max
        dv = ACCEL_MPS2 * dt
        self.speed_mps = min(v_goal, self.speed_mps + dv) if self.speed_mps < v_goal else max(
            v_goal, self.speed_mps - dv)
        travel = min(max(self.speed_mps, 0.05 if stop else 0.0) * dt, dist)
        for k in range(3):
            self.pos[k] += d[k] / dist * travel
        self.path_m += travel
        self.max_alt_m = max(self.max_alt_m, self.alt_m)
        return dist - travel

    def _return_alt(self) -> float:
        alt = max(self.alt_m, RTL_ALT_M)
        if self.ceiling_m is not None:
            alt = min(alt, max(self.ceiling_m - 1.0, 1.0))
        return self.home[2] + alt

    def step(self, dt: float) -> list[tuple[str, int]]:
        """Advance dt simulated seconds; events: ("reached", seq), ("current", seq), ("do", seq) when a DO item
        runs, ("landed", 0), ("complete", 0)."""
        events: list[tuple[str, int]] = []
        if self.phase in ("ground", "done", "hover"):
            return events
        if self.phase == "rtl_climb":
            if self._move((self.pos[0], self.pos[1], self._return_alt()), CLIMB_MPS, True, dt) < TAKEOFF_TOL_M:
                self.phase = "rtl_home"
            return events
        if self.phase == "rtl_home":
            home_at_alt = (self.home[0], self.home[1], self.pos[2])
            if self._move(home_at_alt, self.cruise_mps, True, dt) < TAKEOFF_TOL_M:
                self.phase = "landing"
            return events
        if self.phase == "landing":
            ground = (self.pos[0], self.pos[1], self.home[2])
            if self._move(ground, LAND_MPS, False, dt) <= 1e-6:
                self.pos[2] = self.home[2]
                self.phase = "ground"
                self.armed = False
                self.speed_mps = 0.0
                events.append(("landed", 0))
                if self.rtl_reason == "mission":
                    self.completed = True
            return events
        return self._mission_step(dt, events)

    def _mission_step(self, dt: float, events: list[tuple[str, int]]) -> list[tuple[str, int]]:
        while self.index < len(self.steps) and self.steps[self.index].kind in ("speed", "other"):
            st = self.steps[self.index]
            if st.kind == "speed" and st.speed_mps > 0:
                self.cruise_mps = st.speed_mps
            events.append(("do", st.seq))
            self._advance(events)
        if self.index >= len(self.steps):
            self.phase = "done"
            self.completed = True
            self.speed_mps = 0.0
            events.append(("complete", 0))
            return events
        st = self.steps[self.index]
        if self.hold_left_s > 0:
            self.hold_left_s -= dt
            if self.hold_left_s <= 0:
                self._advance(events)
            return events
        target = st.target_enu_m
        if st.kind == "takeoff":
            z = target[2] if target is not None else self.home[2] + 5.0
            if self._move((self.pos[0], self.pos[1], z), CLIMB_MPS, True, dt) < TAKEOFF_TOL_M:
                self._reach(st, events)
        elif st.kind == "waypoint":
            tgt = target if target is not None else tuple(self.pos)
            stop = st.hold_s > 0 or self._last_nav()
            remaining = self._move(tgt, self.cruise_mps, stop, dt)  # type: ignore[arg-type]
            if remaining <= (0.05 if stop else st.radius_m):
                self.reached.append(st.seq)
                events.append(("reached", st.seq))
                if st.hold_s > 0:
                    self.hold_left_s = st.hold_s
                else:
                    self._advance(events)
        elif st.kind == "land":
            if target is not None:
                above = (target[0], target[1], self.pos[2])
                if math.hypot(above[0] - self.pos[0], above[1] - self.pos[1]) > 0.05:
                    self._move(above, self.cruise_mps, True, dt)
                    return events
            self.reached.append(st.seq)
            events.append(("reached", st.seq))
            self.rtl_reason = "mission"
            self.phase = "landing"
        elif st.kind == "rtl":
            self.reached.append(st.seq)
            events.append(("reached", st.seq))
            self.rtl_reason = "mission"
            self.phase = "rtl_climb"
        return events

    def _last_nav(self) -> bool:
        return all(s.kind in ("speed", "other") for s in self.steps[self.index + 1:])

    def _reach(self, st: NavStep, events: list[tuple[str, int]]) -> None:
        self.reached.append(st.seq)
        events.append(("reached", st.seq))
        self._advance(events)

    def _advance(self, events: list[tuple[str, int]]) -> None:
        self.index += 1
        if self.index < len(self.steps):
            self.current_seq = self.steps[self.index].seq
            events.append(("current", self.current_seq))
