"""`gcs-planner bench`: planners side by side on the same generated scenarios, or (--upload) the upload benchmark,
or (--faults / --resources) the reliability benchmark, or (--flight) flights, or (--cli) the CLI's wall times.

Exit 0 when the benchmark ran (whatever the figures), 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gcs_planner.errors import ScenarioError


def _ints(text: str, what: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ScenarioError(f"bench: {what} must be comma-separated integers, got {text!r}") from None
    if not values or any(v < 1 for v in values):
        raise ScenarioError(f"bench: {what} must list positive integers, got {text!r}")
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--drones", default="5,10", help="fleet sizes, comma-separated [5,10]")
    parser.add_argument("--seeds", type=int, default=20, help="scenarios (city seeds) per fleet size [20]")
    parser.add_argument("--methods", default="trsco,paper-enhanced",
                        help="methods, comma-separated [trsco,paper-enhanced]")
    parser.add_argument("--paper-seeds", type=int, default=5, help="seeds for the slow paper-* methods [5]")
    parser.add_argument("--paper-max-drones", type=int, default=10, help="largest fleet for paper-* methods [10]")
    parser.add_argument("--repeat", type=int, default=1,
                        help="runs of each plan, the fastest kept; the first runs' median is noted [1]")
    parser.add_argument("--scenario", type=Path, default=None,
                        help="benchmark this scenario's class (city seeds 0..K-1) instead of the paper class")
    parser.add_argument("--out", type=Path, default=None,
                        help="record directory: bench.md (the table, the command, commit, machine) and bench.json")
    parser.add_argument("--json", action="store_true", help="print JSON instead of the markdown table")
    parser.add_argument("--quiet", action="store_true", help="no per-run progress lines on stderr")
    up = parser.add_argument_group("upload benchmark")
    up.add_argument("--upload", action="store_true", help="benchmark uploads to a simulated fleet instead")
    up.add_argument("--vehicles", default="1,10,50", help="fleet sizes for --upload [1,10,50]")
    up.add_argument("--items", type=int, default=100, help="mission items per vehicle for --upload [100]")
    up.add_argument("--profile", default="px4", choices=("px4", "ardupilot"), help="stub profile for --upload")
    up.add_argument("--runs", type=int, default=3, help="repetitions per fleet size for --upload [3]")
    from gcs_planner.service.reliability_bench import add_arguments as add_reliability_arguments

    add_reliability_arguments(parser)  # --faults / --resources (light import: no link stack until it runs)
    from gcs_planner.service.cli_bench import add_arguments as add_cli_arguments

    add_cli_arguments(parser)
    fl = parser.add_argument_group("flight benchmark")
    fl.add_argument("--flight", action="store_true",
                    help="fly scenarios on a simulated fleet and record what the vehicles reported")
    fl.add_argument("--scenarios", default="missions/paper-5.toml,missions/paper-10.toml",
                    help="scenario files for --flight, comma-separated [paper-5, paper-10]")
    fl.add_argument("--sim", default="stub", choices=("stub", "arducopter"), help="simulated fleet for --flight")
    fl.add_argument("--speedup", type=float, default=None, help="--flight speedup [stub 20, arducopter 5]")


def run(args: argparse.Namespace) -> int:
    if getattr(args, "cli", False):
        from gcs_planner.service.cli_bench import run_cli_bench

        return int(run_cli_bench(args))
    if getattr(args, "flight", False):
        from gcs_planner.service.flight_bench import run_flight_bench

        return int(run_flight_bench(args))
    if getattr(args, "faults", False) or getattr(args, "resources", False):
        from gcs_planner.service.reliability_bench import run_reliability_bench

        return int(run_reliability_bench(args))
    if args.upload:
        from gcs_planner.service.upload_bench import run_upload_bench

        return int(run_upload_bench(args))
    from gcs_planner.planning.bench import BenchSpec, render_markdown, run_bench, to_json
    from gcs_planner.planning.methods import METHODS
    from gcs_planner.world.scenario import load_scenario

    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    for m in methods:
        if m not in METHODS:
            raise ScenarioError(f"bench: unknown method {m!r} (known: {', '.join(METHODS)})")
    if args.seeds < 1:
        raise ScenarioError(f"bench: --seeds must be >= 1, got {args.seeds}")
    if args.repeat < 1:
        raise ScenarioError(f"bench: --repeat must be >= 1, got {args.repeat}")
    scenario = load_scenario(args.scenario) if args.scenario is not None else None
    spec = BenchSpec(_ints(args.drones, "--drones"), args.seeds, methods, args.paper_seeds, args.paper_max_drones,
                     scenario, args.repeat)

    def show(r: object) -> None:
        if not args.quiet:
            print(f"  {r.method} N={r.drones} seed={r.seed}: {r.wall_s:.3f} s, {r.status}, "  # type: ignore[attr-defined]
                  f"verified={r.verified}", file=sys.stderr)  # type: ignore[attr-defined]

    runs, rows = run_bench(spec, show)
    table = render_markdown(rows, spec)
    data = to_json(runs, rows, spec)
    if args.out is not None:
        from gcs_planner.records import write_record

        data["provenance"] = write_record(args.out, "Planner benchmark", table, data,
                                          getattr(args, "command_line", "gcs-planner bench"))
    print(json.dumps(data, indent=1) if args.json else table)
    return 0
