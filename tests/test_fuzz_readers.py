"""Hostile files: the .plan, .waypoints, fleet.json, scenario and trajectories.json readers raise only
PlannerError subclasses (one clear message), never another exception, whatever the bytes.

Each reader gets (a) random text/bytes, (b) structured mutations of a valid file (a value anywhere in the
document replaced by another JSON/TOML value, a key deleted, a list truncated), (c) a few crafted nasties (deep
nesting, huge integers, NaN tokens). `GCS_FUZZ_EXAMPLES` raises the number of cases per test for a longer run.
"""

from __future__ import annotations

import copy
import json
import os
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from _e2e_plans import strip_plan
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs_planner.errors import PlannerError
from gcs_planner.mission.export import export_plan_dir
from gcs_planner.mission.fleet_file import fleet_from_json, read_fleet
from gcs_planner.mission.qgc_plan import plan_from_json as qgc_from_json
from gcs_planner.mission.qgc_plan import read_qgc_plan_full
from gcs_planner.mission.wpl import read_wpl
from gcs_planner.planning.trajectories import plan_from_json as trajectories_from_json
from gcs_planner.planning.trajectories import read_plan, write_plan
from gcs_planner.world.scenario import load_scenario, parse_scenario

EXAMPLES = int(os.environ.get("GCS_FUZZ_EXAMPLES", "250"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "missions" / "paper-5.toml"


@pytest.fixture(scope="module")
def valid_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A real plan directory (both profiles' files) and the parsed valid documents."""
    d = tmp_path_factory.mktemp("valid")
    plan = strip_plan(2)
    write_plan(d / "trajectories.json", plan)
    export_plan_dir(plan, d, "ardupilot")
    return {
        "dir": d,
        "qgc": json.loads((d / "vehicle-0.plan").read_text()),
        "wpl": (d / "vehicle-0.waypoints").read_text(),
        "fleet": json.loads((d / "fleet.json").read_text()),
        "trajectories": json.loads((d / "trajectories.json").read_text()),
        "scenario": tomllib.loads(SCENARIO.read_text()),
    }


def test_valid_files_are_read(valid_files: dict[str, Any]) -> None:
    """The baseline the mutations start from really is valid (else the fuzz would test nothing)."""
    d = valid_files["dir"]
    missions, _, firmware = read_qgc_plan_full(d / "vehicle-0.plan")
    assert firmware == "ardupilot" and len(missions.mission) > 3
    assert len(read_wpl(valid_files["wpl"])) == len(missions.mission) + 1
    assert len(read_fleet(d / "fleet.json").vehicles) == 2
    assert len(read_plan(d / "trajectories.json").drones) == 2
    assert parse_scenario(valid_files["scenario"], SCENARIO.parent).fleet.drones == 5


# ------------------------------------------------------------------ strategies
_SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([0, -1, 1, 2**31, -(2**31) - 1, 2**63, 10**400, 256, 65536]),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.sampled_from(["", "NaN", "1e999", "Plan", "QGC WPL 110", "ardupilot", "px4"]))
_JSON = st.recursive(_SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                     max_leaves=12)


def _paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (tuple of keys / indexes) into a JSON-like document, the root included."""
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:6]):  # long lists: their first items are representative
            out += _paths(v, prefix + (i,))
    return out


def _mutate(doc: Any, data: st.DataObject, rounds: int) -> Any:
    doc = copy.deepcopy(doc)
    for _ in range(rounds):
        paths = _paths(doc)
        path = data.draw(st.sampled_from(paths))
        action = data.draw(st.sampled_from(["replace", "replace", "delete", "truncate", "wrap"]))
        if not path:
            doc = data.draw(_JSON) if action == "replace" else [doc] if action == "wrap" else doc
            continue
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        last = path[-1]
        if action == "replace":
            parent[last] = data.draw(_JSON)
        elif action == "delete":
            del parent[last]
        elif action == "truncate" and isinstance(parent[last], list | str):
            parent[last] = parent[last][: data.draw(st.integers(0, max(0, len(parent[last]) - 1)))]
        elif action == "wrap":
            parent[last] = [parent[last]]
    return doc


def _only_planner_errors(fn: Callable[[], object]) -> None:
    try:
        fn()
    except PlannerError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg.strip(), f"error message should be one clear line: {msg!r}"
        assert len(msg) < 2000, f"error message too long ({len(msg)} chars)"


def _dumps(doc: Any) -> str:
    return json.dumps(doc, allow_nan=True)


# ------------------------------------------------------------------ .plan
@FUZZ
@given(data=st.data())
def test_qgc_plan_mutations_raise_only_planner_errors(valid_files: dict[str, Any], data: st.DataObject) -> None:
    doc = _mutate(valid_files["qgc"], data, data.draw(st.integers(1, 4)))
    _only_planner_errors(lambda: qgc_from_json(doc))
    if isinstance(doc, dict):  # text form: the reader takes a str starting with '{' as JSON, else as a path
        _only_planner_errors(lambda: read_qgc_plan_full(_dumps(doc)))


@FUZZ
@given(text=st.one_of(st.text(max_size=200), st.binary(max_size=200).map(lambda b: b.decode("latin-1"))))
def test_qgc_plan_random_text(text: str) -> None:
    _only_planner_errors(lambda: read_qgc_plan_full("{" + text))


@FUZZ
@given(raw=st.binary(max_size=300))
def test_qgc_plan_random_file_bytes(tmp_path_factory: pytest.TempPathFactory, raw: bytes) -> None:
    p = tmp_path_factory.getbasetemp() / "random.plan"
    p.write_bytes(raw)
    _only_planner_errors(lambda: read_qgc_plan_full(p))


# ------------------------------------------------------------------ .waypoints
_FIELD_NOISE = st.one_of(st.sampled_from(["nan", "inf", "-inf", "1e400", "", "0x10", "1_0", "١", "99999999999",
                                          "-2147483649", "3.5", "True"]),
                         st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=6))


@FUZZ
@given(data=st.data())
def test_wpl_mutations_raise_only_planner_errors(valid_files: dict[str, Any], data: st.DataObject) -> None:
    lines = valid_files["wpl"].splitlines()
    for _ in range(data.draw(st.integers(1, 4))):
        n = data.draw(st.integers(0, len(lines) - 1))
        action = data.draw(st.sampled_from(["field", "field", "drop_field", "delete_line", "dup_line", "junk"]))
        fields = lines[n].split("\t")
        if action == "field":
            fields[data.draw(st.integers(0, len(fields) - 1))] = data.draw(_FIELD_NOISE)
            lines[n] = "\t".join(fields)
        elif action == "drop_field" and len(fields) > 1:
            del fields[data.draw(st.integers(0, len(fields) - 1))]
            lines[n] = "\t".join(fields)
        elif action == "delete_line" and len(lines) > 1:
            del lines[n]
        elif action == "dup_line":
            lines.insert(n, lines[n])
        elif action == "junk":
            lines[n] = data.draw(st.text(max_size=40))
    _only_planner_errors(lambda: read_wpl("\n".join(lines)))


@FUZZ
@given(text=st.text(max_size=300))
def test_wpl_random_text(text: str) -> None:
    _only_planner_errors(lambda: read_wpl(text))
    _only_planner_errors(lambda: read_wpl("QGC WPL 110\n" + text))


# ------------------------------------------------------------------ fleet.json
@FUZZ
@given(data=st.data())
def test_fleet_json_mutations_raise_only_planner_errors(valid_files: dict[str, Any], data: st.DataObject) -> None:
    doc = _mutate(valid_files["fleet"], data, data.draw(st.integers(1, 4)))
    _only_planner_errors(lambda: fleet_from_json(doc))


# ------------------------------------------------------------------ trajectories.json
@FUZZ
@given(data=st.data())
def test_trajectories_mutations_raise_only_planner_errors(valid_files: dict[str, Any],
                                                          data: st.DataObject) -> None:
    doc = _mutate(valid_files["trajectories"], data, data.draw(st.integers(1, 4)))
    _only_planner_errors(lambda: trajectories_from_json(doc))


@FUZZ
@given(raw=st.binary(max_size=300))
def test_trajectories_random_file_bytes(tmp_path_factory: pytest.TempPathFactory, raw: bytes) -> None:
    p = tmp_path_factory.getbasetemp() / "random-trajectories.json"
    p.write_bytes(raw)
    _only_planner_errors(lambda: read_plan(p))


# ------------------------------------------------------------------ scenario
_TOML_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(2**64), max_value=2**64),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=10),
    st.lists(st.one_of(st.integers(-5, 5), st.floats(allow_nan=True), st.lists(st.floats(), max_size=3)),
             max_size=4),
    st.dictionaries(st.text(max_size=6), st.integers(), max_size=3))


@FUZZ
@given(data=st.data())
def test_scenario_mutations_raise_only_planner_errors(valid_files: dict[str, Any], data: st.DataObject) -> None:
    doc = copy.deepcopy(valid_files["scenario"])
    for _ in range(data.draw(st.integers(1, 4))):
        paths = [p for p in _paths(doc) if p]
        path = data.draw(st.sampled_from(paths))
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        if data.draw(st.booleans()):
            parent[path[-1]] = data.draw(_TOML_VALUES)
        else:
            del parent[path[-1]]
    if data.draw(st.booleans()):
        doc[data.draw(st.sampled_from(["no_fly_zones", "city", "fleet", "limits", "extra"]))] = data.draw(_TOML_VALUES)
    _only_planner_errors(lambda: parse_scenario(doc, SCENARIO.parent))


@FUZZ
@given(raw=st.binary(max_size=300))
def test_scenario_random_file_bytes(tmp_path_factory: pytest.TempPathFactory, raw: bytes) -> None:
    p = tmp_path_factory.getbasetemp() / "random.toml"
    p.write_bytes(raw)
    _only_planner_errors(lambda: load_scenario(p))


# ------------------------------------------------------------------ crafted nasties
NASTY_JSON = [
    "[" * 100_000 + "]" * 100_000,  # deep nesting: json's recursion limit
    '{"a":' * 50_000 + "1" + "}" * 50_000,
    "1" * 5000,  # int string too long for Python's int conversion limit
    "NaN", "Infinity", "-Infinity", "null", "[]", '""', "\ufeff{}",
]


@pytest.mark.parametrize("text", NASTY_JSON, ids=lambda t: t[:12])
def test_nasty_json_files(tmp_path: Path, text: str) -> None:
    for name, reader in (("trajectories.json", read_plan), ("fleet.json", read_fleet),
                         ("vehicle-0.plan", read_qgc_plan_full)):
        p = tmp_path / name
        p.write_text(text, encoding="utf-8")
        _only_planner_errors(lambda r=reader, q=p: r(q))  # type: ignore[misc]
    _only_planner_errors(lambda: read_qgc_plan_full("{" + text))


@pytest.mark.parametrize("text", ["a = [" * 5000 + "]" * 5000, "x = " + "1" * 5000, "[city]\nsize_cells = 1e400",
                                  "name = 'x'\n[city]\nsize_cells = " + str(2**70)])
def test_nasty_toml_files(tmp_path: Path, text: str) -> None:
    p = tmp_path / "nasty.toml"
    p.write_text(text, encoding="utf-8")
    _only_planner_errors(lambda: load_scenario(p))


def test_huge_numbers_in_valid_documents(valid_files: dict[str, Any]) -> None:
    """Integers beyond float range where a number is expected (json gives Python ints of any size)."""
    q = copy.deepcopy(valid_files["qgc"])
    q["mission"]["items"][1]["params"][4] = 10**400
    _only_planner_errors(lambda: qgc_from_json(q))
    q = copy.deepcopy(valid_files["qgc"])
    q["mission"]["plannedHomePosition"][0] = 10**400
    _only_planner_errors(lambda: qgc_from_json(q))
    t = copy.deepcopy(valid_files["trajectories"])
    t["origin"]["lat"] = 10**400
    _only_planner_errors(lambda: trajectories_from_json(t))
    f = copy.deepcopy(valid_files["fleet"])
    f["origin"]["lat"] = 10**400
    _only_planner_errors(lambda: fleet_from_json(f))
    s = copy.deepcopy(valid_files["scenario"])
    s["limits"]["altitude_max_m"] = 10**400
    _only_planner_errors(lambda: parse_scenario(s, SCENARIO.parent))
