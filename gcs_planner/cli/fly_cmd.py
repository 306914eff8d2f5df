"""`gcs-planner fly [SCENARIO]`: plan, start an embedded simulated fleet on the pads, upload, fly, report.

Writes DIR/trajectories.json, plan.geojson, plan.kml, fleet.json, vehicle-<id>.plan/.waypoints, report.json and
(with --png) plan.png (default DIR out/fly-<scenario>). Exit 0 only if every vehicle accepted and completed its
flight, 1 otherwise, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gcs_planner.cli._fleet_render import progress_bar, render_figures, render_table
from gcs_planner.cli._pace import add_pace_argument, pace_option

DEFAULT_SCENARIO = "missions/paper-5.toml"  # the service's default (gcs_planner.service.fly), kept light here
# PX4 SITL at 1x: five instances at 5x loaded two cores to a load average of 14 (../shared/px4/README.md)
DEFAULT_SPEEDUP = {"stub": 100.0, "arducopter": 5.0, "px4": 1.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, nargs="?", default=None,
                        help=f"scenario TOML file [{DEFAULT_SCENARIO}]")
    parser.add_argument("--out", type=Path, default=None, help="plan directory to write [out/fly-<scenario>]")
    parser.add_argument("--method", default="trsco", help="planning method [trsco]")
    parser.add_argument("--profile", default="ardupilot", choices=["ardupilot", "px4"],
                        help="simulated autopilot profile [ardupilot]")
    parser.add_argument("--sim", default="stub", choices=["stub", "arducopter", "px4"],
                        help="simulated fleet: the built-in stub, one real ArduCopter SITL per vehicle "
                             "(../shared/ardupilot/arducopter or $GCS_ARDUCOPTER), or one real PX4 SITL per "
                             "vehicle (../shared/px4/run.sh or $GCS_PX4_RUN; with --profile px4) [stub]")
    parser.add_argument("--shared-link", action="store_true",
                        help="--sim px4: every vehicle on PX4's usual udpin:127.0.0.1:14550, told apart by sysid "
                             "(default: one port per vehicle)")
    parser.add_argument("--speedup", type=float, default=None,
                        help="simulated time / real time [stub 100, arducopter 5, px4 1]")
    parser.add_argument("--png", action="store_true", help="also draw plan.png (~0.5 s more, matplotlib)")
    add_pace_argument(parser)
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    from gcs_planner.service.fly import REPORT_FILE, fly
    from gcs_planner.service.results import UploadOptions

    with progress_bar(None, "planning, uploading, flying", not args.json) as step:
        speedup = args.speedup if args.speedup is not None else DEFAULT_SPEEDUP[args.sim]
        report = fly(args.scenario, args.out, method=args.method, profile=args.profile, speedup=speedup,
                     progress=step, sim=args.sim, plot=args.png, shared_link=args.shared_link,
                     options=UploadOptions(pace=pace_option(args.pace)))
    if args.json:
        print(json.dumps(report.to_json(), indent=1, default=str))
        return 0 if report.ok else 1
    m = report.plan_metrics
    sim = report.stub_report.get("sim", "stub")
    print(f"{report.scenario} / {report.method}: {len(report.fleet.vehicles)} drones, verified "
          f"{'yes' if m.get('verified') else 'NO'}, planned in {report.timings_s.get('plan_s', 0):.2f} s, "
          f"profile {report.profile}, {sim} at {report.speedup:g}x")
    render_table(report.fleet, f"fly {report.scenario}")
    sep = report.min_separation_m
    planned = report.planned_separation_m if report.planned_separation_m is not None else m.get("min_separation_m")
    print(f"min separation observed {'n/a' if sep is None else f'{sep:.2f} m'} from the vehicles' positions "
          f"(modelled {'n/a' if planned is None else f'{planned:.2f} m'}, required "
          f"{report.separation_required_m:.2f} m), fence breaches {report.breaches}")
    render_figures(report.fleet)
    if report.fleet.flown and not report.separation_ok:
        print("WARNING: the fleet flew closer than the scenario's separation: the vehicles did not keep the "
              "plan's timeline (see report.json fleet.figures)")
    print(f"wrote {report.out_dir}/: trajectories.json, {'plan.png, ' if args.png else ''}fleet.json, "
          f"vehicle-*.plan, vehicle-*.waypoints, {REPORT_FILE}")
    if report.ok:
        print("fly: ok")
    elif report.fleet.all_completed:
        print("fly: NOT ok: every vehicle completed, but the fleet flew closer than its separation")
    else:
        print("fly: NOT all vehicles accepted and completed")
    return 0 if report.ok else 1
