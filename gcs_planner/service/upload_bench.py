"""Upload benchmark: N vehicles upload and read back M mission items concurrently over loopback UDP.

The simulated fleet runs in a child process (so it does not share our interpreter lock and the figures are the
client's), each vehicle on its own port; the client is exactly the one `upload` uses (NativeBackend, one thread
per vehicle). Heartbeats are exchanged before the clock starts; the timed part is, for every vehicle at once,
MISSION upload (COUNT -> M x REQUEST_INT/ITEM_INT -> ACK) + full read-back + item-by-item comparison.

`bench_uploads` is the service; `run_upload_bench(args)` is the `gcs-planner bench --upload` adapter (called by
the bench command; it renders the table).
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from gcs_planner.errors import LinkError, ScenarioError
from gcs_planner.files import write_json_atomic
from gcs_planner.geo import Origin, enu_to_geodetic
from gcs_planner.mission.encode import VehicleMissions, polygon_fence, rally_points
from gcs_planner.mission.items import Command, Frame, MissionItem, deg_to_e7
from gcs_planner.service.backend import NativeBackend
from gcs_planner.service.results import UploadOptions, VehicleTarget
from gcs_planner.service.stub_process import StubProcess
from gcs_planner.service.upload import PreparedUpload, upload_fleet

BENCH_HOME = (-35.363262, 149.165237, 584.0)
GOAL_10X100_S = 0.5


@dataclass(frozen=True)
class BenchRow:
    """One fleet size: wall seconds per run (upload + read-back, all vehicles at once), derived rates."""

    vehicles: int
    items: int
    runs_s: tuple[float, ...]
    median_s: float
    best_s: float
    items_per_s: float  # vehicles * items / median wall time (each item uploaded and read back)
    per_vehicle_max_s: float
    all_accepted: bool
    growth: float  # median / median of the smallest fleet


@dataclass(frozen=True)
class UploadBenchReport:
    profile: str
    items: int
    rows: tuple[BenchRow, ...]

    def to_json(self) -> dict[str, Any]:
        return {"profile": self.profile, "items": self.items, "goal": f"10 x 100 items <= {GOAL_10X100_S} s",
                "rows": [asdict(r) for r in self.rows]}


def bench_mission(items: int) -> tuple[MissionItem, ...]:
    """`items` mission items: NAV_TAKEOFF then waypoints 2 m apart on a line at 30 m (valid for both profiles)."""
    if items < 1:
        raise ScenarioError(f"--items must be >= 1, got {items}")
    origin = Origin(*BENCH_HOME)
    out = [MissionItem(seq=0, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=Command.NAV_TAKEOFF,
                       x=deg_to_e7(BENCH_HOME[0]), y=deg_to_e7(BENCH_HOME[1]), z=30.0)]
    for k in range(1, items):
        lat, lon, _ = enu_to_geodetic(origin, 2.0 * k, 0.0)
        out.append(MissionItem(seq=k, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=Command.NAV_WAYPOINT,
                               x=deg_to_e7(lat), y=deg_to_e7(lon), z=30.0))
    return tuple(out)


def bench_targets(addresses: Sequence[tuple[str, int]], sysids: Sequence[int]) -> list[VehicleTarget]:
    """One target per simulated vehicle (udpout to its port, its system id), homes at BENCH_HOME."""
    return [VehicleTarget(k, f"udpout:{h}:{p}", s, BENCH_HOME)
            for k, ((h, p), s) in enumerate(zip(addresses, sysids, strict=True))]


def bench_missions(items: int) -> VehicleMissions:
    """What a real job uploads, around BENCH_HOME: an `items`-item mission (bench_mission), a fence (an inclusion
    square 1 km wide and an exclusion square inside it, both well clear of the mission's line) and two rally
    points, with a 60 m ceiling."""
    origin = Origin(*BENCH_HOME)
    fence = polygon_fence(origin, [(-500.0, -500.0), (500.0, -500.0), (500.0, 500.0), (-500.0, 500.0)],
                          [[(100.0, 100.0), (150.0, 100.0), (150.0, 150.0), (100.0, 150.0)]])
    rally = rally_points(origin, [(0.0, 10.0), (50.0, -10.0)], 30.0)
    return VehicleMissions(0, bench_mission(items), fence, rally, ceiling_m=60.0)


def same_upload(vehicle_ids: Sequence[int], missions: VehicleMissions) -> PreparedUpload:
    """An upload of the same `missions` to every vehicle id, without a plan behind it (benchmarks)."""
    return PreparedUpload(plan=None, fleet=None,  # type: ignore[arg-type]
                          missions={k: replace(missions, vehicle_id=k) for k in vehicle_ids},
                          problems={k: () for k in vehicle_ids})


def same_mission_upload(vehicle_ids: Sequence[int], mission: tuple[MissionItem, ...]) -> PreparedUpload:
    """An upload of `mission` (no fence, no rally) to every vehicle id, without a plan behind it (benchmarks)."""
    return same_upload(vehicle_ids, VehicleMissions(0, mission, (), ()))


def bench_uploads(counts: Sequence[int], items: int, *, profile: str = "px4", runs: int = 3,
                  options: UploadOptions | None = None) -> UploadBenchReport:
    """Median wall time of `runs` concurrent upload + read-back rounds for each fleet size in `counts`."""
    if not counts or any(n < 1 for n in counts):
        raise ScenarioError(f"--vehicles must be positive counts like 1,10,50, got {list(counts)}")
    mission = bench_mission(items)
    options = options or UploadOptions(mission_only=True, feasibility_wait_s=0.0, heartbeat_timeout_s=5.0)
    rows: list[BenchRow] = []
    base: float | None = None
    for n in counts:
        with StubProcess(vehicles=n, profile=profile, no_space_s=0.0, max_items=100000) as stub:
            targets = bench_targets(stub.addresses, stub.sysids)
            prepared = same_mission_upload([t.vehicle_id for t in targets], mission)
            backend = NativeBackend(targets, options)
            try:
                for t in targets:  # warm-up, untimed: heartbeats both ways
                    if not backend.session(t).wait_heartbeat(options.heartbeat_timeout_s):
                        raise LinkError(f"bench vehicle {t.vehicle_id} at {t.connection} sent no heartbeat")
                times, ok, slowest = [], True, 0.0
                for _ in range(max(1, runs)):
                    t0 = time.perf_counter()
                    res = upload_fleet(prepared, targets, options, backend=backend)
                    times.append(time.perf_counter() - t0)
                    ok = ok and res.all_accepted
                    slowest = max(slowest, max(v.elapsed_s for v in res.vehicles))
            finally:
                backend.close()
        med = statistics.median(times)
        base = med if base is None else base
        rows.append(BenchRow(vehicles=n, items=items, runs_s=tuple(round(t, 4) for t in times),
                             median_s=round(med, 4), best_s=round(min(times), 4),
                             items_per_s=round(n * items / med, 1), per_vehicle_max_s=round(slowest, 4),
                             all_accepted=ok, growth=round(med / base, 2)))
    return UploadBenchReport(profile=profile, items=items, rows=tuple(rows))


def _counts(text: str | Sequence[int]) -> list[int]:
    if not isinstance(text, str):
        return [int(v) for v in text]
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ScenarioError(f"--vehicles must be comma-separated counts like 1,10,50, got {text!r}") from None


def render_text(report: UploadBenchReport) -> str:
    lines = [f"upload benchmark: {report.items} mission items per vehicle, upload + read-back, profile "
             f"{report.profile}, loopback UDP, stub in a child process (median of runs)",
             "| vehicles | items | wall s (median) | best s | items/s | slowest vehicle s | growth | all accepted |",
             "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | :---: |"]
    for r in report.rows:
        lines.append(f"| {r.vehicles} | {r.items} | {r.median_s:.3f} | {r.best_s:.3f} | {r.items_per_s:.0f} | "
                     f"{r.per_vehicle_max_s:.3f} | {r.growth:.2f}x | {'yes' if r.all_accepted else 'NO'} |")
    ten = [r for r in report.rows if r.vehicles == 10 and r.items == 100]
    if ten:
        verdict = "met" if ten[0].median_s <= GOAL_10X100_S else "NOT met"
        lines.append(f"goal 10 x 100 items <= {GOAL_10X100_S} s: {verdict} ({ten[0].median_s:.3f} s)")
    return "\n".join(lines)


def run_upload_bench(args: Any) -> int:
    """`gcs-planner bench --upload`: args.vehicles ('1,10,50'), args.items, args.json, args.out (file or dir).
    Prints the table (or JSON); exit 0 when every upload was accepted, 1 otherwise."""
    counts = _counts(getattr(args, "vehicles", "1,10,50") or "1,10,50")
    items = int(getattr(args, "items", 100) or 100)
    profile = getattr(args, "profile", None) or "px4"
    runs = int(getattr(args, "runs", 3) or 3)
    report = bench_uploads(counts, items, profile=profile if profile in ("px4", "ardupilot") else "px4", runs=runs)
    out = getattr(args, "out", None)
    if out:
        path = Path(out)
        if path.suffix == ".json":
            write_json_atomic(path, report.to_json())
        else:
            from gcs_planner.records import write_record

            write_record(path, "Upload benchmark", render_text(report), report.to_json(),
                         getattr(args, "command_line", "gcs-planner bench --upload"))
    if getattr(args, "json", False):
        print(json.dumps(report.to_json(), indent=1))
    else:
        print(render_text(report))
    return 0 if all(r.all_accepted for r in report.rows) else 1
