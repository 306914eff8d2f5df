"""Allocation around keep-out walls: shares cut along a wall, presets ordered so straight legs avoid keep-out."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
from allocation_helpers import assert_balanced, free_cells

from gcs_planner.world.allocation import WALL_SHARE, Allocation, _hand_over_pockets, allocate
from gcs_planner.world.scenario import parse_scenario
from gcs_planner.world.world import World, build_world

N = 50  # cells of 1 m: the paper's city size, band 20-50 m, clearance 5 m (tall = above 45 m)


def _city(tmp_path: Path, heights: np.ndarray, drones: int) -> World:
    """A hand-made city (heights[i, j], x index i) in the paper class, default pads."""
    rows = [",".join(f"{heights[i, j]:g}" for i in range(N)) for j in range(N)]  # CSV row j = y index j
    (tmp_path / "h.csv").write_text("\n".join(rows) + "\n")
    data = {
        "name": "walls",
        "origin": {"lat": 52.52, "lon": 13.405, "alt_amsl_m": 34.0},
        "city": {"cell_m": 1.0, "heights_csv": "h.csv"},
        "area": {"margin_m": 10.0},
        "fleet": {"drones": drones, "waypoints": 40, "speed_mps": 5.0},
        "limits": {"altitude_min_m": 20.0, "altitude_max_m": 50.0, "clearance_m": 5.0, "separation_m": 5.0,
                   "deviation_m": 3.0, "max_path_m": 2000.0},
        "camera": {"fov_deg": 20.0},
    }
    return build_world(parse_scenario(data, tmp_path))


def _wall_across(tmp_path: Path, drones: int) -> tuple[World, Allocation]:
    """A 50 m tall wall across the whole city at y 24..26 (keep-out), allocated and checked."""
    h = np.zeros((N, N))
    h[:, 24:26] = 50.0
    world = _city(tmp_path, h, drones)
    alloc = allocate(world)
    _check(world, alloc)
    return world, alloc


def _check(world: World, alloc) -> None:
    """Every street cell in exactly one share, shares balanced (`assert_balanced`), presets flyable and clear of
    keep-out."""
    owner = np.full(world.street_mask.shape, -1)
    for task in alloc.tasks:
        for i, j in task.share_cells:
            assert world.street_mask[i, j] and owner[i, j] == -1
            owner[i, j] = task.id
        p = np.asarray(task.presets_m)
        assert len(p) == world.scenario.fleet.waypoints
        assert world.flyable_mask(p[:, 0], p[:, 1], p[:, 2]).all()
        assert not np.any(shapely.intersects_xy(world.forbidden, p[:, 0], p[:, 1]))
        assert task.pad_m == world.pads_m[task.id]
    assert np.all((owner >= 0) == world.street_mask)
    assert_balanced(world, alloc)


def _blocked_legs(world: World, task, pads: bool = True) -> int:
    """Straight legs of the reference (pad -> presets in order -> pad) that cross keep-out (pads=False: only the
    legs between presets)."""
    xy = [(p[0], p[1]) for p in task.presets_m]
    if pads:
        xy = [task.pad_m, *xy, task.pad_m]
    legs = shapely.linestrings([[a, b] for a, b in zip(xy[:-1], xy[1:], strict=True) if a != b])
    return int(np.sum(shapely.intersects(world.forbidden, legs)))


def test_shares_are_cut_along_a_wall_across_the_city(tmp_path: Path) -> None:
    # a 50 m tall wall across the whole city at y 24..26: the plain cut (across x, the square's first side)
    # would give both drones presets north and south of it, each crossing the wall on every lane
    world, alloc = _wall_across(tmp_path, 2)
    for task in alloc.tasks:
        ys = np.array([p[1] for p in task.presets_m])
        assert np.all(ys < 24) or np.all(ys > 26), f"drone {task.id} has presets on both sides of the wall"
        cells = np.asarray(task.share_cells)
        assert np.all(cells[:, 1] < 24) or np.all(cells[:, 1] >= 26)
        assert _blocked_legs(world, task, pads=False) == 0  # (the default pads sit at the wall's ends)


def test_shares_are_cut_along_walls_with_more_drones(tmp_path: Path) -> None:
    # the same wall, 6 drones: three shares south of it, three north, none straddling it (cutting across x
    # first, as the plain bisection does, leaves 3 drones per half and one pair of them across the wall)
    _, alloc = _wall_across(tmp_path, 6)
    for task in alloc.tasks:
        cells = np.asarray(task.share_cells)
        assert np.all(cells[:, 1] < 24) or np.all(cells[:, 1] >= 26), task.id


def test_one_share_across_a_wall_crosses_it_at_most_twice(tmp_path: Path) -> None:
    # one drone, a tall wall along y through the middle (x 24..26, y 5..45): the lanes (along x) all cross it.
    # Run by run, the sweep covers one side, crosses once (or around an end of the wall) and covers the other.
    h = np.zeros((N, N))
    h[24:26, 5:45] = 50.0
    world = _city(tmp_path, h, 1)
    alloc = allocate(world)
    _check(world, alloc)
    (task,) = alloc.tasks
    assert _blocked_legs(world, task) <= 2
    xs = np.array([p[0] for p in task.presets_m])
    side = xs > 25
    assert int(np.sum(side[1:] != side[:-1])) <= 2  # switches sides at most twice


def test_no_wall_keeps_the_plain_sweep(tmp_path: Path) -> None:
    # low buildings only (no keep-out): nothing to avoid, the boustrophedon is kept as it was
    h = np.zeros((N, N))
    h[10:14, 10:14] = 20.0
    h[30:36, 28:33] = 30.0
    world = _city(tmp_path, h, 3)
    assert world.forbidden.is_empty
    alloc = allocate(world)
    _check(world, alloc)
    for task in alloc.tasks:
        assert _blocked_legs(world, task) == 0


@pytest.mark.parametrize("drones", [5, 10])
def test_paper_class_keeps_the_partition_properties(drones: int) -> None:
    from gcs_planner.planning.bench import paper_scenario

    for seed in (0, 16):
        world = build_world(paper_scenario(drones, seed))
        alloc = allocate(world)
        owner = np.full(world.street_mask.shape, -1)
        for task in alloc.tasks:
            c = np.asarray(task.share_cells)
            assert np.all(owner[c[:, 0], c[:, 1]] == -1)
            owner[c[:, 0], c[:, 1]] = task.id
            p = np.asarray(task.presets_m)
            assert len(p) >= 1 and world.flyable_mask(p[:, 0], p[:, 1], p[:, 2]).all()
        assert np.all((owner >= 0) == world.street_mask)
        assert_balanced(world, alloc)


def _owner(groups: list[np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    owner = np.full(shape, -1)
    for k, g in enumerate(groups):
        owner[g[:, 0], g[:, 1]] = k
    return owner


def test_a_pocket_beyond_a_wall_goes_to_the_share_across_it() -> None:
    # share 0: x 0..4 and two cells at x 6 beyond a keep-out wall at x 5 (all street); share 1: x 6..9 but those
    # two. Share 0's drone would fly round the wall to its two cells; share 1's reaches them without crossing it.
    cells = np.argwhere(np.ones((10, 10), bool))
    pocket = (cells[:, 0] == 6) & (cells[:, 1] < 2)
    groups = [cells[(cells[:, 0] <= 5) | pocket], cells[(cells[:, 0] > 5) & ~pocket]]
    passable = np.ones((10, 10), bool)
    passable[5, :] = False
    out = _owner(_hand_over_pockets(groups, passable), (10, 10))
    assert np.all(out[6:, :] == 1) and np.all(out[:6, :] == 0)


def test_walled_in_and_large_pockets_stay() -> None:
    cells = np.argwhere(np.ones((12, 12), bool))
    passable = np.ones((12, 12), bool)
    passable[6, :] = False  # a wall at x 6
    passable[1:4, 1:4] = False  # a ring of keep-out round cell (2, 2)
    passable[2, 2] = True
    big = (cells[:, 0] >= 7) & (cells[:, 1] < 6)  # 30 cells beyond the wall: more than WALL_SHARE of share 0
    groups = [cells[(cells[:, 0] <= 6) | big], cells[(cells[:, 0] > 6) & ~big]]
    assert 30 > WALL_SHARE * len(groups[0])
    out = _owner(_hand_over_pockets(groups, passable), (12, 12))
    assert out[2, 2] == 0  # the ringed cell touches no other share's passable cell: it stays
    assert np.all(out[7:, :6] == 0) and np.all(out[7:, 6:] == 1)  # the large pocket stays too


def test_a_courtyard_walled_in_by_keep_out_gets_no_preset(tmp_path: Path) -> None:
    # a closed ring of 50 m buildings (keep-out) round a 20 x 20 m courtyard: flyable spots inside (more than
    # clearance_m from the ring), but no way in. The presets are all outside, where the drone can reach them.
    h = np.zeros((N, N))
    h[14:38, 14:38] = 50.0
    h[16:36, 16:36] = 0.0
    world = _city(tmp_path, h, 1)
    inside = np.array([[26.0, 26.0]])
    assert world.flyable_mask(inside[:, 0], inside[:, 1], np.array([30.0])).all()
    alloc = allocate(world)
    _check(world, alloc)
    (task,) = alloc.tasks
    p = np.asarray(task.presets_m)
    assert not np.any((p[:, 0] > 16) & (p[:, 0] < 36) & (p[:, 1] > 16) & (p[:, 1] < 36))


def test_streets_among_tall_pillars_weigh_less_so_flyable_work_is_shared(tmp_path: Path) -> None:
    # 50 m pillars every 6 m over the west half: its streets are keep-out (seen only from beside them). Split by
    # street cells, the west drone would get almost nothing it can fly over; weighted, both get flyable work.
    h = np.zeros((N, N))
    h[0:24:6, 0:N:6] = 50.0
    world = _city(tmp_path, h, 2)
    alloc = allocate(world)
    _check(world, alloc)
    free = [int(free_cells(world, task.share_cells).sum()) for task in alloc.tasks]
    west_streets = world.street_mask[:25].sum()
    assert np.mean(shapely.intersects_xy(world.forbidden, *((np.argwhere(world.street_mask[:25]) + 0.5).T))) > 0.8
    assert min(free) >= 0.5 * max(free), (free, west_streets)
