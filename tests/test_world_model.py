"""World model: heights orientation, clearance floor, flyable airspace, keep-out, default pads, generator."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from gcs_planner.errors import ScenarioError
from gcs_planner.world.city import generate_city
from gcs_planner.world.scenario import CitySpec, parse_scenario
from gcs_planner.world.world import build_world

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def _base() -> dict:
    return tomllib.loads((MISSIONS / "paper-5.toml").read_text())


def _csv_world(tmp_path: Path, rows: list[list[float]], **fleet) -> object:
    """A world from a heights CSV (row j = y index j, row 0 south; column i = x index i)."""
    csv = tmp_path / "city.csv"
    csv.write_text("\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    data = _base()
    data["city"] = {"heights_csv": str(csv), "cell_m": 2.0}
    data["fleet"].update(fleet or {"drones": 2})
    return build_world(parse_scenario(data))


# 8 x 8 cells of 2 m, asymmetric: one 30 m building at x index 4, y index 1 (south-east), one 48 m tower at
# i=0, j=7 (north-west corner, x in [0, 2), y in [14, 16)).
ROWS = [[0.0] * 8 for _ in range(8)]
ROWS[1][4] = 30.0  # row j=1, column i=4
ROWS[7][0] = 48.0  # row j=7 (north), column i=0 (west)


def test_heights_orientation_and_floor_are_not_transposed(tmp_path: Path) -> None:
    w = _csv_world(tmp_path, ROWS)
    assert w.city.heights_m[4, 1] == 30.0 and w.city.heights_m[1, 4] == 0.0
    # over the roof of cell (4, 1): x in [8, 10), y in [2, 4): floor = roof + clearance
    assert w.clearance_floor_m(9.0, 3.0) == pytest.approx(35.0)
    assert w.clearance_floor_m(3.0, 9.0) == pytest.approx(0.0)  # the transposed point is open ground
    # 3 m west of the building's west face (x = 8): d = 3, floor = 30 + sqrt(25 - 9) = 34
    assert w.clearance_floor_m(5.0, 3.0) == pytest.approx(34.0)
    # diagonal from the corner (8, 2): d = 5 exactly -> no constraint
    assert w.clearance_floor_m(8.0 - 3.0, 2.0 - 4.0) == pytest.approx(0.0)
    arr = w.clearance_floor_m(np.array([9.0, 5.0]), np.array([3.0, 3.0]))
    assert arr == pytest.approx([35.0, 34.0])


def test_min_safe_z_flyable_and_keepout(tmp_path: Path) -> None:
    w = _csv_world(tmp_path, ROWS)
    assert w.min_safe_z_m(9.0, 3.0) == pytest.approx(35.0)
    assert w.min_safe_z_m(3.0, 3.0) == pytest.approx(20.0)  # open: the band's bottom
    assert math.isinf(w.min_safe_z_m(1.0, 15.0))  # over the 48 m tower: 53 m > 50 m
    assert w.is_flyable(9.0, 3.0, 35.5) and not w.is_flyable(9.0, 3.0, 34.0)
    assert not w.is_flyable(3.0, 3.0, 55.0) and not w.is_flyable(3.0, 3.0, 19.0)
    assert not w.is_flyable(-50.0, 3.0, 30.0)  # outside the area
    assert w.tall_mask[0, 7] and not w.tall_mask[7, 0] and not w.tall_mask[4, 1]
    assert w.in_keepout(1.0, 15.0) and w.in_keepout(1.0, 14.0 - 4.9)  # 4.9 m south of the tower
    assert not w.in_keepout(1.0, 14.0 - 5.1) and not w.in_keepout(9.0, 3.0)
    assert w.keepout_mask[0, 7] and w.keepout_mask[0, 5] and not w.keepout_mask[0, 3]
    assert not w.keepout_mask[7, 0] and not w.keepout_mask[4, 1]
    xs, ys, zs = np.array([9.0, 9.0, 3.0]), np.array([3.0, 3.0, 3.0]), np.array([35.5, 34.0, 25.0])
    assert w.flyable_mask(xs, ys, zs).tolist() == [True, False, True]


def test_no_fly_zone_is_not_flyable() -> None:
    data = _base()
    data["no_fly_zones"] = [{"polygon": [[10.0, 10.0], [20.0, 10.0], [20.0, 20.0], [10.0, 20.0]]}]
    w = build_world(parse_scenario(data))
    assert w.in_no_fly(15.0, 15.0) and not w.in_no_fly(25.0, 15.0)
    assert not w.is_flyable(15.0, 15.0, 49.9)
    assert w.forbidden.contains(__import__("shapely").Point(15.0, 15.0))


@pytest.mark.parametrize("name", ["paper-5", "paper-10", "city-20"])
def test_default_pads_are_safe_and_spaced(name: str) -> None:
    w = build_world(parse_scenario(tomllib.loads((MISSIONS / f"{name}.toml").read_text())))
    s = w.scenario
    assert len(w.pads_m) == s.fleet.drones
    pads = np.asarray(w.pads_m)
    (x0, y0), (x1, y1) = s.area_m
    assert np.all((pads[:, 0] >= x0) & (pads[:, 0] <= x1) & (pads[:, 1] >= y0) & (pads[:, 1] <= y1))
    size = s.city.size_m
    in_city = (pads[:, 0] > 0) & (pads[:, 0] < size) & (pads[:, 1] > 0) & (pads[:, 1] < size)
    assert not in_city.any()  # pads are in the open margin
    d = np.linalg.norm(pads[:, None] - pads[None], axis=2) + np.eye(len(pads)) * 1e9
    assert d.min() >= s.limits.separation_m + 1.0 - 1e-9
    # a pad's whole column is at least clearance from buildings: the floor at the pad is 0
    assert np.all(w.clearance_floor_m(pads[:, 0], pads[:, 1]) == 0.0)


def test_default_pads_do_not_fit() -> None:
    data = _base()
    data["area"] = {"margin_m": 0.0}
    with pytest.raises(ScenarioError, match="area.margin_m"):
        build_world(parse_scenario(data))
    data = _base()
    data["fleet"]["drones"] = 60  # 240 m ring holds at most 40 pads 6 m apart
    with pytest.raises(ScenarioError, match="fleet.drones"):
        build_world(parse_scenario(data))


def test_given_pads_checked_against_buildings(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"fleet\.pads\[0\].*clearance_m"):
        _csv_world(tmp_path, ROWS, drones=2, pads=[[9.0, 3.0], [-5.0, -5.0]])
    w = _csv_world(tmp_path, ROWS, drones=2, pads=[[-5.0, -5.0], [20.0, -8.0]])
    assert w.pads_m == ((-5.0, -5.0), (20.0, -8.0))


@pytest.mark.parametrize("seed", [0, 1, 7])
@pytest.mark.parametrize("density", [0.1, 0.25, 0.4])
def test_generator_density_and_heights(seed: int, density: float) -> None:
    spec = CitySpec(size_cells=50, cell_m=1.0, density=density, height_min_m=10.0, height_max_m=50.0, seed=seed)
    city = generate_city(spec)
    built = float((city.heights_m > 0).mean())
    assert abs(built - density) <= 0.03
    h = city.heights_m[city.heights_m > 0]
    assert h.min() >= 10.0 and h.max() <= 50.0
    again = generate_city(spec)
    assert np.array_equal(city.heights_m, again.heights_m)  # deterministic per seed


@pytest.mark.parametrize(
    ("mutate", "key"),
    [
        (lambda d: d["city"].update(footprint_min_cells=5, footprint_max_cells=3), "city.footprint_min_cells"),
        (lambda d: d["limits"].update(altitude_max_m=20.0), "limits.altitude_min_m"),
        (lambda d: d["fleet"].update(pads=[[-5.0, -5.0], [5.0, -5.0]]), "fleet.pads"),
        (lambda d: d["fleet"].update(speed_mps=0), "fleet.speed_mps"),
        (lambda d: d["camera"].update(fov_deg=180), "camera.fov_deg"),
        (lambda d: d["city"].update(height_min_m=60.0), "city.height_min_m"),
        (lambda d: d["area"].update(margin_m=-1.0), "area.margin_m"),
    ],
)
def test_more_malformed_scenarios_name_the_key(mutate, key: str) -> None:
    data = _base()
    mutate(data)
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        parse_scenario(data)


def test_heights_csv_errors(tmp_path: Path) -> None:
    data = _base()
    bad = tmp_path / "bad.csv"
    bad.write_text("0,0\n0\n")
    data["city"] = {"heights_csv": str(bad), "cell_m": 1.0}
    with pytest.raises(ScenarioError, match="square"):
        parse_scenario(data)
    data["city"] = {"heights_csv": str(bad), "cell_m": 1.0, "density": 0.2}
    with pytest.raises(ScenarioError, match="city.density"):
        parse_scenario(data)


def test_the_exact_floor_from_building_boxes_equals_the_cell_by_cell_maximum() -> None:
    from gcs_planner.world.floors import boxes_floor, building_boxes

    rng = np.random.default_rng(5)
    heights = np.zeros((12, 10))
    for _ in range(9):  # rectangular buildings, some overlapping (cells of two heights side by side)
        i, j, w, d = rng.integers(0, 10), rng.integers(0, 8), rng.integers(1, 4), rng.integers(1, 4)
        heights[i:i + w, j:j + d] = float(rng.integers(10, 50))
    c, cell = 5.0, 2.0
    x, y = rng.uniform(-8.0, 32.0, 400), rng.uniform(-8.0, 28.0, 400)
    x[:20], y[:20] = 4.0, rng.uniform(0.0, 20.0, 20)  # on a cell boundary line
    x[20:30], y[20:30] = 6.0, 8.0  # on a cell corner
    ii, jj = np.nonzero(heights)
    dx = np.maximum(np.maximum(ii[None, :] * cell - x[:, None], x[:, None] - (ii[None, :] + 1) * cell), 0.0)
    dy = np.maximum(np.maximum(jj[None, :] * cell - y[:, None], y[:, None] - (jj[None, :] + 1) * cell), 0.0)
    d2 = dx * dx + dy * dy
    want = np.where(d2 < c * c, heights[ii, jj][None, :] + np.sqrt(np.maximum(c * c - d2, 0.0)), 0.0).max(axis=1)
    lo, hi = building_boxes(heights, cell)
    assert len(lo) < len(ii)  # cells merged into fewer boxes
    np.testing.assert_array_equal(boxes_floor(lo, hi, c, x, y), want)
    assert (want > 0).sum() > 100 and (want == 0).sum() > 20
    # no clearance at all: over a roof (its edges included) the roof itself, elsewhere the ground
    over = (d2 <= 0.0)
    roof = np.where(over, heights[ii, jj][None, :], 0.0).max(axis=1)
    np.testing.assert_array_equal(boxes_floor(lo, hi, 0.0, x, y), roof)
    assert (roof > 0).any()
