"""A tiny synthetic world for the paper-method tests: asymmetric city, two or three drones, short sweeps."""

from __future__ import annotations

import math

import numpy as np

from gcs_planner.planning.paper import PaperInputs
from gcs_planner.planning.trajectories import DroneTrajectory
from gcs_planner.world.scenario import Limits

LIMITS = Limits(altitude_min_m=20.0, altitude_max_m=50.0, clearance_m=5.0, separation_m=5.0, deviation_m=3.0,
                max_path_m=2000.0)


def tiny_city() -> np.ndarray:
    """12 x 12 cells of 1 m; an L-shaped block and a tower, deliberately not symmetric in x/y."""
    h = np.zeros((12, 12))
    h[2:4, 6:10] = 18.0   # x 2..4, y 6..10
    h[7:9, 2:4] = 30.0
    h[9, 9] = 12.0
    return h


def reference(drone_id: int, pad: tuple[float, float], presets: list[tuple[float, float, float]],
              speed_mps: float = 5.0, cruise_m: float = 25.0) -> DroneTrajectory:
    """Pad (z 0) -> vertical climb -> presets -> back above the pad -> descend, timed at fleet speed."""
    wps = [(pad[0], pad[1], 0.0), (pad[0], pad[1], cruise_m), *presets, (pad[0], pad[1], cruise_m),
           (pad[0], pad[1], 0.0)]
    pre: list[tuple[float, float] | None] = [None, None, *[(p[0], p[1]) for p in presets], None, None]
    t = [0.0]
    for a, b in zip(wps, wps[1:], strict=False):
        t.append(t[-1] + math.dist(a, b) / speed_mps)
    return DroneTrajectory(drone_id, pad, tuple(wps), tuple(t), tuple(pre))


def tiny_inputs(drones: int = 2) -> PaperInputs:
    refs = [
        reference(0, (-4.0, 2.0), [(1.0, 1.0, 25.0), (5.0, 1.5, 25.0), (9.0, 1.0, 24.0), (10.0, 5.0, 24.0)]),
        reference(1, (-4.0, 9.0), [(1.0, 10.0, 30.0), (5.0, 8.0, 30.0), (6.0, 11.0, 28.0), (10.5, 10.5, 28.0)]),
        reference(2, (15.0, 6.0), [(10.0, 6.0, 36.0), (6.0, 5.0, 36.0), (5.0, 3.0, 36.0)]),
    ][:drones]
    return PaperInputs(heights_m=tiny_city(), cell_m=1.0, limits=LIMITS, area_m=((-10.0, -10.0), (22.0, 22.0)),
                       speed_mps=5.0, references=tuple(refs))
