"""`gcs-planner verify DIR`: re-check a plan directory (or a trajectories.json) with the independent verifier.

The trajectories, and when the plan holds a fitted flight (`plan --firmware ardupilot`) the missions as the
firmware model flies them (rebuilt from the stored missions, not from the stored tracks). Exit 0 if every check
passes, 1 if any violation is found, 2 if the file is missing or malformed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gcs_planner.planning.trajectories import read_plan
from gcs_planner.planning.verify import verify_plan


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plan", type=Path, help="plan directory (with trajectories.json) or a trajectories.json")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--max", type=int, default=50, help="violations to list in text output [50]")


def run(args: argparse.Namespace) -> int:
    path: Path = args.plan
    if path.is_dir():
        path = path / "trajectories.json"
    plan = read_plan(path)
    report = verify_plan(plan)
    stored = plan.metrics.verified if plan.metrics is not None else None
    flown = None
    if plan.flight is not None:
        from gcs_planner.flight.fit import check_flight

        flown = check_flight(plan)
    ok = report.ok and (flown is None or flown.ok)
    if args.json:
        out = report.to_json()
        out["file"] = str(path)
        out["stored_verified"] = stored
        out["flight"] = None if flown is None else flown.to_json()
        print(json.dumps(out, indent=1))
        return 0 if ok else 1
    n = len(plan.drones)
    clear = "n/a" if report.min_clearance_m == float("inf") else f"{report.min_clearance_m:.2f}"
    sep = "n/a" if report.min_separation_m == float("inf") else f"{report.min_separation_m:.2f}"
    if report.ok:
        print(f"{path}: OK - {n} drones pass every check (min clearance {clear} m, min separation {sep} m)")
    else:
        print(f"{path}: FAILED - {len(report.violations)} violations (min clearance {clear} m, "
              f"min separation {sep} m)")
        for v in report.violations[: max(args.max, 0)]:
            print(f"  drone {v.drone_id} segment {v.segment} {v.kind} by {v.amount_m:.3f}: {v.detail}")
        if len(report.violations) > args.max:
            print(f"  ... {len(report.violations) - args.max} more (--max, --json)")
    if stored is not None and stored != report.ok:
        print(f"  note: the file's metrics.verified is {str(stored).lower()}, this check says {str(report.ok).lower()}")
    if flown is not None:
        fsep = "n/a" if flown.min_separation_m == float("inf") else f"{flown.min_separation_m:.2f}"
        fclear = "n/a" if flown.min_clearance_m == float("inf") else f"{flown.min_clearance_m:.2f}"
        verdict = "OK" if flown.ok else f"FAILED - {len(flown.violations)} violations"
        print(f"  flown as {plan.flight.firmware} missions ({plan.flight.model}, modelled): {verdict} "
              f"(min clearance {fclear} m, min separation {fsep} m)")
        for v in flown.violations[: max(args.max, 0)]:
            print(f"    drone {v.drone_id} {v.kind} by {v.amount_m:.3f}: {v.detail}")
    return 0 if ok else 1
