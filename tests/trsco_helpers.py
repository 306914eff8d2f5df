"""Synthetic worlds for trsco tests: a given height map (1 m cells) with the paper's limits and given pads."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gcs_planner.planning.trsco.airspace import Airspace, build_airspace
from gcs_planner.world.city import write_heights_csv
from gcs_planner.world.scenario import parse_scenario
from gcs_planner.world.world import World, build_world


def synthetic_world(tmp_path: Path, heights: np.ndarray, drones: int, pads: list[list[float]]) -> World:
    csv = tmp_path / "heights.csv"
    csv.write_text(write_heights_csv(heights))
    scen = parse_scenario({
        "name": "synthetic", "origin": {"lat": 52.5, "lon": 13.4, "alt_amsl_m": 30.0},
        "city": {"heights_csv": str(csv), "cell_m": 1.0}, "area": {"margin_m": 10.0},
        "fleet": {"drones": drones, "waypoints": 10, "speed_mps": 5.0, "pads": pads},
        "limits": {"altitude_min_m": 20.0, "altitude_max_m": 50.0, "clearance_m": 5.0, "separation_m": 5.0,
                   "deviation_m": 3.0, "max_path_m": 2000.0},
    })
    return build_world(scen)


def random_airspace(tmp_path: Path, seed: int, density: float, n: int = 30) -> tuple[np.random.Generator, Airspace]:
    """The airspace of an n x n random city (buildings 10-50 m on `density` of the cells, one pad at (-5, 5)) and
    the generator that made it, for the test's further draws."""
    rng = np.random.default_rng(seed)
    h = np.where(rng.random((n, n)) < density, rng.uniform(10.0, 50.0, (n, n)), 0.0)
    return rng, build_airspace(synthetic_world(tmp_path, h, 1, [[-5.0, 5.0]]))
