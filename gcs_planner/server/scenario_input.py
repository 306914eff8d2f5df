"""A scenario posted to the service: decoded (TOML or JSON), validated by the CLI's own parser, and keyed.

The key is a hash of the decoded document with the method, firmware and planner version: the same scenario
planned the same way is the same plan, so the service answers it from its store instead of planning it again.
A scenario that names a file on the server (city.heights_csv, a [map] of GeoJSON files) is refused: a request
must not read the server's files.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass
from typing import Any

from gcs_planner import __version__
from gcs_planner.errors import ScenarioError
from gcs_planner.mission.items import Firmware
from gcs_planner.planning.methods import METHODS
from gcs_planner.world.scenario import Scenario, parse_scenario

PLAN_ID_HEX = 20  # hex digits of the sha256 kept as the plan id (80 bits)
# What one request may ask of the planner (the CLI has no such bounds: its user owns the machine).
MAX_DRONES = 50
MAX_CITY_CELLS = 400
MAX_WAYPOINTS = 400
# what names a file on the machine that reads the scenario: a key of a section, or a whole section (None)
_FILE_KEYS: dict[str, tuple[str, ...] | None] = {"city": ("heights_csv",), "map": None}

TOML_TYPES = ("application/toml", "text/toml", "text/plain", "text/x-toml", "")
JSON_TYPES = ("application/json",)


@dataclass(frozen=True)
class PostedScenario:
    """A validated scenario with its decoded document and the plan id it maps to for (method, firmware)."""

    scenario: Scenario
    document: dict[str, Any]
    method: str
    firmware: str
    plan_id: str


def media_type(content_type: str | None) -> str:
    """'application/json; charset=utf-8' -> 'application/json'."""
    return (content_type or "").split(";", 1)[0].strip().lower()


def decode_document(body: bytes, content_type: str | None) -> dict[str, Any]:
    """The body as a scenario document; ScenarioError (the CLI's wording) when it is not TOML / JSON of a table,
    ValueError for a media type that is neither."""
    kind = media_type(content_type)
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"scenario: the request body is not UTF-8 text: {exc}") from None
    if kind in JSON_TYPES:
        try:
            data = json.loads(text)
        except (ValueError, RecursionError) as exc:
            raise ScenarioError(f"scenario: the request body is not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ScenarioError("scenario: the JSON body must be an object (the scenario's tables as keys)")
        return data
    if kind in TOML_TYPES:
        try:
            return tomllib.loads(text)
        except (ValueError, RecursionError) as exc:
            raise ScenarioError(f"scenario: the request body is not valid TOML: {exc}") from None
    raise ValueError(f"unsupported Content-Type {kind!r}: send the scenario as application/toml or application/json")


def validate(document: dict[str, Any], method: str = "trsco", firmware: str = Firmware.ARDUPILOT) -> PostedScenario:
    """Validate `document` exactly as `gcs-planner plan` does, plus the service's bounds; ScenarioError naming the
    key."""
    if method not in METHODS:
        raise ScenarioError(f"method {method!r} unknown (known: {', '.join(METHODS)})")
    if firmware not in Firmware.ALL:
        raise ScenarioError(f"firmware {firmware!r} unknown (known: {', '.join(Firmware.ALL)})")
    for section, keys in _FILE_KEYS.items():
        table = document.get(section)
        if not isinstance(table, dict):
            continue
        named = sorted(table) if keys is None else [k for k in keys if k in table]
        if named:
            what = f"[{section}]" if keys is None else f"{section}.{named[0]}"
            raise ScenarioError(f"scenario: {what} names files on the server; the service plans generated cities "
                                f"only (plan this scenario with gcs-planner plan)")
    scenario = parse_scenario(document, None)
    if scenario.fleet.drones > MAX_DRONES:
        raise ScenarioError(f"scenario: fleet.drones {scenario.fleet.drones} is more than this service plans "
                            f"(at most {MAX_DRONES})")
    if scenario.city.size_cells > MAX_CITY_CELLS:
        raise ScenarioError(f"scenario: city.size_cells {scenario.city.size_cells} is more than this service plans "
                            f"(at most {MAX_CITY_CELLS})")
    if scenario.fleet.waypoints > MAX_WAYPOINTS:
        raise ScenarioError(f"scenario: fleet.waypoints {scenario.fleet.waypoints} is more than this service plans "
                            f"(at most {MAX_WAYPOINTS})")
    return PostedScenario(scenario, document, method, firmware, plan_key(document, method, firmware))


def plan_key(document: dict[str, Any], method: str, firmware: str) -> str:
    """The plan id: sha256 of the canonical JSON of (document, method, firmware, planner version)."""
    canonical = json.dumps({"scenario": document, "method": method, "firmware": firmware, "version": __version__},
                           sort_keys=True, separators=(",", ":"), ensure_ascii=True, default=str)
    return hashlib.sha256(canonical.encode("ascii")).hexdigest()[:PLAN_ID_HEX]
