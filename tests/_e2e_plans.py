"""Hand-built, verified plans for the loopback end-to-end tests (no planner needed, separation independent of
timing: every drone flies a small loop in its own strip, far from the others)."""

from __future__ import annotations

import math

import numpy as np

from gcs_planner.geo import Origin
from gcs_planner.planning.trajectories import DroneTrajectory, Metrics, Plan
from gcs_planner.planning.verify import verify_plan
from gcs_planner.world.scenario import Limits

ORIGIN = Origin(52.5200, 13.4050, 34.0)
LIMITS = Limits(altitude_min_m=20.0, altitude_max_m=50.0, clearance_m=5.0, separation_m=5.0, deviation_m=3.0,
                max_path_m=2000.0)
STRIP_M = 25.0


def strip_drone(k: int, alt_m: float = 25.0, speed_mps: float = 4.0) -> DroneTrajectory:
    px, py = 10.0 + STRIP_M * k, 0.0
    pts = [(px, py, 0.0), (px, py, alt_m), (px, py + 20.0, alt_m), (px + 8.0, py + 20.0, alt_m),
           (px + 8.0, py + 5.0, alt_m), (px, py, alt_m), (px, py, 0.0)]
    times = [0.0]
    for a, b in zip(pts, pts[1:], strict=False):
        times.append(times[-1] + math.dist(a, b) / speed_mps)
    return DroneTrajectory(k, (px, py), tuple(pts), tuple(times), tuple(None for _ in pts))


def strip_plan(drones: int = 3) -> Plan:
    """`drones` drones, each in its own 25 m strip; verified (metrics.verified True) by the real verifier."""
    plan = Plan(scenario="strips", method="hand", origin=ORIGIN, cell_m=1.0, heights_m=np.zeros((4, 4)),
                limits=LIMITS, speed_mps=5.0, area_m=((-10.0, -10.0), (STRIP_M * drones + 10.0, 40.0)),
                no_fly_zones=(), drones=tuple(strip_drone(k) for k in range(drones)))
    report = verify_plan(plan)
    metrics = Metrics(path_length_m=0.0, smoothness=0.0, coverage_m2=0.0, coverage_fraction=0.0,
                      paper_coverage_m2=0.0, solve_time_s=0.0, iterations=0, verified=report.ok,
                      min_clearance_m=report.min_clearance_m, min_separation_m=report.min_separation_m)
    return plan.with_metrics(metrics)
