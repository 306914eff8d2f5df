"""`gcs-planner fly [SCENARIO]`: plan, start an embedded simulated fleet on the pads, upload, fly, report.

Writes DIR/trajectories.json, plan.png, fleet.json, vehicle-<id>.plan/.waypoints and report.json (default DIR
out/fly-<scenario>). Exit 0 only if every vehicle accepted and completed its flight, 1 otherwise, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gcs_planner.cli._fleet_render import progress_bar, render_table

DEFAULT_SCENARIO = "missions/paper-5.toml"  # the service's default (gcs_planner.service.fly), kept light here


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, nargs="?", default=None,
                        help=f"scenario TOML file [{DEFAULT_SCENARIO}]")
    parser.add_argument("--out", type=Path, default=None, help="plan directory to write [out/fly-<scenario>]")
    parser.add_argument("--method", default="trsco", help="planning method [trsco]")
    parser.add_argument("--profile", default="ardupilot", choices=["ardupilot", "px4"],
                        help="simulated autopilot profile [ardupilot]")
    parser.add_argument("--speedup", type=float, default=200.0, help="simulated time / real time [200]")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    from gcs_planner.service.fly import REPORT_FILE, fly

    with progress_bar(None, "planning, uploading, flying", not args.json) as step:
        report = fly(args.scenario, args.out, method=args.method, profile=args.profile, speedup=args.speedup,
                     progress=step)
    if args.json:
        print(json.dumps(report.to_json(), indent=1, default=str))
        return 0 if report.ok else 1
    m = report.plan_metrics
    print(f"{report.scenario} / {report.method}: {len(report.fleet.vehicles)} drones, verified "
          f"{'yes' if m.get('verified') else 'NO'}, planned in {report.timings_s.get('plan_s', 0):.2f} s, "
          f"profile {report.profile}, speedup {report.speedup:g}x")
    render_table(report.fleet, f"fly {report.scenario}")
    sep = report.min_separation_m
    planned = m.get("min_separation_m")
    print(f"min separation observed {'n/a' if sep is None else f'{sep:.2f} m'} "
          f"(planned {'n/a' if planned is None else f'{planned:.2f} m'}, required "
          f"{report.separation_required_m:.2f} m), fence breaches {report.breaches}")
    if report.fleet.flown and not report.separation_ok:
        print("WARNING: the simulated fleet flew closer than the scenario's separation: the vehicles did not keep "
              "the plan's timeline (see report.json stub.fleet.min_separation_pair)")
    print(f"wrote {report.out_dir}/: trajectories.json, plan.png, fleet.json, vehicle-*.plan, "
          f"vehicle-*.waypoints, {REPORT_FILE}")
    print("fly: ok" if report.ok else "fly: NOT all vehicles accepted and completed")
    return 0 if report.ok else 1
