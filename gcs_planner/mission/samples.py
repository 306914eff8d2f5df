"""Small hand-built plans for tests and demos of the mission layer (no planner needed).

`sample_plan(n)` gives n drones on pads along the south edge, each climbing straight up, flying a short loop
at a drone-specific altitude (never closer than 10 m to another drone), waiting once, and landing on its pad.
"""

from __future__ import annotations

import numpy as np

from gcs_planner.geo import Origin
from gcs_planner.planning.trajectories import DroneTrajectory, Plan
from gcs_planner.world.scenario import Limits

SAMPLE_ORIGIN = Origin(52.5200, 13.4050, 34.0)
SAMPLE_LIMITS = Limits(altitude_min_m=20.0, altitude_max_m=50.0, clearance_m=5.0, separation_m=5.0,
                       deviation_m=3.0, max_path_m=2000.0)


def sample_drone(drone_id: int, pad_m: tuple[float, float] = (5.0, 0.0), alt_m: float = 30.0,
                 speed_mps: float = 4.0) -> DroneTrajectory:
    """Pad -> straight up -> three legs and a 2.5 s wait -> back over the pad -> land."""
    px, py = pad_m
    pts = [(px, py, 0.0), (px, py, alt_m), (px, py + 20.0, alt_m), (px + 10.0, py + 20.0, alt_m),
           (px + 10.0, py + 20.0, alt_m), (px + 10.0, py + 30.0, alt_m + 5.0), (px, py, alt_m), (px, py, 0.0)]
    times = [0.0]
    for k in range(1, len(pts)):
        d = float(np.linalg.norm(np.subtract(pts[k], pts[k - 1])))
        times.append(times[-1] + (2.5 if d == 0.0 else d / speed_mps))
    return DroneTrajectory(id=drone_id, pad_m=(px, py), waypoints_m=tuple(pts), times_s=tuple(times),
                           presets_m=tuple(None for _ in pts))


def sample_plan(drones: int = 2, *, speed_mps: float = 5.0, no_fly_zones: tuple = ()) -> Plan:
    """A valid plan of `drones` drones in a 60 x 60 m area (origin SAMPLE_ORIGIN, limits SAMPLE_LIMITS)."""
    ds = tuple(sample_drone(k, pad_m=(5.0 + 12.0 * k, 0.0), alt_m=25.0 + 3.0 * (k % 5), speed_mps=speed_mps * 0.8)
               for k in range(drones))
    size = max(60.0, 12.0 * drones + 20.0)
    return Plan(scenario="sample", method="hand", origin=SAMPLE_ORIGIN, cell_m=1.0,
                heights_m=np.zeros((4, 4)), limits=SAMPLE_LIMITS, speed_mps=speed_mps,
                area_m=((-10.0, -10.0), (size, size)), no_fly_zones=tuple(no_fly_zones), drones=ds)
