"""Keeping a fleet on its common schedule in flight: a speed for each vehicle from its observed lateness (pure).

A fitted plan keeps its pairs apart as long as each vehicle flies its modelled schedule within the fit's timing
tolerance of the others. PX4 keeps the model's schedule only within ~4-6 s per vehicle over a flight (its navigator
is fitted, not modelled: tests/test_flight_model.py), and the error grows leg by leg. So while the fleet flies,
the ground station measures each vehicle's lateness from its own positions and clock (flight.schedule), and from
its sync departure to its landing asks a vehicle running late against the fleet's common lateness (the median of
the vehicles being paced) to fly faster, and one running early to fly slower: MAV_CMD_DO_CHANGE_SPEED, the
missions' cruise speed times 1 + gain x its relative lateness + a second gain x that lateness summed over time
(proportional-integral: a vehicle always slower than told is not left behind), within [min_factor, max_factor].
The fleet as a whole may run late or early (its separation does not depend on that): only the spread is
corrected.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field

from gcs_planner.errors import PlanningError

HISTORY_STEP_S = 1.0  # a decision is recorded at least this often (s, the vehicle's clock), and at every change


@dataclass(frozen=True)
class PacingSettings:
    """How hard the fleet is kept together. Factors are of the missions' cruise speed."""

    gain_per_s: float = 0.15  # speed change per second of relative lateness (fraction of the cruise speed)
    integral_per_s2: float = 0.005  # ... and per second x second of it, summed (a vehicle that is always slower
    # than it is told, as PX4 is by ~0.9 m/s, would otherwise stay behind by its shortfall / gain)
    min_factor: float = 0.5  # (0.75 until 2026-12-24: early PX4 vehicles sat at it, 2.5-4 s ahead, on paper-10)
    max_factor: float = 1.5
    integral_cap: float = 0.15  # the summed part moves the factor by at most this (no wind-up while a vehicle
    # cannot go faster: PX4's corner speeds do not follow the cruise speed)
    outlier_s: float = 2.5  # a measurement this far from the smoothed lateness counts only if the next agrees
    deadband_s: float = 0.25  # relative lateness below which the cruise speed is asked back
    step_mps: float = 0.1  # commanded speeds are rounded to this
    resend_s: float = 4.0  # an unchanged command is sent again this often (s, ours), in case it was lost
    smoothing: float = 0.5  # weight of a new lateness observation (exponential smoothing)
    stale_s: float = 3.0  # (s, ours) an observation older than this does not count for the common lateness

    def __post_init__(self) -> None:
        for name in ("gain_per_s", "integral_per_s2", "integral_cap", "outlier_s", "min_factor", "max_factor",
                     "step_mps", "resend_s", "stale_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise PlanningError(f"pacing setting {name} must be a finite number > 0, got {v!r}")
        if not (0 < self.smoothing <= 1) or not (self.min_factor <= 1 <= self.max_factor) or self.deadband_s < 0:
            raise PlanningError("pacing settings: need 0 < smoothing <= 1, min_factor <= 1 <= max_factor and "
                                "deadband_s >= 0")


@dataclass(frozen=True)
class PacedLeg:
    """When a vehicle is paced (s from its mission start: its sync departure to its landing) and its cruise."""

    from_s: float
    to_s: float
    cruise_mps: float


@dataclass
class _State:
    lateness_s: float | None = None
    doubtful_s: float | None = None  # an outlier held back until the next measurement confirms it
    seen_at_s: float = -math.inf  # ours
    integral_s2: float = 0.0  # relative lateness summed over the vehicle's clock
    last_elapsed_s: float | None = None
    sent_mps: float | None = None
    sent_at_s: float = -math.inf
    commands: int = 0
    history: list[tuple[float, float, float]] = field(default_factory=list)  # (elapsed, relative lateness, speed)


class Pacer:
    """Thread-safe: each vehicle's thread reports its lateness and asks what to command."""

    def __init__(self, legs: Mapping[int, PacedLeg], settings: PacingSettings | None = None) -> None:
        self.settings = settings or PacingSettings()
        self._legs = dict(legs)
        self._state = {vid: _State() for vid in legs}
        self._lock = threading.Lock()

    def observe(self, vehicle_id: int, elapsed_s: float, lateness_s: float, now_s: float) -> None:
        """A lateness (s) measured `elapsed_s` after the vehicle's start; `now_s` is our clock."""
        leg = self._legs.get(vehicle_id)
        if leg is None or not math.isfinite(lateness_s):
            return
        with self._lock:
            st = self._state[vehicle_id]
            if not leg.from_s <= elapsed_s <= leg.to_s:
                st.lateness_s = None  # climbing, holding at the sync waypoint or landing: not paced
                return
            a = self.settings.smoothing
            if st.lateness_s is not None and abs(lateness_s - st.lateness_s) > self.settings.outlier_s:
                # the position matched another pass of the modelled track (a path that comes back near itself),
                # or the vehicle really jumped: believe it when the next measurement says the same
                confirmed = st.doubtful_s is not None and abs(lateness_s - st.doubtful_s) <= self.settings.outlier_s
                st.doubtful_s = None if confirmed else lateness_s
                if not confirmed:
                    return
                st.lateness_s = lateness_s
            else:
                st.doubtful_s = None
                st.lateness_s = lateness_s if st.lateness_s is None else a * lateness_s + (1 - a) * st.lateness_s
            st.seen_at_s = now_s

    def common_lateness_s(self, now_s: float) -> float | None:
        """The median lateness of the vehicles being paced (observed within stale_s)."""
        with self._lock:
            return self._common(now_s)

    def _common(self, now_s: float) -> float | None:
        live = sorted(st.lateness_s for st in self._state.values()
                      if st.lateness_s is not None and now_s - st.seen_at_s <= self.settings.stale_s)
        if len(live) < 2:
            return None
        m = len(live) // 2
        return live[m] if len(live) % 2 else 0.5 * (live[m - 1] + live[m])

    def command(self, vehicle_id: int, elapsed_s: float, now_s: float) -> float | None:
        """The speed (m/s) to command the vehicle now, or None (nothing to send). Once its paced part is over
        (landing) the cruise speed is asked back if another was commanded."""
        leg = self._legs.get(vehicle_id)
        if leg is None:
            return None
        s = self.settings
        with self._lock:
            st = self._state[vehicle_id]
            common = self._common(now_s)
            if st.lateness_s is None or common is None or elapsed_s > leg.to_s:
                want = leg.cruise_mps if st.sent_mps is not None else None  # back to the plan's speed
            else:
                rel = st.lateness_s - common
                dt = 0.0 if st.last_elapsed_s is None else max(0.0, elapsed_s - st.last_elapsed_s)
                st.last_elapsed_s = elapsed_s
                room = s.integral_cap / s.integral_per_s2
                st.integral_s2 = min(room, max(-room, st.integral_s2 + rel * dt))  # no wind-up past the cap
                p_term = 0.0 if abs(rel) <= s.deadband_s else s.gain_per_s * rel
                factor = min(s.max_factor, max(s.min_factor, 1.0 + p_term + s.integral_per_s2 * st.integral_s2))
                want = round(leg.cruise_mps * factor / s.step_mps) * s.step_mps
                if not st.history or elapsed_s - st.history[-1][0] >= HISTORY_STEP_S or want != st.history[-1][2]:
                    st.history.append((round(elapsed_s, 2), round(rel, 3), round(want, 2)))
            if want is None:
                return None
            if st.sent_mps is not None and abs(want - st.sent_mps) < 0.5 * s.step_mps \
                    and now_s - st.sent_at_s < s.resend_s:
                return None
            if st.sent_mps is None and abs(want - leg.cruise_mps) < 0.5 * s.step_mps:
                return None  # nothing asked yet and the plan's speed is right
            st.sent_mps, st.sent_at_s = want, now_s
            st.commands += 1
            return want

    def summary(self) -> dict[int, dict[str, object]]:
        """Per vehicle: commands sent and the (elapsed s, relative lateness s, speed m/s) of each decision."""
        with self._lock:
            return {vid: {"commands": st.commands, "history": list(st.history)} for vid, st in self._state.items()}
