"""Screening allocation: a partition of the street cells, balanced, with flyable presets and pad-to-pad flights."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
import shapely
from allocation_helpers import assert_balanced

from gcs_planner.errors import PlanningError
from gcs_planner.world.allocation import _sweep_polyline, allocate, reference_flight
from gcs_planner.world.scenario import parse_scenario
from gcs_planner.world.world import World, build_world

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def _world(name: str, **changes: dict) -> World:
    data = tomllib.loads((MISSIONS / f"{name}.toml").read_text())
    for section, values in changes.items():
        if section == "no_fly_zones":
            data["no_fly_zones"] = values
        else:
            data.setdefault(section, {}).update(values)
    return build_world(parse_scenario(data))


def _check_partition(world: World, alloc) -> None:
    owner = np.full(world.street_mask.shape, -1)
    for task in alloc.tasks:
        for i, j in task.share_cells:
            assert world.street_mask[i, j], f"cell {(i, j)} of drone {task.id} is a building"
            assert owner[i, j] == -1, f"cell {(i, j)} assigned twice"
            owner[i, j] = task.id
    assert np.all((owner >= 0) == world.street_mask), "some street cell is unassigned"
    assert alloc.street_cells == int(world.street_mask.sum())


@pytest.mark.parametrize("name", ["paper-5", "paper-10", "city-20"])
def test_allocation_partitions_streets_and_presets_are_flyable(name: str) -> None:
    world = _world(name)
    alloc = allocate(world)
    assert [t.id for t in alloc.tasks] == list(range(world.scenario.fleet.drones))
    _check_partition(world, alloc)
    assert_balanced(world, alloc)
    for task in alloc.tasks:
        assert task.pad_m == world.pads_m[task.id]
        p = np.asarray(task.presets_m)
        assert len(p) == world.scenario.fleet.waypoints
        assert world.flyable_mask(p[:, 0], p[:, 1], p[:, 2]).all()
        assert not np.any(shapely.intersects_xy(world.forbidden, p[:, 0], p[:, 1])) if not world.forbidden.is_empty \
            else True
        # presets lie over the drone's own share (its bounding box; lanes may cross roofs)
        cells = np.asarray(task.share_cells)
        c = world.city.cell_m
        centres = (cells + 0.5) * c
        assert np.all(p[:, :2] >= centres.min(axis=0) - c) and np.all(p[:, :2] <= centres.max(axis=0) + c)
        # lanes are spaced for the camera footprint at the sweep layer
        assert task.lane_spacing_m == pytest.approx(
            max(2 * task.layer_z_m * math.tan(math.radians(world.scenario.fov_deg) / 2), c))


def test_neighbours_get_different_layers_when_there_is_room() -> None:
    world = _world("paper-10")
    alloc = allocate(world)
    layers = {t.layer_z_m for t in alloc.tasks}
    assert len(layers) == 3 and min(layers) >= world.altitude_min_m


def test_pedestrian_weighting_keeps_partition_and_changes_shares() -> None:
    world = _world("paper-5")
    plain = allocate(world)
    weighted = allocate(world, pedestrian_seed=4)
    _check_partition(world, weighted)
    assert [len(t.share_cells) for t in weighted.tasks] != [len(t.share_cells) for t in plain.tasks]


def test_presets_avoid_no_fly_zone() -> None:
    zone = [[5.0, 5.0], [45.0, 5.0], [45.0, 20.0], [5.0, 20.0]]
    world = _world("paper-5", no_fly_zones=[{"polygon": zone}])
    alloc = allocate(world)
    _check_partition(world, alloc)  # cells under the zone are still assigned (screened from its edge)
    poly = shapely.Polygon(zone)
    for task in alloc.tasks:
        for x, y, _ in task.presets_m:
            assert not poly.contains(shapely.Point(x, y))


def _assert_presets_flyable(world: World, alloc) -> None:
    for task in alloc.tasks:
        p = np.asarray(task.presets_m)
        assert len(p) >= 1, f"drone {task.id} has no preset"
        assert world.flyable_mask(p[:, 0], p[:, 1], p[:, 2]).all()
        if not world.forbidden.is_empty:
            assert not np.any(shapely.intersects_xy(world.forbidden, p[:, 0], p[:, 1]))


def test_share_under_a_no_fly_zone_is_re_split_with_a_neighbour() -> None:
    # the plain bisection of paper-5 gives one share the block of cells i 19..49, j 17..33: a zone over it
    # leaves that share nothing to screen from; it is merged with a neighbour and the pair is split again
    zone = [[19.0, 17.0], [50.0, 17.0], [50.0, 34.0], [19.0, 34.0]]
    world = _world("paper-5", no_fly_zones=[{"polygon": zone}])
    alloc = allocate(world)
    _check_partition(world, alloc)
    _assert_presets_flyable(world, alloc)
    poly = shapely.Polygon(zone)
    for task in alloc.tasks:  # every share now holds street cells outside the zone
        centres = (np.asarray(task.share_cells) + 0.5) * world.city.cell_m
        assert not np.all(shapely.intersects_xy(poly, centres[:, 0], centres[:, 1])), task.id


def test_share_whose_lanes_all_cross_keep_out_gets_presets_on_its_flyable_cells() -> None:
    # paper class, 50 drones, seed 14: one share's sweep lanes (at its layer's lane spacing) all run through
    # keep-out although the share has flyable cells; it used to fail the whole fleet plan
    from gcs_planner.planning.bench import paper_scenario

    world = build_world(paper_scenario(50, 14))
    alloc = allocate(world)
    _check_partition(world, alloc)
    _assert_presets_flyable(world, alloc)
    assert sum(len(t.presets_m) == world.scenario.fleet.waypoints for t in alloc.tasks) >= 45


def test_share_without_flyable_preset_is_refused() -> None:
    zone = [[-10.0, -10.0], [60.0, -10.0], [60.0, 60.0], [-10.0, 60.0]]  # the whole area
    world = _world("paper-5", fleet={"pads": [[-9.5, -9.5], [-9.5, 0.0], [-9.5, 10.0], [-9.5, 20.0], [-9.5, 30.0]]})
    world = World(world.scenario, world.city, world.pads_m, world.tall_mask, world.keepout_mask, world.keepout,
                  shapely.Polygon(zone), shapely.Polygon(zone))
    with pytest.raises(PlanningError, match="no flyable preset"):
        allocate(world)


def test_reference_flight_is_pad_to_pad_at_fleet_speed() -> None:
    world = _world("paper-5")
    task = allocate(world).tasks[2]
    f = reference_flight(world, task, start_time_s=3.0)
    w = np.asarray(f.waypoints_m)
    assert tuple(w[0]) == (*task.pad_m, 0.0) and tuple(w[-1]) == (*task.pad_m, 0.0)
    assert w[1, :2].tolist() == list(task.pad_m) and w[1, 2] == task.presets_m[0][2]  # vertical climb
    assert f.presets_m[:2] == (None, None) and f.presets_m[-2:] == (None, None)
    assert f.presets_m[2:-2] == tuple((p[0], p[1]) for p in task.presets_m)
    assert f.times_s[0] == 3.0
    speed = np.linalg.norm(np.diff(w, axis=0), axis=1) / np.diff(f.times_s)
    assert speed == pytest.approx(world.scenario.fleet.speed_mps)
    from gcs_planner.world.allocation import reference_length_m
    assert reference_length_m(task) == pytest.approx(float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum()))


def test_presets_are_picked_by_arc_length_as_the_greedy_rule_says() -> None:
    from gcs_planner.world.allocation import _pick_by_arc

    def greedy(a: np.ndarray, count: int) -> list[int]:  # the rule, one target at a time
        out, pos = [], 0
        for k, t in enumerate(np.linspace(a[0], a[-1], count)):
            hi = len(a) - (count - k)
            m = pos + int(np.argmin(np.abs(a[pos:hi + 1] - t)))
            out.append(m)
            pos = m + 1
        return out

    rng = np.random.default_rng(4)
    for _ in range(3000):
        n = int(rng.integers(3, 40))
        a = np.unique(np.round(rng.uniform(0.0, 20.0, n) * 2.0) / 2.0)  # candidates 0.5 m apart: ties between two
        if len(a) < 3:
            continue
        count = int(rng.integers(2, len(a)))
        assert _pick_by_arc(a, count).tolist() == greedy(a, count)


def test_the_sweep_starts_and_ends_at_the_lane_ends_nearest_the_pad() -> None:
    # a 20 x 8 cell share, two lanes along x: flown from x = 0.5 it starts and ends at the west side; with the
    # pad east of the share it is flown from the east side (both pad legs ~6 m instead of ~25 m)
    world = _world("paper-5")
    c = world.city.cell_m
    cells = np.argwhere(np.ones((20, 8), bool))
    plain = _sweep_polyline(world, cells, 4.0 * c)
    assert plain[0, 0] == plain[-1, 0] == 0.5 * c
    east = _sweep_polyline(world, cells, 4.0 * c, pad=(25.0 * c, 4.0 * c))
    assert east[0, 0] == east[-1, 0] == 19.5 * c
    assert sorted(map(tuple, east.tolist())) == sorted(map(tuple, plain.tolist()))  # the same lanes


def test_two_drones_trading_shares_keep_their_pads_and_get_the_other_share_swept_from_their_pad() -> None:
    from gcs_planner.planning.bench import paper_scenario
    from gcs_planner.world.allocation import swap_shares

    world = build_world(paper_scenario(5, 0))
    alloc = allocate(world)
    traded = swap_shares(world, alloc, 0, 3)
    assert traded is not None
    for k, other in ((0, 3), (3, 0)):
        t, src = traded.tasks[k], alloc.tasks[other]
        assert t.id == k and t.pad_m == alloc.tasks[k].pad_m == world.pads_m[k]
        assert t.share_cells == src.share_cells and t.layer_z_m == src.layer_z_m
        assert len(t.presets_m) == len(src.presets_m)
        assert t.presets_m != src.presets_m  # made again for the new pad (sweep start, order of its runs)
        centres = np.array(src.share_cells, float) + 0.5  # 1 m cells
        for p in t.presets_m:  # on the share's lanes: within a lane spacing of one of its cells
            assert np.min(np.hypot(*(centres - p[:2]).T)) <= t.lane_spacing_m + 1.0
    assert all(traded.tasks[k] == alloc.tasks[k] for k in (1, 2, 4))
    back = swap_shares(world, traded, 0, 3)
    assert back is not None and back.tasks == alloc.tasks  # trading back restores the allocation
    from dataclasses import replace
    assert swap_shares(world, replace(alloc, context=None), 0, 3) is None  # nothing to make presets with


def test_small_fleet_assignment_is_the_optimal_one() -> None:
    """Fleets up to 7 try every drone-to-share assignment (no scipy.optimize import on the CLI's path): the same
    cost as scipy's linear_sum_assignment, square or with spare shares; larger fleets use scipy."""
    import math as _math

    import numpy as _np
    from scipy.optimize import linear_sum_assignment

    from gcs_planner.world.allocation import BRUTE_FORCE_ASSIGNMENTS, _assignment

    rng = _np.random.default_rng(11)
    for n, m in ((1, 1), (3, 3), (5, 5), (4, 6), (7, 7), (9, 9)):
        for _ in range(20):
            cost = rng.uniform(0.0, 100.0, (n, m))
            got = _assignment(cost)
            assert len(set(got.tolist())) == n and all(0 <= c < m for c in got)
            rows, cols = linear_sum_assignment(cost)
            assert cost[_np.arange(n), got].sum() == _np.float64(cost[rows, cols].sum()) or _math.isclose(
                cost[_np.arange(n), got].sum(), cost[rows, cols].sum(), rel_tol=1e-12)
    assert _math.perm(9, 9) > BRUTE_FORCE_ASSIGNMENTS  # the 9-drone case above went to scipy
