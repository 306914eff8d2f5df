"""`gcs-planner export TRAJECTORIES_JSON --out DIR`: trajectories.json -> .plan, .waypoints and fleet.json."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gcs_planner.files import ensure_dir
from gcs_planner.mission.export import export_plan_dir
from gcs_planner.mission.items import Firmware
from gcs_planner.planning.trajectories import read_plan


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("trajectories", type=Path, help="trajectories.json written by `gcs-planner plan`")
    parser.add_argument("--out", type=Path, required=True, help="directory for the mission files")
    parser.add_argument("--firmware", choices=Firmware.ALL, default=Firmware.ARDUPILOT,
                        help="firmware profile (ardupilot: seq 0 is home; px4: seq 0 is the first item)")
    parser.add_argument("--max-items", type=int, default=None, help="vehicle item capacity written to fleet.json")
    parser.add_argument("--json", action="store_true", help="print the written files as JSON")


def run(args: argparse.Namespace) -> int:
    plan = read_plan(args.trajectories)
    ensure_dir(args.out)  # OutputError naming a bad --out (e.g. under /dev/null), not a traceback
    export_plan_dir(plan, args.out, firmware=args.firmware, max_items=args.max_items)
    files = ["fleet.json"] + [name for d in plan.drones
                              for name in (f"vehicle-{d.id}.plan", f"vehicle-{d.id}.waypoints")]
    if args.json:
        print(json.dumps({"out": str(args.out), "firmware": args.firmware, "vehicles": len(plan.drones),
                          "files": files}))
    else:
        print(f"wrote {len(files)} files for {len(plan.drones)} vehicles ({args.firmware}) to {args.out}")
    return 0
