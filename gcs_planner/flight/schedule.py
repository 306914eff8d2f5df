"""Where a flying vehicle is on its modelled schedule, from its own position and clock (pure: numpy).

Used while a fleet flies: by the console's live state (server.live) and by the pacing that keeps the fleet on its
common schedule (flight.pacing, service.flight).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs_planner.geo import Origin, geodetic_to_enu
from gcs_planner.planning.trajectories import Plan

PASS_WINDOW_S = 30.0  # (s) the schedule is searched this far around the vehicle's elapsed time
PASS_NEAR_M = 0.5  # of the modelled passes this close to the closest, the one nearest in time is "now"


@dataclass(frozen=True)
class Schedule:
    """One vehicle's modelled motion: times (s from the mission start), local points (N x 3, m), and whether its
    clock is the plan's (a fitted flight) or only the trajectory's (no fitted flight: lateness not judged); for a
    fitted flight also when it leaves its sync waypoint and starts landing (s) and its missions' cruise speed."""

    times_s: np.ndarray
    points_m: np.ndarray
    planned_s: float
    timed: bool
    depart_s: float | None = None
    land_start_s: float | None = None
    cruise_mps: float | None = None


def schedules(plan: Plan) -> dict[int, Schedule]:
    """Per drone: the modelled flight sampled every 0.1 s, or its trajectory when the plan has no fitted flight."""
    out: dict[int, Schedule] = {}
    if plan.flight is not None:
        from gcs_planner.flight.fit import modelled_flights

        for d, fl in zip(plan.drones, modelled_flights(plan), strict=True):
            t, p = fl.samples(0.1)
            out[d.id] = Schedule(t, p, float(fl.duration_s), True, float(fl.depart_s[0]), float(fl.land_start_s),
                                 float(fl.path.cruise_mps))
        return out
    for d in plan.drones:
        out[d.id] = Schedule(np.asarray(d.times_s, float), d.as_array(), float(d.times_s[-1]), False)
    return out


def place_on_schedule(s: Schedule, elapsed_s: float, point: np.ndarray) -> tuple[float | None, float | None]:
    """(lateness s, distance to the modelled track m) of a vehicle at `point` `elapsed_s` after its start:
    lateness = elapsed minus the time the model passes closest to it (of its passes within PASS_NEAR_M of the
    closest, the nearest in time, within PASS_WINDOW_S); the distance is to the modelled track in that window.
    Lateness is None for a schedule without the plan's clock."""
    t, p = s.times_s, s.points_m
    sel = np.flatnonzero((t >= elapsed_s - PASS_WINDOW_S) & (t <= elapsed_s + PASS_WINDOW_S))
    if sel.size == 0:
        sel = np.arange(len(t))[-1:] if elapsed_s > t[-1] else np.arange(len(t))[:1]
    lo, hi = max(int(sel[0]) - 1, 0), min(int(sel[-1]) + 1, len(t) - 1)
    if hi == lo:
        return (elapsed_s - float(t[lo]) if s.timed else None), float(np.linalg.norm(p[lo] - point))
    a, b = p[lo:hi], p[lo + 1:hi + 1]
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    u = np.where(dd > 1e-12, np.clip(np.einsum("ij,ij->i", point - a, d) / np.maximum(dd, 1e-12), 0.0, 1.0), 0.0)
    dist = np.linalg.norm(a + u[:, None] * d - point, axis=1)
    times = t[lo:hi] + u * (t[lo + 1:hi + 1] - t[lo:hi])
    # a path that comes back near the same place (or hovers) passes it several times: of the passes (local minima
    # of the distance) nearly as close as the closest, the one nearest in time
    left = np.concatenate([[np.inf], dist[:-1]])
    right = np.concatenate([dist[1:], [np.inf]])
    near = np.flatnonzero((dist <= left) & (dist <= right) & (dist <= dist.min() + PASS_NEAR_M))
    k = int(near[np.argmin(np.abs(times[near] - elapsed_s))])
    return (elapsed_s - float(times[k]) if s.timed else None), float(dist.min())


def local_point(origin: Origin, lat_deg: float, lon_deg: float, rel_alt_m: float, home_alt_amsl_m: float) -> np.ndarray:
    """A reported position (altitude above the vehicle's own home) in the plan's local frame (m)."""
    x, y, _ = geodetic_to_enu(origin, lat_deg, lon_deg, origin.alt_amsl_m)
    return np.array([x, y, rel_alt_m + home_alt_amsl_m - origin.alt_amsl_m])
