"""Reliability benchmark: uploads over faulty links, and one big fleet's resource use.

`bench_faults` uploads to a stub fleet whose sockets drop / duplicate / reorder / delay datagrams both ways what a
real job uploads: a fence (inclusion and exclusion polygons), rally points and an N-item mission (NAV_TAKEOFF +
waypoints, valid on both profiles), each read back, and the fence enabled (ArduPilot), with the client's default
settings (timeouts from the measured round trip, a progress deadline), `runs` times per case. It reports the
share of vehicles accepted, the wall time per run, the failure kinds, how many vehicles were reported accepted
while holding other items than sent (must be 0), and how many of our messages were needless re-sends (the stub
counts, where the truth is known, copies that arrived while the answer to an earlier copy was on its way). Each
case's fleet runs in its own child process; cases run side by side (`parallel`).

`bench_resources` uploads M items to each of V vehicles (default 50 x 200) in one run: wall time, client and stub
CPU seconds, peak RSS of both processes, and whether threads or sockets were left behind.

Timed part in both: the concurrent upload + read-back, after the heartbeat exchange (untimed).

Run: `python -m gcs_planner.service.reliability_bench [--faults] [--resources] ...` (see --help), or
`gcs-planner bench --faults` / `--resources`.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import resource
import statistics
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs_planner.errors import LinkError, ScenarioError
from gcs_planner.files import write_json_atomic

if TYPE_CHECKING:  # the link stack (pymavlink) loads only when a benchmark runs, not for `gcs-planner --help`
    from gcs_planner.mission.encode import VehicleMissions
    from gcs_planner.mission.items import MissionItem
    from gcs_planner.service.results import FleetResult, UploadOptions


@dataclass(frozen=True)
class FaultCase:
    """One link condition (probabilities per datagram, each way; latency one way, ms) and, only when given, a
    client setting other than the defaults (first-exchange retries and timeout)."""

    loss: float
    retries: int | None = None
    timeout_s: float | None = None
    duplicate: float = 0.0
    reorder: float = 0.0
    latency_ms: float = 0.0
    profile: str = "ardupilot"

    @property
    def settings(self) -> str:
        if self.retries is None and self.timeout_s is None:
            return "defaults"
        return ", ".join(x for x in (None if self.retries is None else f"retries {self.retries}",
                                     None if self.timeout_s is None else f"timeout {self.timeout_s * 1000:g} ms") if x)

    @property
    def label(self) -> str:
        extra = ""
        if self.duplicate or self.reorder or self.latency_ms:
            extra = f", dup {self.duplicate:.0%} reorder {self.reorder:.0%} latency {self.latency_ms:g} ms"
        return f"{self.profile} loss {self.loss:.0%}{extra}, {self.settings}"


@dataclass(frozen=True)
class FaultRow:
    """A case's outcome over `runs` runs of `vehicles` x `items`."""

    case: FaultCase
    vehicles: int
    items: int
    runs: int
    accepted: int  # vehicle uploads accepted (read back and verified), over all runs
    success_rate: float  # accepted / (vehicles * runs)
    runs_all_accepted: int
    median_s: float
    max_s: float
    failures: dict[str, int] = field(default_factory=dict)  # result name -> count
    wrong_accepted: int = 0  # accepted but the vehicle holds other items: must stay 0
    messages: int = 0  # our mission-protocol, command and parameter messages the vehicles' sockets read
    needless: int = 0  # of which needless re-sends (sitl_stub.resends)
    round_trip_ms: float | None = None  # median of the vehicles' measured smoothed round trips
    reasons: list[str] = field(default_factory=list)  # the first few failures' reasons (run, vehicle: reason)

    @property
    def needless_share(self) -> float:
        return self.needless / self.messages if self.messages else 0.0


@dataclass(frozen=True)
class ResourceRow:
    vehicles: int
    items: int
    profile: str
    all_accepted: bool
    wall_s: float
    client_cpu_s: float
    stub_cpu_s: float
    client_peak_rss_mib: float
    stub_peak_rss_mib: float
    threads_left: int
    fds_left: int


# ------------------------------------------------------------------ the stub child process
def _stub_main(conn: Any, config: dict[str, Any]) -> None:
    """Child process: run a StubFleet; answer 'stored' (every vehicle's stored mission) and 'usage' requests."""
    from sitl_stub import FleetConfig, StubFleet

    with StubFleet(FleetConfig(**config)) as fleet:
        conn.send((fleet.addresses, fleet.sysids))
        while True:
            cmd = conn.recv()
            if cmd == "stored":
                conn.send([fleet.stored_mission(k) for k in range(len(fleet.sysids))])
            elif cmd == "report":
                conn.send(fleet.report())
            elif cmd == "usage":
                ru = resource.getrusage(resource.RUSAGE_SELF)
                conn.send((ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024.0))
            else:
                break


class _StubProcess:
    """A StubFleet in a spawned child process (its own interpreter lock: the figures are the client's)."""

    def __init__(self, config: dict[str, Any], start_timeout_s: float = 60.0) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_stub_main, args=(child, config), daemon=True)
        self._proc.start()
        child.close()
        if not self._conn.poll(start_timeout_s):
            self.close()
            raise LinkError(f"the simulated fleet ({config.get('vehicles')} vehicles) did not start within "
                            f"{start_timeout_s:g} s")
        try:
            self.addresses, self.sysids = self._conn.recv()
        except EOFError:  # the child died while starting (it printed why on stderr)
            self.close()
            raise LinkError("the simulated fleet process exited while starting") from None

    def ask(self, cmd: str, timeout_s: float = 30.0) -> Any:
        self._conn.send(cmd)
        if not self._conn.poll(timeout_s):
            raise LinkError(f"the simulated fleet did not answer {cmd!r} within {timeout_s:g} s")
        return self._conn.recv()

    def close(self) -> None:
        try:
            self._conn.send("stop")
        except (BrokenPipeError, OSError):
            pass
        self._proc.join(10.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5.0)
        if not self._proc.is_alive():
            self._proc.close()  # releases its sentinel descriptor
        self._conn.close()

    def __enter__(self) -> _StubProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _timed_upload(vehicles: int, missions: VehicleMissions, stub: _StubProcess,
                  opts: UploadOptions) -> tuple[FleetResult, float]:
    """Heartbeats first (untimed, as a ground station is connected before it uploads), then the timed
    concurrent upload + read-back."""
    from gcs_planner.service.backend import NativeBackend
    from gcs_planner.service.upload import upload_fleet
    from gcs_planner.service.upload_bench import bench_targets, same_upload

    targets = bench_targets(stub.addresses, stub.sysids)
    backend = NativeBackend(targets, opts)
    try:
        for t in targets:
            backend.session(t).wait_heartbeat(opts.heartbeat_timeout_s)
        t0 = time.perf_counter()
        res = upload_fleet(same_upload(range(vehicles), missions), targets, opts, backend=backend)
        return res, time.perf_counter() - t0
    finally:
        backend.close()


_SIDE_COUNTERS = ("ignored_unexpected", "ignored_wrong_seq", "ignored_not_partner", "items_while_idle",
                  "denied_while_receiving", "rerequests")


def _vehicle_side(vehicle: dict[str, Any]) -> str:
    """What the simulated vehicle saw of a failed vehicle's transfers: the ones it did not end ACCEPTED and its
    protocol counters (what it ignored or refused), so a rare failure in a long record can be diagnosed."""
    odd = [f"{t.get('direction')} {t.get('mission_type_name')} {t.get('result')}"
           + (f" ({t['reason']})" if t.get("reason") else "")
           for t in vehicle.get("transfers", []) if t.get("result") not in ("ACCEPTED", None)]
    counters = {k: v for k, v in vehicle.get("counters", {}).items() if k in _SIDE_COUNTERS and v}
    return f" [vehicle side: transfers {odd[-4:] or 'all ACCEPTED'}; counters {counters}]"


def _same_items(sent: tuple[MissionItem, ...], stored: list[dict]) -> bool:
    return len(stored) == len(sent) and all(
        (a.command, a.x, a.y) == (b["command"], b["x"], b["y"]) and abs(a.z - (b["z"] or 0.0)) <= 1e-3
        for a, b in zip(sent, stored, strict=True))


def _holds(missions: VehicleMissions, stored: dict[str, Any], profile: str) -> bool:
    """The vehicle holds exactly what was sent: mission (after ArduPilot's home), fence and rally."""
    mission = stored["mission"][1:] if profile == "ardupilot" else stored["mission"]
    return (_same_items(missions.mission, mission) and _same_items(missions.fence, stored["fence"])
            and _same_items(missions.rally, stored["rally"]))


# ------------------------------------------------------------------ faults
def run_fault_case(case: FaultCase, vehicles: int, items: int, runs: int, seed: int = 1) -> FaultRow:
    """`runs` fresh fleets (seed + run) with the case's faults; one concurrent upload + read-back each."""
    from gcs_planner.service.results import UploadOptions
    from gcs_planner.service.upload_bench import bench_missions

    missions = bench_missions(items)
    knobs: dict[str, Any] = {}
    if case.retries is not None:
        knobs["retries"] = case.retries
    if case.timeout_s is not None:
        knobs["timeout_s"] = case.timeout_s
    opts = UploadOptions(feasibility_wait_s=0.0, heartbeat_timeout_s=10.0, **knobs)
    times: list[float] = []
    accepted = all_ok = wrong = messages = needless = 0
    round_trips: list[float] = []
    failures: Counter[str] = Counter()
    reasons: list[str] = []
    for run in range(runs):
        config = {"vehicles": vehicles, "profile": case.profile, "no_space_s": 0.0, "max_items": 100_000,
                  "loss": case.loss, "duplicate": case.duplicate, "reorder": case.reorder,
                  "latency_ms": case.latency_ms, "seed": seed * 1000 + run}
        with _StubProcess(config) as stub:
            res, took = _timed_upload(vehicles, missions, stub, opts)
            times.append(took)
            time.sleep(max(0.2, 2 * case.latency_ms / 1000.0))  # delayed datagrams land before we look
            report = stub.ask("report")
        messages += report["link"]["gcs_messages"]
        needless += report["link"]["needless_resends"]
        ok_here = 0
        for k, v in enumerate(res.vehicles):
            if v.link and v.link.get("round_trip_ms") is not None:
                round_trips.append(float(v.link["round_trip_ms"]))
            if v.accepted:
                ok_here += 1
                if not _holds(missions, report["vehicles"][k], case.profile):
                    wrong += 1
            else:
                failures[v.result] += 1
                if len(reasons) < MAX_REASONS:
                    reasons.append(f"run {run}, vehicle {v.vehicle_id}: {v.result}: {v.reason}"
                                   f"{_vehicle_side(report['vehicles'][k])}")
        accepted += ok_here
        all_ok += ok_here == vehicles
    return FaultRow(case=case, vehicles=vehicles, items=items, runs=runs, accepted=accepted,
                    success_rate=round(accepted / (vehicles * runs), 4), runs_all_accepted=all_ok,
                    median_s=round(statistics.median(times), 2), max_s=round(max(times), 2),
                    failures=dict(failures), wrong_accepted=wrong, messages=messages, needless=needless,
                    round_trip_ms=round(statistics.median(round_trips), 2) if round_trips else None,
                    reasons=reasons)


# (case, wall time goal s per run) of the lossy-link issue, on the default settings
GOALS_S = {(0.1, 0.0, "ardupilot"): 10.0, (0.1, 0.0, "px4"): 10.0, (0.3, 0.0, "ardupilot"): 70.0,
           (0.3, 0.0, "px4"): 45.0}
NEEDLESS_GOAL = 0.10  # at 200 ms latency and 10 % loss
FLOOR_EXTRA_REQUESTS = 11  # besides the N mission items: ArduPilot's home at seq 0, 8 fence vertices, 2 rally points
MAX_REASONS = 5


def default_cases(profile: str = "ardupilot") -> list[FaultCase]:
    """Loss 0 / 10 / 30 % each way; 200 ms latency with 10 % loss; and that with 10 % duplication and
    reordering on top. All on the client's defaults."""
    return [FaultCase(0.0, profile=profile), FaultCase(0.1, profile=profile), FaultCase(0.3, profile=profile),
            FaultCase(0.1, latency_ms=200.0, profile=profile),
            FaultCase(0.1, duplicate=0.1, reorder=0.1, latency_ms=200.0, profile=profile)]


ARDUPILOT_REREQUEST_S = 1.0  # ArduPilot re-requests an item after 1 s (MissionItemProtocol, + stream slowdown)


def rerequest_floor_s(loss: float, requests: int, vehicles: int, trials: int = 4000,
                      retry_s: float = ARDUPILOT_REREQUEST_S, seed: int = 1) -> tuple[float, float]:
    """(median s, 95th percentile s) over `trials` simulated uploads of the slowest vehicle's time spent waiting for
    its own re-requests, for `vehicles` vehicles each sending `requests` item requests over a link that loses
    `loss` of the datagrams each way.

    Why a floor: when the vehicle's MISSION_REQUEST is lost, the vehicle holds our last item and waits for its own
    timer (ArduPilot: 1 s) to ask again; no message of the mission protocol makes it ask sooner. Each request is
    lost with probability `loss` (again on each re-request), independently of what the ground station does."""
    import numpy as np

    if not 0 <= loss < 1 or requests < 1 or vehicles < 1:
        raise ValueError("rerequest_floor_s: need 0 <= loss < 1, requests >= 1, vehicles >= 1")
    rng = np.random.default_rng(seed)
    lost = rng.geometric(1.0 - loss, size=(trials, vehicles, requests)) - 1
    worst = lost.sum(axis=2).max(axis=1) * retry_s
    return float(np.median(worst)), float(np.percentile(worst, 95))


def goal_notes(rows: Sequence[FaultRow]) -> list[str]:
    """One line per goal of the issue that the rows can judge: met or not, with the figure (for ArduPilot, with
    the floor its own re-request timer sets: `rerequest_floor_s`)."""
    notes = []
    for r in rows:
        c = r.case
        if c.retries is not None or c.timeout_s is not None or c.duplicate or c.reorder:
            continue
        goal = GOALS_S.get((c.loss, c.latency_ms, c.profile))
        if goal is not None:
            ok = r.max_s <= goal and r.success_rate == 1.0 and r.wrong_accepted == 0
            floor = ""
            if c.profile == "ardupilot" and c.loss > 0:
                med, p95 = rerequest_floor_s(c.loss, r.items + FLOOR_EXTRA_REQUESTS, r.vehicles)
                floor = (f"; ArduPilot's own 1 s re-requests alone make the slowest vehicle wait {med:.0f} s "
                         f"(median; 95th percentile {p95:.0f} s)")
            notes.append(f"{c.profile} {c.loss:.0%} loss: every run <= {goal:g} s with 100 % accepted: "
                         f"{'met' if ok else 'NOT met'} (max {r.max_s:.1f} s, {r.success_rate:.1%} over {r.runs} runs"
                         f"{floor})")
        elif c.latency_ms == 200.0 and c.loss == 0.1:
            ok = r.success_rate == 1.0 and r.needless_share <= NEEDLESS_GOAL
            notes.append(f"{c.profile} 200 ms latency, 10 % loss: 100 % accepted and <= {NEEDLESS_GOAL:.0%} needless "
                         f"re-sends: {'met' if ok else 'NOT met'} ({r.success_rate:.1%}, {r.needless_share:.1%})")
    return notes


def bench_faults(cases: Sequence[FaultCase], vehicles: int = 10, items: int = 100, runs: int = 3,
                 parallel: int = 4, progress: Any = None) -> list[FaultRow]:
    """Every case (side by side, at most `parallel` at once); rows in the order of `cases`."""
    if vehicles < 1 or items < 1 or runs < 1:
        raise ScenarioError(f"bench: vehicles, items and runs must be >= 1, got {vehicles}, {items}, {runs}")

    def one(case: FaultCase) -> FaultRow:
        row = run_fault_case(case, vehicles, items, runs)
        if progress is not None:
            progress(row)
        return row

    # the slow cases (latency, then loss) start first so the side-by-side run ends soonest; rows keep case order
    order = sorted(range(len(cases)), key=lambda k: (-cases[k].latency_ms, -cases[k].loss))
    with ThreadPoolExecutor(max_workers=max(1, parallel)) as pool:
        done = dict(zip(order, pool.map(one, [cases[k] for k in order]), strict=True))
    return [done[k] for k in range(len(cases))]


# ------------------------------------------------------------------ resources
def _fds() -> int:
    try:
        return len(os.listdir("/proc/self/fd"))
    except OSError:
        return -1


def bench_resources(vehicles: int = 50, items: int = 200, profile: str = "px4") -> ResourceRow:
    """One upload + read-back of `items` to each of `vehicles` at once; CPU, memory, leftovers."""
    from gcs_planner.mission.encode import VehicleMissions
    from gcs_planner.service.results import UploadOptions
    from gcs_planner.service.upload_bench import bench_mission

    mission = VehicleMissions(0, bench_mission(items), (), ())
    opts = UploadOptions(mission_only=True, feasibility_wait_s=0.0, heartbeat_timeout_s=20.0)
    config = {"vehicles": vehicles, "profile": profile, "no_space_s": 0.0, "max_items": 100_000}
    with _StubProcess(config) as stub:
        threads0, fds0 = threading.active_count(), _fds()  # the client's own threads and sockets only
        cpu_stub0, _ = stub.ask("usage")
        ru0 = resource.getrusage(resource.RUSAGE_SELF)
        res, wall = _timed_upload(vehicles, mission, stub, opts)
        ru1 = resource.getrusage(resource.RUSAGE_SELF)
        cpu_stub1, rss_stub = stub.ask("usage")
        time.sleep(0.2)
        threads_left, fds_left = threading.active_count() - threads0, _fds() - fds0
    return ResourceRow(vehicles=vehicles, items=items, profile=profile, all_accepted=res.all_accepted,
                       wall_s=round(wall, 3),
                       client_cpu_s=round(ru1.ru_utime + ru1.ru_stime - ru0.ru_utime - ru0.ru_stime, 3),
                       stub_cpu_s=round(cpu_stub1 - cpu_stub0, 3), client_peak_rss_mib=round(ru1.ru_maxrss / 1024, 1),
                       stub_peak_rss_mib=round(rss_stub, 1), threads_left=threads_left, fds_left=fds_left)


# ------------------------------------------------------------------ rendering and CLI
def render_faults(rows: Sequence[FaultRow]) -> str:
    lines = ["| profile | loss each way | dup / reorder / latency | settings | vehicles x items | runs | "
             "success rate | runs all accepted | median s | max s | round trip ms | needless re-sends | failures | "
             "wrong accepted |",
             "| --- | ---: | --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: |"]
    for r in rows:
        c = r.case
        extra = (f"{c.duplicate:.0%} / {c.reorder:.0%} / {c.latency_ms:g} ms"
                 if c.duplicate or c.reorder or c.latency_ms else "-")
        fails = ", ".join(f"{k} {v}" for k, v in sorted(r.failures.items())) or "-"
        rtt = "-" if r.round_trip_ms is None else f"{r.round_trip_ms:.1f}"
        lines.append(f"| {c.profile} | {c.loss:.0%} | {extra} | {c.settings} | {r.vehicles} x {r.items} | {r.runs} | "
                     f"{r.success_rate:.1%} | {r.runs_all_accepted}/{r.runs} | {r.median_s:.1f} | {r.max_s:.1f} | "
                     f"{rtt} | {r.needless_share:.1%} of {r.messages} | {fails} | {r.wrong_accepted} |")
    return "\n".join(lines)


def render_resources(row: ResourceRow) -> str:
    return ("| vehicles x items | profile | all accepted | wall s | client CPU s | stub CPU s | client peak RSS MiB | "
            "stub peak RSS MiB | threads left | fds left |\n| --- | --- | :---: | ---: | ---: | ---: | ---: | ---: | "
            "---: | ---: |\n"
            f"| {row.vehicles} x {row.items} | {row.profile} | {'yes' if row.all_accepted else 'NO'} | "
            f"{row.wall_s:.2f} | {row.client_cpu_s:.2f} | {row.stub_cpu_s:.2f} | {row.client_peak_rss_mib:.0f} | "
            f"{row.stub_peak_rss_mib:.0f} | {row.threads_left} | {row.fds_left} |")


def _floats(text: str, what: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ScenarioError(f"bench: {what} must be comma-separated numbers, got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("reliability benchmark")
    g.add_argument("--faults", action="store_true", help="uploads over lossy / duplicating / slow links")
    g.add_argument("--resources", action="store_true", help="one big fleet upload: CPU, memory, leftovers")
    g.add_argument("--fault-vehicles", type=int, default=10, help="vehicles per faulty fleet [10]")
    g.add_argument("--fault-items", type=int, default=100, help="mission items per vehicle [100]")
    g.add_argument("--fault-runs", type=int, default=3, help="runs per case [3]")
    g.add_argument("--fault-profiles", default="ardupilot", help="stub profiles, comma-separated [ardupilot]")
    g.add_argument("--loss", default=None, help="custom grid: loss levels, e.g. 0,0.1,0.3 (default settings)")
    g.add_argument("--latency-ms", default="0", help="custom grid: one-way latencies, ms [0]")
    g.add_argument("--retries-grid", default=None, help="custom grid: first-exchange retries to try instead of "
                                                        "the default")
    g.add_argument("--timeout-ms-grid", default=None, help="custom grid: first-exchange timeouts, ms, instead of "
                                                           "the default")
    g.add_argument("--parallel", type=int, default=4, help="cases run side by side [4]")
    g.add_argument("--resource-vehicles", type=int, default=50, help="vehicles for --resources [50]")
    g.add_argument("--resource-items", type=int, default=200, help="items per vehicle for --resources [200]")


def run_reliability_bench(args: argparse.Namespace) -> int:
    """Run what args ask for; print markdown (or --json); write args.out (file or dir) as JSON. Exit 0 when no
    vehicle was ever reported accepted with a wrong mission and the resource run left nothing behind."""
    faults, resources = bool(getattr(args, "faults", False)), bool(getattr(args, "resources", False))
    if not faults and not resources:
        faults = resources = True
    out: dict[str, Any] = {"machine": {"nproc": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                                       else os.cpu_count()}}
    ok = True
    text: list[str] = []
    if faults:
        profiles = [p.strip() for p in str(args.fault_profiles).split(",") if p.strip()]
        for p in profiles:
            if p not in ("ardupilot", "px4"):
                raise ScenarioError(f"bench: unknown profile {p!r} (ardupilot, px4)")
        if args.loss is None:
            cases = [c for p in profiles for c in default_cases(p)]
        else:
            retries: list[int | None] = ([None] if args.retries_grid is None else
                                         [int(r) for r in _floats(args.retries_grid, "--retries-grid")])
            timeouts: list[float | None] = ([None] if args.timeout_ms_grid is None else
                                            [t / 1000.0 for t in _floats(args.timeout_ms_grid, "--timeout-ms-grid")])
            cases = [FaultCase(loss, r, timeout_s=t, latency_ms=lat, profile=p) for p in profiles
                     for loss in _floats(args.loss, "--loss") for lat in _floats(args.latency_ms, "--latency-ms")
                     for r in retries for t in timeouts]

        def show(row: FaultRow) -> None:
            if not getattr(args, "json", False):
                print(f"  {row.case.label}: {row.success_rate:.1%} accepted, median {row.median_s:.1f} s",
                      file=sys.stderr, flush=True)

        rows = bench_faults(cases, args.fault_vehicles, args.fault_items, args.fault_runs, args.parallel, show)
        ok = ok and all(r.wrong_accepted == 0 for r in rows)
        out["faults"] = [asdict(r) for r in rows]
        text.append(f"faulty links: {args.fault_vehicles} vehicles, each a fence, rally points and a "
                    f"{args.fault_items}-item mission, uploaded and read back (and the fence enabled), stub in a "
                    f"child process per case\n" + render_faults(rows) + "\n\n" + "\n".join(goal_notes(rows))
                    + "".join(f"\nfailure, {r.case.label}: {why[:300]}" for r in rows for why in r.reasons))
    if resources:
        row = bench_resources(args.resource_vehicles, args.resource_items)
        ok = ok and row.all_accepted and row.threads_left <= 0 and row.fds_left <= 0
        out["resources"] = asdict(row)
        text.append("one big fleet upload\n" + render_resources(row))
    dest = getattr(args, "out", None)
    if dest:
        path = Path(dest)
        if path.suffix == ".json":
            write_json_atomic(path, out)
        else:
            from gcs_planner.records import write_record

            write_record(path, "Reliability benchmark", "\n\n".join(text), out,
                         getattr(args, "command_line", "gcs-planner bench --faults"))
    print(json.dumps(out, indent=1) if getattr(args, "json", False) else "\n\n".join(text))
    return 0 if ok else 1


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcs_planner.service.reliability_bench",
                                     description=__doc__.splitlines()[0])
    add_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.add_argument("--out", default=None, help="write the JSON here (file or directory)")
    args = parser.parse_args(argv)
    try:
        return run_reliability_bench(args)
    except (ScenarioError, LinkError) as exc:
        print(f"reliability_bench: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
