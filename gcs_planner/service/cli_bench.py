"""CLI benchmark: how long a user waits for `gcs-planner --help`, `plan` and `fly`, wall clock, each a fresh
process (the interpreter's start and every import included), median of N runs, measured in one run.

Goals (the planner-service issue): `--help` <= 0.3 s, `plan missions/paper-5.toml --out DIR` <= 0.6 s (with the
plan verified; plan.png only on request), `fly` end to end <= 4 s on the stub. The plan's and fly's own timing
lines tell where the time goes; a row with only the imports `plan` cannot do without is the floor under it, taken
in the same run (the machine's speed varies by 1.7x from hour to hour).

Run: `gcs-planner bench --cli [--cli-runs N] [--out DIR]`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from gcs_planner.errors import ScenarioError

_REPO = Path(__file__).resolve().parents[2]
_TIMEOUT_S = 300.0


@dataclass(frozen=True)
class CliRow:
    """One command: its wall times (s) over the runs, the goal (s; None: none) and the exit codes seen."""

    command: str
    runs: int
    median_s: float
    min_s: float
    max_s: float
    goal_s: float | None
    exit_codes: tuple[int, ...]

    @property
    def met(self) -> bool | None:
        return None if self.goal_s is None else self.median_s <= self.goal_s and set(self.exit_codes) == {0}


# what `plan` cannot run without, imported and nothing else: the floor under the `plan` row (scipy 1.17's ndimage
# and csgraph alone take ~0.25-0.5 s here, as the machine's load varies), measured in the same run
FLOOR_IMPORTS = "import numpy, scipy.ndimage, scipy.sparse, scipy.sparse.csgraph, shapely, pymap3d, piqp"
FLOOR_LABEL = "python -c 'import numpy, scipy.ndimage, scipy.sparse.csgraph, shapely, pymap3d, piqp' (floor)"


def _cases(out: Path, argv0: list[str]) -> list[tuple[str, list[str], float | None]]:
    def cli(*args: str) -> list[str]:
        return [*argv0, *args]

    return [("gcs-planner --help", cli("--help"), 0.3),
            (FLOOR_LABEL, [sys.executable, "-c", FLOOR_IMPORTS], None),
            ("gcs-planner plan missions/paper-5.toml --out DIR",
             cli("plan", "missions/paper-5.toml", "--out", str(out / "plan")), 0.6),
            ("gcs-planner plan missions/paper-5.toml --out DIR --png",
             cli("plan", "missions/paper-5.toml", "--out", str(out / "plan-png"), "--png"), None),
            ("gcs-planner fly --out DIR", cli("fly", "--out", str(out / "fly")), 4.0)]


def bench_cli(runs: int = 10, progress: Any = None) -> list[CliRow]:
    """Each command `runs` times in a fresh process, from the repository root, output discarded."""
    exe = Path(sys.executable).parent / "gcs-planner"
    argv0 = [str(exe)] if exe.is_file() else [sys.executable, "-m", "gcs_planner"]
    rows = []
    with tempfile.TemporaryDirectory(prefix="cli-bench-") as tmp:
        for label, argv, goal in _cases(Path(tmp), argv0):
            times, codes = [], []
            for _ in range(runs):
                t0 = time.perf_counter()
                try:
                    done = subprocess.run(argv, cwd=_REPO, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL, timeout=_TIMEOUT_S, check=False)
                    codes.append(done.returncode)
                except subprocess.TimeoutExpired:
                    codes.append(-1)
                times.append(time.perf_counter() - t0)
            row = CliRow(label, runs, round(statistics.median(times), 3), round(min(times), 3), round(max(times), 3),
                         goal, tuple(sorted(set(codes))))
            if progress is not None:
                progress(row)
            rows.append(row)
    return rows


def render(rows: list[CliRow]) -> str:
    lines = ["each command a fresh process from the repository root (interpreter start and imports included), "
             "wall clock",
             "| command | runs | median s | min s | max s | goal s | exit codes | goal met |",
             "| --- | ---: | ---: | ---: | ---: | ---: | --- | --- |"]
    for r in rows:
        met = "-" if r.met is None else ("yes" if r.met else "NO")
        goal = "-" if r.goal_s is None else f"{r.goal_s:g}"
        lines.append(f"| `{r.command}` | {r.runs} | {r.median_s:.2f} | {r.min_s:.2f} | {r.max_s:.2f} | {goal} | "
                     f"{', '.join(map(str, r.exit_codes))} | {met} |")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("CLI benchmark")
    g.add_argument("--cli", action="store_true", help="time --help, plan and fly as a user waits for them")
    g.add_argument("--cli-runs", type=int, default=10, help="runs per command for --cli [10]")


def run_cli_bench(args: argparse.Namespace) -> int:
    if args.cli_runs < 1:
        raise ScenarioError(f"bench: --cli-runs must be >= 1, got {args.cli_runs}")

    def show(row: CliRow) -> None:
        if not args.quiet:
            print(f"  {row.command}: median {row.median_s:.2f} s over {row.runs}", file=sys.stderr)

    rows = bench_cli(args.cli_runs, show)
    table = render(rows)
    data: dict[str, Any] = {"rows": [asdict(r) | {"met": r.met} for r in rows]}
    if args.out is not None:
        from gcs_planner.records import write_record

        data["provenance"] = write_record(args.out, "CLI benchmark", table, data,
                                          getattr(args, "command_line", "gcs-planner bench --cli"))
    print(json.dumps(data, indent=1) if args.json else table)
    return 0
