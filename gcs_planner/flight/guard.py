"""Catching a vehicle that has left its track in flight (pure: numpy).

A plan's safety claim (clearance from the buildings, separation from the other drones, the fence) is made along
the modelled tracks. A vehicle whose reported positions stay far from its own track, wherever along it and whenever
(a flyaway: a wrong heading or position estimate, as one PX4 SITL instance of five flew 2.7 km at 5 m above the
ground on a loaded machine, or a mission that is not the one checked), is covered by none of it. So while a fleet
flies, each vehicle's distance to its modelled track is watched, and one farther than `limit_m` for `for_s` of its
own clock is landed where it is (service.flight); the rest of the fleet flies on, and the flight is reported
failed with the reason.

The limit is the plan's clearance (a vehicle that far off its checked track may be at a wall), never less than
GUARD_MIN_M: the vehicles' own tracking keeps within ~0.4-0.8 m of the model on ArduCopter SITL and ~1.7 m on PX4
SITL. Time along the track does not count (a late or early vehicle is the pacing's business, not a flyaway).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs_planner.flight.observed import distance_to_polyline
from gcs_planner.world.scenario import Limits

GUARD_MIN_M = 3.0  # (m) the smallest off-track distance that lands a vehicle
GUARD_FOR_S = 1.0  # (s, the vehicle's clock) ... held this long (one stray position is not a flyaway)


def guard_limit_m(limits: Limits) -> float:
    """How far (m) from its modelled track a vehicle may be before it is landed."""
    return max(GUARD_MIN_M, float(limits.clearance_m))


def distance_to_track_m(track_m: np.ndarray, point: np.ndarray) -> float:
    """Distance (m) from `point` to the polyline `track_m` (N x 3), wherever along it (the track deviation's
    measure, flight.observed)."""
    return float(distance_to_polyline(np.asarray(point, dtype=float).reshape(1, 3), track_m)[0])


@dataclass
class TrackGuard:
    """One vehicle's watch: `observe` each reported position; it returns why the vehicle must be landed, once."""

    track_m: np.ndarray  # the modelled track (N x 3, local m)
    limit_m: float
    for_s: float = GUARD_FOR_S
    worst_m: float = 0.0  # the farthest seen (m)
    _off_since_s: float | None = None
    tripped: bool = False

    def __post_init__(self) -> None:
        self.track_m = np.asarray(self.track_m, dtype=float).reshape(-1, 3)
        if len(self.track_m) == 0:
            raise ValueError("TrackGuard: an empty track")

    def observe(self, elapsed_s: float, point: np.ndarray) -> str | None:
        """A position `elapsed_s` after the vehicle's start (its clock); the reason to land it, the first time it
        has been farther than limit_m for for_s, else None."""
        if self.tripped:
            return None
        off = distance_to_track_m(self.track_m, np.asarray(point, dtype=float))
        self.worst_m = max(self.worst_m, off)
        if off <= self.limit_m:
            self._off_since_s = None
            return None
        if self._off_since_s is None:
            self._off_since_s = elapsed_s
        if elapsed_s - self._off_since_s < self.for_s:
            return None
        self.tripped = True
        return (f"left its track: {off:.1f} m from its modelled track (limit {self.limit_m:g} m) for "
                f"{elapsed_s - self._off_since_s:.1f} s, {elapsed_s:.0f} s into its flight")
