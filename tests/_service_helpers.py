"""Shared set-up of the service tests: a small scenario, a server on 127.0.0.1:<free port>, SSE reading."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx

# two drones over a 40 m city: plans in ~0.1 s, flies in ~106 s of simulated time (5 s at 20x)
SMALL_TOML = """\
name = "small-2"

[origin]
lat = 52.52
lon = 13.405
alt_amsl_m = 34.0

[city]
size_cells = 20
cell_m = 2.0
density = 0.15
height_min_m = 10.0
height_max_m = 30.0
footprint_min_cells = 2
footprint_max_cells = 4
seed = 2

[area]
margin_m = 10.0

[fleet]
drones = 2
waypoints = 12
speed_mps = 5.0

[limits]
altitude_min_m = 20.0
altitude_max_m = 50.0
clearance_m = 5.0
separation_m = 5.0
deviation_m = 3.0
"""
TOML = {"content-type": "application/toml"}


def post_plan(client: httpx.Client, body: str | bytes = SMALL_TOML, **params: str) -> httpx.Response:
    return client.post("/api/plans", params={"wait": "1", **params}, content=body, headers=TOML)


def events(client: httpx.Client, path: str, limit: int = 10000) -> Iterator[tuple[str, dict[str, Any]]]:
    """(event, data) of a server-sent event stream until it ends."""
    with client.stream("GET", path) as resp:
        assert resp.status_code == 200, resp.read()
        assert resp.headers["content-type"].startswith("text/event-stream")
        kind, data = "message", []
        for line in resp.iter_lines():
            if line.startswith("event:"):
                kind = line[6:].strip()
            elif line.startswith("data:"):
                data.append(line[5:].strip())
            elif line == "" and data:
                yield kind, json.loads("\n".join(data))
                kind, data = "message", []
                limit -= 1
                if limit <= 0:
                    return


def snapshot(root: Path) -> dict[str, str]:
    """Every file under root (relative path -> sha256): to show a store unchanged."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}
