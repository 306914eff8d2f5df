"""`gcs-planner bench --flight`: fly scenarios on a simulated fleet (the stub, or real ArduCopter SITL) and record
what the vehicles reported against their modelled flight, one row per scenario.

Every figure is from the vehicles' own positions (service.flight, flight.observed): the closest approach, the
largest spread of any vehicle's lateness from the fleet's common lateness at any waypoint after the climb, the
flight time against the modelled one, the worst landing offset and track deviation.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

from gcs_planner.errors import ScenarioError

HEADER = ("| scenario | sim | speedup | vehicles | accepted | completed | fence on | min separation m | modelled m "
          "| required m | lateness spread s | flight time / modelled | worst landing m | worst deviation m |\n"
          "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")


def fly_row(scenario: Path, sim: str, speedup: float) -> dict[str, Any]:
    """One scenario planned, flown and judged; the row's figures (JSON-ready)."""
    from gcs_planner.service.fly import fly

    with tempfile.TemporaryDirectory(prefix="flight-bench-") as tmp:
        rep = fly(scenario, Path(tmp), speedup=speedup, sim=sim)
    fl = rep.fleet
    fig = fl.figures or {}
    vehicles = fig.get("vehicles", [])

    def worst(key: str) -> float | None:
        vals = [v[key] for v in vehicles if v.get(key) is not None]
        return max(vals) if vals else None

    return {"scenario": rep.scenario, "sim": sim, "speedup": speedup, "vehicles": len(fl.vehicles),
            "accepted": sum(v.accepted for v in fl.vehicles), "completed": sum(v.completed for v in fl.vehicles),
            "fence_on": sum(bool(v.fence and v.fence.get("enabled")) for v in fl.vehicles),
            "min_separation_m": fig.get("min_separation_m"), "modelled_separation_m": rep.planned_separation_m,
            "required_m": rep.separation_required_m, "max_spread_s": fig.get("max_spread_s"),
            "flight_time_ratio": fig.get("flight_time_ratio"), "worst_landing_m": worst("landing_offset_m"),
            "worst_deviation_m": worst("deviation_max_m"), "ok": rep.ok,
            "common_lateness_s": fig.get("common_lateness_s")}


def _f(v: Any, nd: int = 2) -> str:
    return "n/a" if v is None else f"{v:.{nd}f}"


def render(rows: list[dict[str, Any]]) -> str:
    lines = [HEADER]
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['sim']} | {r['speedup']:g} | {r['vehicles']} | {r['accepted']} | "
                     f"{r['completed']} | {r['fence_on']} | {_f(r['min_separation_m'])} | "
                     f"{_f(r['modelled_separation_m'])} | {_f(r['required_m'])} | {_f(r['max_spread_s'])} | "
                     f"{_f(r['flight_time_ratio'], 3)} | {_f(r['worst_landing_m'], 3)} | "
                     f"{_f(r['worst_deviation_m'], 3)} |")
    return "\n".join(lines)


def run_flight_bench(args: Any) -> int:
    """Fly args.scenarios on args.sim; print the table (or JSON); args.out: a record directory. Exit 0 when
    every flight accepted and completed."""
    sim = getattr(args, "sim", "stub") or "stub"
    speedup = getattr(args, "speedup", None) or (5.0 if sim == "arducopter" else 20.0)
    scenarios = [Path(s.strip()) for s in str(getattr(args, "scenarios", "")).split(",") if s.strip()]
    if not scenarios:
        raise ScenarioError("bench --flight: --scenarios lists no scenario file")
    rows = [fly_row(s, sim, float(speedup)) for s in scenarios]
    table = render(rows)
    data = {"flights": rows}
    if getattr(args, "out", None):
        from gcs_planner.records import write_record

        data["provenance"] = write_record(Path(args.out), f"Flights on {sim}", table, data,
                                          getattr(args, "command_line", "gcs-planner bench --flight"))
    print(json.dumps(data, indent=1) if getattr(args, "json", False) else table)
    return 0 if all(r["ok"] for r in rows) else 1
