"""Scenario parser: valid files load, every malformed one is refused naming the key."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from gcs_planner.errors import ScenarioError
from gcs_planner.world.scenario import load_scenario, parse_scenario

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def _base() -> dict:
    return tomllib.loads((MISSIONS / "paper-5.toml").read_text())


@pytest.mark.parametrize("name", ["paper-5", "paper-10", "city-20"])
def test_shipped_scenarios_load(name: str) -> None:
    s = load_scenario(MISSIONS / f"{name}.toml")
    assert s.name == name
    assert s.limits.altitude_min_m < s.limits.altitude_max_m


@pytest.mark.parametrize(
    ("mutate", "key"),
    [
        (lambda d: d.update(bogus=1), "bogus"),
        (lambda d: d["city"].update(colour="red"), "city.colour"),
        (lambda d: d["limits"].update(altitude_min_m=60.0), "limits.altitude_min_m"),
        (lambda d: d["city"].update(density=1.5), "city.density"),
        (lambda d: d["city"].update(density=-0.1), "city.density"),
        (lambda d: d.update(no_fly_zones=[{"polygon": [[0, 0], [1, 1]]}]), "no_fly_zones[0].polygon"),
        (lambda d: d.update(no_fly_zones=[{"polygon": [[60, 60], [80, 80], [80, 60], [60, 80]]}]),
         "no_fly_zones[0].polygon is not a simple polygon"),
        (lambda d: d.update(no_fly_zones=[{"polygon": [[0, 0], [1, 0], [2, 0]]}]),
         "no_fly_zones[0].polygon is not a simple polygon"),
        (lambda d: d["fleet"].update(pads=[[0.0, -5.0]]), "fleet.pads"),
        (lambda d: d["limits"].update(clearance_m=1e5), "limits.clearance_m must be within 0..10000 m"),
        (lambda d: d["limits"].update(altitude_max_m=1e9), "limits.altitude_max_m"),
        (lambda d: d["city"].update(cell_m=1e-9), "city.cell_m must be within 0.001..10000 m"),
        (lambda d: d["fleet"].update(speed_mps=1e4), "fleet.speed_mps must be within"),
        (lambda d: d["origin"].update(alt_amsl_m=1e300), "origin.alt_amsl_m 1e+300 m is outside"),
        (lambda d: d.update(no_fly_zones=[{"polygon": [[0, 0], [1e7, 0], [0, 1]]}]),
         "no_fly_zones[0].polygon[1] (1e+07, 0) is more than 1e+06 m"),
        (lambda d: d["area"].update(margin_m=2e6), "reaches more than 1e+06 m from the origin"),
        (lambda d: d["fleet"].update(drones="five"), "fleet.drones"),
        (lambda d: d["limits"].update(clearance_m=float("nan")), "limits.clearance_m"),
        (lambda d: d["origin"].update(lat=123.0), "origin.lat"),
        (lambda d: d.pop("limits"), "[limits]"),
    ],
)
def test_malformed_scenarios_name_the_key(mutate, key: str) -> None:
    data = _base()
    mutate(data)
    with pytest.raises(ScenarioError, match=re.escape(key)):
        parse_scenario(data)


def test_unreadable_and_invalid_toml(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)
