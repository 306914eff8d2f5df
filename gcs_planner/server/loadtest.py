"""Load test of the planner service: N concurrent clients post the same scenario to a warm service.

    python -m gcs_planner.server.loadtest --out docs/bench/service

Starts `gcs-planner serve --port 0` on loopback with a fresh store in a child process (or uses --url), plans the
scenario once (the cold request: planning in the worker process), then `--clients` clients each post it
`--requests` times back to back (one thread and keep-alive connection each, httpx). A warm request is answered
from the store: the scenario is parsed and validated as the CLI does, its content hash names the stored plan.
Every latency is taken by the client, request sent to answer read, so it includes the client's own share of the
two cores.
Writes DIR/bench.md and DIR/bench.json (gcs_planner.records). Goal: median <= 50 ms and p95 <= 100 ms per
request under 20 clients with no error. Traffic goes to loopback only; the run is bounded in count and time.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

GOAL_MEDIAN_MS = 50.0
GOAL_P95_MS = 100.0
GOAL_CLIENTS = 20
REQUEST_TIMEOUT_S = 30.0
START_TIMEOUT_S = 60.0
MAX_RUN_S = 600.0
# TCP_NODELAY, as browsers and curl set it: httpcore writes a request's head and body apart, and without it the
# body waits for the ACK of the head (Nagle), which the server's delayed ACK holds back ~40 ms on Linux
NODELAY = [(6, 1, 1)]  # (IPPROTO_TCP, TCP_NODELAY, 1)


def _percentile(values: list[float], q: float) -> float:
    """The q-quantile (0..1) by linear interpolation between order statistics."""
    s = sorted(values)
    if not s:
        return float("nan")
    k = (len(s) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


class _Service:
    """`gcs-planner serve --port 0` in a child process, with a store of its own; stopped on exit."""

    def __init__(self, store: Path) -> None:
        self._log = tempfile.TemporaryFile()
        cmd = [sys.executable, "-m", "gcs_planner.cli.main", "serve", "--port", "0", "--store", str(store), "--json"]
        env = dict(os.environ, MPLBACKEND="Agg")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self._log, text=True, env=env)
        line = ""
        deadline = time.monotonic() + START_TIMEOUT_S
        while not line and time.monotonic() < deadline and self.proc.poll() is None:
            line = self.proc.stdout.readline() if self.proc.stdout is not None else ""
        if not line:
            self.stop()
            raise RuntimeError(f"the service did not start: {self.log()[-2000:]}")
        self.url = str(json.loads(line)["url"])

    def log(self) -> str:
        self._log.seek(0)
        return self._log.read().decode("utf-8", "replace")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def _load(url: str, body: bytes, clients: int, requests: int) -> dict[str, Any]:
    """`clients` threads, each with its own keep-alive httpx.Client, posting `requests` times back to back.

    Threads of synchronous clients, not one asyncio client: on two shared cores the client's own CPU is part of
    every latency, and httpx's async stack costs ~4 ms of CPU per request against ~0.7 ms for its sync one."""
    import threading

    import httpx

    latencies: list[float] = []
    errors: list[str] = []
    ids: set[str] = set()
    lock = threading.Lock()
    headers = {"content-type": "application/toml"}
    start = threading.Barrier(clients + 1)

    def one_client() -> None:
        mine: list[float] = []
        bad: list[str] = []
        seen: set[str] = set()
        with httpx.Client(base_url=url, timeout=REQUEST_TIMEOUT_S,
                          transport=httpx.HTTPTransport(socket_options=NODELAY)) as client:
            client.get("/api/health")  # the connection is open before the clock starts, as a warm client's is
            start.wait(START_TIMEOUT_S)
            deadline = time.monotonic() + MAX_RUN_S
            for _ in range(requests):
                if time.monotonic() > deadline:
                    bad.append("the run's time bound was reached")
                    break
                t0 = time.perf_counter()
                try:
                    r = client.post("/api/plans", params={"wait": "1"}, content=body, headers=headers)
                    data = r.json()
                except Exception as exc:  # counted, never raised: the figure is how many failed
                    bad.append(f"{type(exc).__name__}: {exc}")
                    continue
                mine.append(time.perf_counter() - t0)
                if r.status_code != 200 or data.get("cached") is not True:
                    bad.append(f"HTTP {r.status_code}: {str(data)[:200]}")
                else:
                    seen.add(str(data["id"]))
        with lock:
            latencies.extend(mine)
            errors.extend(bad)
            ids.update(seen)

    threads = [threading.Thread(target=one_client, name=f"client-{k}", daemon=True) for k in range(clients)]
    for th in threads:
        th.start()
    start.wait(START_TIMEOUT_S)
    t0 = time.perf_counter()
    for th in threads:
        th.join(MAX_RUN_S + REQUEST_TIMEOUT_S)
    wall = time.perf_counter() - t0
    ms = [x * 1000.0 for x in latencies]
    return {"clients": clients, "requests": clients * requests, "answered": len(ms), "errors": len(errors),
            "error_samples": errors[:5], "plan_ids": sorted(ids), "wall_s": round(wall, 3),
            "throughput_rps": round(len(ms) / wall, 1) if wall > 0 else None,
            "median_ms": round(statistics.median(ms), 2) if ms else None,
            "p95_ms": round(_percentile(ms, 0.95), 2) if ms else None,
            "p99_ms": round(_percentile(ms, 0.99), 2) if ms else None,
            "max_ms": round(max(ms), 2) if ms else None, "min_ms": round(min(ms), 2) if ms else None}


def _cold(url: str, body: bytes) -> dict[str, Any]:
    import httpx

    with httpx.Client(base_url=url, timeout=300.0, transport=httpx.HTTPTransport(socket_options=NODELAY)) as c:
        t0 = time.perf_counter()
        r = c.post("/api/plans", params={"wait": "1"}, content=body, headers={"content-type": "application/toml"})
        cold_s = time.perf_counter() - t0
        data = r.json()
        if r.status_code not in (200, 201):
            raise RuntimeError(f"the cold request failed: HTTP {r.status_code}: {data}")
        # a few sequential warm requests: the figure one client sees alone
        alone = []
        for _ in range(20):
            t1 = time.perf_counter()
            c.post("/api/plans", params={"wait": "1"}, content=body, headers={"content-type": "application/toml"})
            alone.append((time.perf_counter() - t1) * 1000.0)
    return {"status": r.status_code, "cold_s": round(cold_s, 3), "plan_id": data["id"],
            "planning_s": data.get("planning_s"), "verified": data.get("verified"),
            "single_client_median_ms": round(statistics.median(alone), 2)}


def run(scenario: Path, clients: int, requests: int, url: str | None = None) -> dict[str, Any]:
    """Cold request, then the load; starts (and stops) its own service unless `url` is given."""
    body = scenario.read_bytes()
    service = None
    with tempfile.TemporaryDirectory(prefix="gcs-loadtest-") as tmp:
        if url is None:
            service = _Service(Path(tmp) / "store")
            url = service.url
        try:
            cold = _cold(url, body)
            load = _load(url, body, clients, requests)
        finally:
            if service is not None:
                service.stop()
    return {"scenario": str(scenario), "url_kind": "own child process" if service is not None else "given",
            "cold": cold, "load": load}


def table(result: dict[str, Any]) -> tuple[str, bool]:
    """The record's table and whether the goal is met."""
    c, ld = result["cold"], result["load"]
    goal = (ld["clients"] >= GOAL_CLIENTS and ld["errors"] == 0 and ld["median_ms"] is not None
            and ld["median_ms"] <= GOAL_MEDIAN_MS and ld["p95_ms"] <= GOAL_P95_MS)
    name = Path(result["scenario"]).stem
    lines = [
        "service load test: POST /api/plans?wait=1 of one scenario, warm service (answered from its store), "
        "keep-alive httpx clients, loopback, service in a child process",
        "| scenario | clients | requests | errors | median ms | p95 ms | p99 ms | max ms | requests/s "
        "| one client alone ms | cold plan s |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
        f"| {name} | {ld['clients']} | {ld['requests']} | {ld['errors']} | {ld['median_ms']:.1f} | {ld['p95_ms']:.1f} "
        f"| {ld['p99_ms']:.1f} | {ld['max_ms']:.1f} | {ld['throughput_rps']:.0f} | {c['single_client_median_ms']:.1f} "
        f"| {c['cold_s']:.2f} |",
        f"goal median <= {GOAL_MEDIAN_MS:g} ms and p95 <= {GOAL_P95_MS:g} ms under {GOAL_CLIENTS} clients, no error: "
        + ("met" if goal else f"NOT met (median {ld['median_ms']} ms, p95 {ld['p95_ms']} ms, {ld['errors']} errors)"),
    ]
    return "\n".join(lines), goal


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcs_planner.server.loadtest", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", type=Path, default=None, help="scenario TOML [missions/paper-5.toml]")
    parser.add_argument("--clients", type=int, default=GOAL_CLIENTS, help=f"concurrent clients [{GOAL_CLIENTS}]")
    parser.add_argument("--requests", type=int, default=100, help="requests per client [100]")
    parser.add_argument("--url", default=None, help="a running service on loopback (default: start one)")
    parser.add_argument("--out", type=Path, default=None, help="write DIR/bench.md and DIR/bench.json")
    args = parser.parse_args(argv)
    if not 1 <= args.clients <= 200 or not 1 <= args.requests <= 10000:
        parser.error("--clients must be 1-200 and --requests 1-10000")
    if args.url is not None:
        from urllib.parse import urlsplit

        from gcs_planner.server.serving import is_loopback

        if not is_loopback(urlsplit(args.url).hostname or ""):
            parser.error("--url must be a loopback address: the load test sends traffic to this machine only")
    scenario = args.scenario
    if scenario is None:
        from gcs_planner.service.fly import default_scenario_path

        scenario = default_scenario_path()
    result = run(scenario, args.clients, args.requests, args.url)
    text, goal = table(result)
    print(text)
    if args.out is not None:
        from gcs_planner.records import write_record

        command = "python -m gcs_planner.server.loadtest " + shlex.join(list(argv if argv is not None else
                                                                             sys.argv[1:]))
        write_record(args.out, "Service load test", text, {**result, "goal_met": goal}, command)
        print(f"wrote {args.out}/bench.md and bench.json")
    return 0 if goal else 1


if __name__ == "__main__":
    raise SystemExit(main())
