"""The paper methods on the foundation's real World and Allocation of a tiny scenario, and the README table."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from gcs_planner.planning.paper import plan_enhanced, plan_original, plan_scs
from gcs_planner.world.scenario import parse_scenario

TINY = {
    "name": "tiny",
    "origin": {"lat": 52.52, "lon": 13.405, "alt_amsl_m": 34.0},
    "city": {"size_cells": 16, "cell_m": 1.0, "density": 0.2, "height_min_m": 10.0, "height_max_m": 30.0,
             "footprint_min_cells": 2, "footprint_max_cells": 3, "seed": 3},
    "area": {"margin_m": 10.0},
    "fleet": {"drones": 2, "waypoints": 8, "speed_mps": 5.0},
    "limits": {"altitude_min_m": 20.0, "altitude_max_m": 50.0, "clearance_m": 5.0, "separation_m": 5.0,
               "deviation_m": 3.0, "max_path_m": 2000.0},
}

TINY_TOML = """name = "tiny"
[origin]
lat = 52.52
lon = 13.405
alt_amsl_m = 34.0
[city]
size_cells = 16
cell_m = 1.0
density = 0.2
height_min_m = 10.0
height_max_m = 30.0
footprint_min_cells = 2
footprint_max_cells = 3
seed = 3
[fleet]
drones = 2
waypoints = 8
speed_mps = 5.0
[limits]
altitude_min_m = 20.0
altitude_max_m = 50.0
clearance_m = 5.0
separation_m = 5.0
deviation_m = 3.0
max_path_m = 2000.0
"""


@pytest.fixture(scope="module")
def world_and_allocation():
    from gcs_planner.world.allocation import allocate
    from gcs_planner.world.world import build_world

    world = build_world(parse_scenario(TINY))
    return world, allocate(world)


@pytest.mark.parametrize("method", [plan_enhanced, plan_original, plan_scs], ids=lambda f: f.__name__)
def test_methods_on_the_real_world(world_and_allocation, method):
    from gcs_planner.world.allocation import reference_flight

    world, allocation = world_and_allocation
    result = method(world, allocation)
    assert result.status in {"converged", "max_iterations", "infeasible", "solver_failed"}
    assert len(result.drones) == len(allocation.tasks) == 2
    assert len(result.iteration_times_s) == result.iterations >= 1
    for task, drone in zip(allocation.tasks, result.drones, strict=True):
        ref = reference_flight(world, task)
        assert drone.id == task.id and drone.pad_m == task.pad_m
        assert len(drone.waypoints_m) == len(ref.waypoints_m) == len(task.presets_m) + 4
        assert drone.waypoints_m[0] == (*task.pad_m, 0.0) and drone.waypoints_m[-1] == (*task.pad_m, 0.0)
        assert drone.times_s[0] == 0.0
        for a, b, ta, tb in zip(drone.waypoints_m, drone.waypoints_m[1:], drone.times_s, drone.times_s[1:],
                                strict=False):
            assert math.dist(a, b) <= world.scenario.fleet.speed_mps * (tb - ta) + 1e-9


def test_table_runs_through_plan_scenario_and_renders(tmp_path: Path):
    pytest.importorskip("gcs_planner.planning.service")
    from gcs_planner.planning.paper.table import PAPER_METHODS, render_markdown, run_table

    path = tmp_path / "tiny.toml"
    path.write_text(TINY_TOML, encoding="utf-8")
    rows = run_table([path], PAPER_METHODS)
    assert [r.method for r in rows] == list(PAPER_METHODS)
    for r in rows:
        assert r.error == "", r.error
        assert r.scenario == "tiny" and r.drones == 2
        assert r.path_length_m > 0 and r.iterations >= 1 and r.total_time_s > 0
        assert 0 < r.time_per_iteration_s <= r.total_time_s
        assert 0.0 <= r.coverage_fraction <= 1.0
        assert r.verified == (r.violations == 0)
    text = render_markdown(rows)
    lines = text.strip().splitlines()
    assert len(lines) == 2 + len(rows)
    assert "paper_coverage_m2" in lines[0] and "verified" in lines[0]
    assert all(line.startswith("| tiny | paper-") for line in lines[2:])


def test_breakdown_splits_iteration_time(tmp_path: Path):
    from gcs_planner.planning.paper.table import render_breakdown, run_breakdown

    path = tmp_path / "tiny.toml"
    path.write_text(TINY_TOML, encoding="utf-8")
    rows = run_breakdown([path], ["paper-original"])
    assert len(rows) == 1
    r = rows[0]
    assert r.iterations >= 1 and r.total_s > 0
    assert 0 < r.build_s + r.compile_s + r.solver_s <= r.total_s * 1.05
    assert "| tiny | paper-original |" in render_breakdown(rows)
