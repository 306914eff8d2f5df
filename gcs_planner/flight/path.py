"""Where a trajectory climbs, flies and descends, and the fewer, longer legs a vehicle is told to fly (pure).

A planner's trajectory has a waypoint every metre or two along its sweeps; a multicopter navigator flies each
waypoint as its own leg and a short leg slowly (ArduCopter: a 1.5 m leg takes ~2 s whatever the commanded
speed), so the mission gets the trajectory thinned to the waypoints that matter: a run of waypoints that lie
within `tol_m` of the straight line through its ends becomes one leg (Douglas-Peucker, greedy from the start),
and the waypoints where the camera starts and stops are always kept. Whether the thinned path is still safe is not
assumed: the modelled flight of it is verified (`gcs_planner.flight.fit`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gcs_planner.errors import EncodingError
from gcs_planner.planning.trajectories import DroneTrajectory, Plan
from gcs_planner.world.scenario import xy_problem

PAD_TOL_M = 0.05  # a waypoint this close (horizontally) to the pad is "above the pad"
GROUND_Z_M = 0.01  # at or below this, a waypoint is on the ground
SYNC_DZ_M = 1.0  # the sync waypoint is this far above the takeoff target


def _hdist(a: Sequence[float], b: Sequence[float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


@dataclass(frozen=True)
class Shape:
    """Where a trajectory climbs, flies and descends (indices into its waypoints)."""

    wps: tuple[tuple[float, float, float], ...]
    times: tuple[float, ...]
    pad: tuple[float, float]
    start_index: int  # the timed legs start after this waypoint (the top of the climb, or the last ground point)
    descent_start: int  # the last waypoint flown as NAV_WAYPOINT; the landing covers the rest
    top_z: float  # the altitude the takeoff climbs to


def shape_of(drone: DroneTrajectory) -> Shape:
    """The trajectory's climb / flight / descent split; EncodingError when it cannot be flown as one mission
    (non-finite values, never airborne, landing in the middle, not starting and ending on its pad)."""
    wps = tuple((float(w[0]), float(w[1]), float(w[2])) for w in drone.waypoints_m)
    times = tuple(float(t) for t in drone.times_s)
    where = f"drone {drone.id}"
    for t, w in enumerate(wps):
        if not all(math.isfinite(c) for c in w) or not math.isfinite(times[t]):
            raise EncodingError(f"{where}: waypoint {t} {w} at {times[t]} s is not finite")
        if xy_problem(w):
            raise EncodingError(f"{where}: waypoint {t} {xy_problem(w)}")
    if times and times[0] != 0.0:  # every drone's climb starts at the mission start (read_plan enforces it too)
        raise EncodingError(f"{where}: times_s[0] is {times[0]} s; a flight starts at the mission start, 0 s")
    pad = (float(drone.pad_m[0]), float(drone.pad_m[1]))
    airborne = [t for t, w in enumerate(wps) if w[2] > GROUND_Z_M]
    if not airborne:
        raise EncodingError(f"{where}: no waypoint above the ground (z > {GROUND_Z_M} m); nothing to fly")
    first, last = airborne[0], airborne[-1]
    if len(airborne) != last - first + 1:
        gap = next(t for t in range(first, last + 1) if wps[t][2] <= GROUND_Z_M)
        raise EncodingError(f"{where}: waypoint {gap} is on the ground between airborne waypoints; "
                            "a mission cannot land and take off again")
    for t in (*range(0, first), *range(last + 1, len(wps))):
        if _hdist(wps[t], pad) > PAD_TOL_M:
            raise EncodingError(f"{where}: ground waypoint {t} {wps[t][:2]} is not on the pad {pad}; "
                                "the flight must start and end on the pad")
    # Vertical climb above the pad: the takeoff covers it and goes to the highest of those waypoints.
    climb_end = first
    while climb_end + 1 <= last and _hdist(wps[climb_end + 1], pad) <= PAD_TOL_M:
        climb_end += 1
    if climb_end > first and climb_end == last:
        climb_end = first  # the whole flight is above the pad: climb to the first, fly the rest as waypoints
    if _hdist(wps[first], pad) <= PAD_TOL_M:
        top_z, start_index = max(w[2] for w in wps[first:climb_end + 1]), climb_end
    else:  # takeoff straight up to the first airborne waypoint's altitude, then fly to it
        top_z, start_index = wps[first][2], first - 1
    # Vertical descent above the pad: the landing covers it.
    descent_start = last
    while descent_start - 1 > climb_end and _hdist(wps[descent_start - 1], pad) <= PAD_TOL_M:
        descent_start -= 1
    return Shape(wps, times, pad, start_index, descent_start, top_z)


def takeoff_geometry(plan: Plan, top_z: float) -> tuple[float, float]:
    """(takeoff altitude, sync waypoint altitude): the sync waypoint is SYNC_DZ_M above the takeoff target (a
    waypoint on the takeoff point itself is refused by PX4); below the top when the band allows it."""
    if top_z - SYNC_DZ_M >= plan.limits.altitude_min_m - 1e-9:
        return top_z - SYNC_DZ_M, top_z
    return top_z, top_z + SYNC_DZ_M


def thin_path(points: np.ndarray, tol_m: float, keep: Sequence[int] = ()) -> list[int]:
    """Indices of the points that make the legs: the first and last, every index in `keep`, and between them
    runs as long as every dropped point stays within tol_m (3-D) of its leg (greedy, each run extended until the
    next point would break it)."""
    pts = np.asarray(points, dtype=float)
    n = len(pts)
    if n <= 2:
        return list(range(n))
    forced = sorted({0, n - 1, *(int(k) for k in keep if 0 <= k < n)})
    out = [0]
    for a, b in zip(forced, forced[1:], strict=False):
        i = a
        while i < b:
            j = i + 1
            while j < b and _within(pts, i, j + 1, tol_m):
                j += 1
            out.append(j)
            i = j
    return out


def _within(pts: np.ndarray, i: int, j: int, tol_m: float) -> bool:
    """Every point strictly between i and j within tol_m of the segment pts[i] -> pts[j]."""
    seg = pts[j] - pts[i]
    mid = pts[i + 1:j] - pts[i]
    s = np.clip(mid @ seg / max(float(seg @ seg), 1e-12), 0.0, 1.0)
    off = mid - s[:, None] * seg
    return bool(np.max(np.einsum("ij,ij->i", off, off)) <= tol_m * tol_m)
