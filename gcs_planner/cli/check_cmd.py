"""`gcs-planner check PATH`: pre-upload checks of a plan directory or one .plan (fleet.json beside it).

Exit 0 when every vehicle is clean, 1 when any item has a problem (one line per problem), 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gcs_planner.mission.checks import check_dir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path, help="plan directory, or one vehicle-<id>.plan with fleet.json beside it")
    parser.add_argument("--max-items", type=int, default=None,
                        help="vehicle item capacity (default: fleet.json max_items, else unlimited)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    report = check_dir(args.path, max_items=args.max_items)
    if args.json:
        print(json.dumps(report.to_json(), indent=1))
    else:
        for v in report.vehicles:
            state = "ok" if v.ok else f"{len(v.problems)} problem(s)"
            print(f"vehicle {v.vehicle_id} ({v.firmware}): {v.mission_items} mission, {v.fence_items} fence, "
                  f"{v.rally_items} rally items, path {v.path_m:.1f} m: {state}")
        for p in report.problems:
            print(p.text)
        print("check: ok" if report.ok else f"check: REFUSED, {len(report.problems)} problem(s)")
    return 0 if report.ok else 1
