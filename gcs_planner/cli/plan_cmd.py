"""`gcs-planner plan SCENARIO --out DIR`: plan, verify, and write the plan directory.

Writes DIR/trajectories.json, plan.geojson, plan.kml, (with --png) plan.png and (when the mission export is
built) fleet.json and the per-vehicle .plan / .waypoints files. Exit 0 if the plan passed the independent
verifier, 1 if it was written but not verified (the files say so: metrics.verified = false), 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gcs_planner.files import ensure_dir
from gcs_planner.planning.method import IterationInfo
from gcs_planner.planning.methods import METHODS
from gcs_planner.planning.service import plan_scenario_full
from gcs_planner.service.plan_dir import write_plan_dir
from gcs_planner.world.scenario import load_scenario

MAX_SHOWN = 15


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, help="scenario TOML file (see README 'Scenario files')")
    parser.add_argument("--out", type=Path, required=True, help="plan directory to write")
    parser.add_argument("--method", default="trsco", choices=list(METHODS), help="planning method [trsco]")
    parser.add_argument("--firmware", default="ardupilot", choices=["ardupilot", "px4"],
                        help="mission profile of the exported .plan/.waypoints files [ardupilot]")
    parser.add_argument("--png", action="store_true",
                        help="also draw plan.png (top and 3-D views; ~0.5 s more, matplotlib)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def _progress(status: Any) -> Callable[[IterationInfo], None]:
    """A progress callback that rewrites the rich status line with the latest iteration."""

    def show(info: IterationInfo) -> None:
        parts = [f"iteration {info.iteration}", f"{info.time_s:.2f} s"]
        if info.radius_m == info.radius_m:  # not NaN
            parts.append(f"radius {info.radius_m:.2f} m")
        if info.violation_m == info.violation_m:
            parts.append(f"violation {info.violation_m:.3f} m")
        status.update(f"planning: {', '.join(parts)}")
    return show


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    out: Path = args.out
    if out.exists() and not out.is_dir():
        from gcs_planner.errors import FileFormatError

        raise FileFormatError(f"--out {out} exists and is not a directory")
    ensure_dir(out)  # an unwritable --out fails now, not after the planning
    if sys.stderr.isatty() and not args.json:
        from rich.console import Console

        console = Console(stderr=True)
        with console.status(f"planning {scenario.name} with {args.method} ...") as status:
            outcome = plan_scenario_full(scenario, args.method, _progress(status), args.firmware)
    else:
        outcome = plan_scenario_full(scenario, args.method, firmware=args.firmware)
    plan = outcome.plan
    # rendered in memory, then written with trajectories.json last; a failed export leaves no stale fleet files
    written = write_plan_dir(plan, out, args.firmware, plot=args.png)
    files = list(written.files)
    export_failed = bool(written.export_error)
    export_note = f"mission export failed: {written.export_error}" if export_failed else ""
    if written.removed:
        export_note += (" " if export_note else "") + f"removed stale {', '.join(written.removed)}"
    m = plan.metrics
    assert m is not None
    if args.json:
        print(json.dumps({"out": str(out), "files": files, "metrics": m.to_json(),
                          "verify": outcome.report.to_json(), "note": export_note}, indent=1))
    else:
        print(f"{scenario.name} / {args.method}: {len(plan.drones)} drones, status {m.extra.get('status')}, "
              f"{m.iterations} iterations, {m.solve_time_s:.3f} s")
        print(f"  path {m.path_length_m:.1f} m, coverage {m.coverage_m2:.0f} m2 ({100 * m.coverage_fraction:.1f} % of "
              f"streets), paper coverage {m.paper_coverage_m2:.0f} m2, smoothness {m.smoothness:.1f}")
        print(f"  min clearance {_fmt(m.min_clearance_m)} m, min separation {_fmt(m.min_separation_m)} m")
        if m.verified:
            print("  verified: yes (independent continuous-time check passed)")
        else:
            vs = outcome.report.violations
            print(f"  verified: NO - {len(vs)} violations; the plan was written but must not be flown:")
            for v in vs[:MAX_SHOWN]:
                print(f"    drone {v.drone_id} {v.kind}: {v.detail}")
            if len(vs) > MAX_SHOWN:
                print(f"    ... {len(vs) - MAX_SHOWN} more (gcs-planner verify {out})")
        fl = plan.flight
        if fl is not None:
            legs = sum(len(d.waypoints_m) for d in fl.drones)
            print(f"  flown as {args.firmware} missions ({fl.model}): {legs} waypoints in all, modelled flight "
                  f"{fl.duration_s:.1f} s, min separation {_fmt(fl.min_separation_m)} m, min clearance "
                  f"{_fmt(fl.min_clearance_m)} m: {'verified' if fl.verified else 'NOT verified'}")
            for line in fl.violations[:MAX_SHOWN]:
                print(f"    {line}")
        print(f"  wrote {out}/: {', '.join(files[:3])}{' ...' if len(files) > 3 else ''}")
        if export_note:
            print(f"  note: {export_note}")
    flight_ok = plan.flight is None or plan.flight.verified
    return 0 if m.verified and flight_ok and not export_failed else 1


def _fmt(v: float) -> str:
    return f"{v:.2f}" if v == v and v not in (float("inf"), float("-inf")) else "n/a"
