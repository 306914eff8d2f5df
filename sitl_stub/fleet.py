"""StubFleet: N simulated vehicles served by one thread (a selectors loop plus a shared simulated clock).

The loop waits on every vehicle socket at once, delivers delayed datagrams (latency/reorder faults), and every
TICK_S of real time advances the simulated clock by TICK_S * speedup in sub-steps of at most SIM_STEP_S, sampling
the fleet's minimum pairwise distance at each sub-step. A lock guards vehicle state so `report()` can be called
from any thread.
"""

from __future__ import annotations

import heapq
import itertools
import json
import math
import os
import selectors
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pymap3d

from sitl_stub.config import FleetConfig, resolve
from sitl_stub.faults import FaultInjector, FaultSpec
from sitl_stub.validation import LocalFrame
from sitl_stub.vehicle import Vehicle

TICK_S = 0.02
SIM_STEP_S = 0.1
MAX_SIM_PER_TICK_S = 30.0  # if the loop falls behind, simulated time slows down rather than spiralling
_RECV_BATCH = 256


class StubFleet:
    """A fleet of simulated vehicles on 127.0.0.1 UDP sockets; use as a context manager."""

    def __init__(self, config: FleetConfig) -> None:
        self.config = config
        self.settings = resolve(config)
        self.addresses: list[tuple[str, int]] = []
        self.sysids: list[int] = [s.sysid for s in self.settings]
        self._vehicles: list[Vehicle] = []
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._selector: selectors.BaseSelector | None = None
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._counter = itertools.count()
        self.sim_time_s = 0.0
        self.min_separation_m: float | None = None
        self.min_separation_pair: tuple[int, int] | None = None
        self.min_separation_sim_time_s: float | None = None
        self.samples = 0
        self.loop_errors = 0
        first = self.settings[0]
        self.frame = LocalFrame(first.home_lat_deg, first.home_lon_deg, first.home_alt_amsl_m)
        self._started = False
        self._stopped = False

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> StubFleet:
        """Bind every vehicle socket and start the loop thread; raises OSError if a port cannot be bound."""
        if self._started:
            return self
        cfg = self.config
        boot_s = time.monotonic()
        spec = FaultSpec(cfg.loss, cfg.duplicate, cfg.reorder, cfg.latency_ms)
        try:
            for s in self.settings:
                faults = FaultInjector(spec, cfg.seed * 1000 + s.index) if spec.active else None
                # NO_SPACE after boot lasts no_space_s of the vehicle's (simulated) time, as in ArduPilot SITL
                self._vehicles.append(Vehicle(s, cfg.host, self.frame, boot_s, cfg.no_space_s / cfg.speedup, faults,
                                              cfg.signing_key, cfg.gcs, self._schedule,
                                              navigator_delay_s=cfg.navigator_delay_s))
        except OSError:
            for v in self._vehicles:
                v.close()
            self._vehicles.clear()
            raise
        self.addresses = [v.address for v in self._vehicles]
        self._selector = selectors.DefaultSelector()
        for v in self._vehicles:
            self._selector.register(v.sock, selectors.EVENT_READ, v)
        self._started = True
        self._thread = threading.Thread(target=self._run, name="sitl-stub-fleet", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the loop, join the thread, close every socket, write the report if report_path is set."""
        if not self._started or self._stopped:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        self._stopped = True
        with self._lock:
            if self._selector is not None:
                self._selector.close()
            for v in self._vehicles:
                v.close()
        if self.config.report_path:
            write_json_atomic(Path(self.config.report_path), self.report())

    def __enter__(self) -> StubFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ------------------------------------------------------------------ queries (any thread)
    def report(self) -> dict:
        """A consistent snapshot: per-vehicle transfers, stored items, flight, counters, link (needless re-sends
        of the ground station); fleet separation and link totals."""
        with self._lock:
            vehicles = [v.snapshot(p) for v, p in zip(self._vehicles, self._positions(), strict=True)]
            return {
                "fleet": {"vehicles": len(self.settings), "speedup": self.config.speedup,
                          "sim_time_s": round(self.sim_time_s, 3),
                          "min_separation_m": None if self.min_separation_m is None
                          else round(self.min_separation_m, 3),
                          "min_separation_pair": None if self.min_separation_pair is None
                          else [self.sysids[self.min_separation_pair[0]], self.sysids[self.min_separation_pair[1]]],
                          "min_separation_sim_time_s": self.min_separation_sim_time_s,
                          "separation_samples": self.samples, "loop_errors": self.loop_errors,
                          "origin": {"lat": self.frame.lat_deg, "lon": self.frame.lon_deg,
                                     "alt_amsl_m": self.frame.alt_amsl_m}},
                "link": {"gcs_messages": sum(v["link"]["gcs_messages"] for v in vehicles),
                         "needless_resends": sum(v["link"]["needless_resends"] for v in vehicles)},
                "vehicles": vehicles,
            }

    def link_stats(self) -> list[dict]:
        """Per vehicle: tracked GCS messages read from its socket and how many were needless re-sends (a copy
        that arrived while the answer to an earlier copy was on its way; see sitl_stub.resends)."""
        with self._lock:
            return [{"index": v.index, "sysid": v.sysid, "gcs_messages": v.resends.gcs_messages,
                     "needless_resends": v.resends.needless_resends} for v in self._vehicles]

    def _positions(self) -> list[tuple[float, float, float]]:
        """Every vehicle's (lat, lon, alt_amsl) in one vectorised conversion (pymap3d is slow per call)."""
        if not self._vehicles:
            return []
        enu = np.array([v.flight.pos for v in self._vehicles], dtype=float)
        lat, lon, alt = pymap3d.enu2geodetic(enu[:, 0], enu[:, 1], enu[:, 2], self.frame.lat_deg,
                                             self.frame.lon_deg, self.frame.alt_amsl_m)
        return [(float(a), float(b), float(c)) for a, b, c in zip(lat, lon, alt, strict=True)]

    def wait_until(self, predicate: Callable[[dict], bool], timeout_s: float) -> bool:
        """Poll predicate(report()) every 50 ms until true (True) or timeout_s elapses (False)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate(self.report()):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)

    def stored_mission(self, index: int, mission_type: int = 0) -> list[dict]:
        """Stored items of vehicle `index` (mission 0, fence 1, rally 2) as dicts (NaN -> None)."""
        with self._lock:
            v = self._vehicles[index]
            return [it.to_dict() for it in v.server.stores[mission_type]]

    def vehicle(self, index: int) -> Vehicle:
        """Direct access for tests (only touch it while holding `lock`)."""
        return self._vehicles[index]

    @property
    def lock(self) -> threading.RLock:
        return self._lock

    # ------------------------------------------------------------------ loop
    def _schedule(self, when_s: float, action: Callable[[], None]) -> None:
        heapq.heappush(self._heap, (when_s, next(self._counter), action))

    def _run(self) -> None:
        assert self._selector is not None
        next_tick = time.monotonic()
        last_tick = next_tick
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = max(0.0, next_tick - now)
            if self._heap:
                timeout = min(timeout, max(0.0, self._heap[0][0] - now))
            try:
                events = self._selector.select(timeout)
            except (OSError, ValueError):
                self.loop_errors += 1
                time.sleep(TICK_S)
                continue
            with self._lock:
                try:
                    now = time.monotonic()
                    for key, _ in events:
                        self._drain(key.data, now)
                    while self._heap and self._heap[0][0] <= now:
                        _, _, action = heapq.heappop(self._heap)
                        action()
                    if now >= next_tick:
                        self._tick(now, now - last_tick)
                        last_tick = now
                        next_tick = max(next_tick + TICK_S, now + TICK_S / 4)
                except Exception:  # noqa: BLE001 - the loop must survive anything a vehicle does
                    self.loop_errors += 1

    def _drain(self, vehicle: Vehicle, now: float) -> None:
        for _ in range(_RECV_BATCH):
            try:
                data, addr = vehicle.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                vehicle.counters["send_errors"] += 1  # e.g. ICMP port unreachable surfaced on recv
                return
            addr = addr[:2]
            # stamped as read, before the inbound faults: a duplicate the link makes is still one arrival
            received = vehicle.arrive(data, addr, time.monotonic())
            if vehicle.faults is None:
                vehicle.deliver(received, addr, now)
                continue
            for when in vehicle.faults.deliveries(now):
                if when <= now:
                    vehicle.deliver(received, addr, now)
                else:
                    self._schedule(when, lambda v=vehicle, r=received, a=addr, t=when: v.deliver(r, a, t))

    def _tick(self, now: float, real_dt: float) -> None:
        sim_dt = min(real_dt * self.config.speedup, MAX_SIM_PER_TICK_S)
        flying = [v for v in self._vehicles if v.flight.phase != "ground"]
        if flying:
            steps = max(1, math.ceil(sim_dt / SIM_STEP_S - 1e-9))
            h = sim_dt / steps
            # A vehicle started between two ticks is flown only from its start (not from the previous tick):
            # otherwise starts 1 ms apart could land in different ticks, seconds of simulated time apart.
            tick_start = now - real_dt
            late = {}
            for v in flying:
                t0 = v.started_at_real_s
                v.started_at_real_s = None
                if t0 is not None and t0 > tick_start and real_dt > 0:
                    late[id(v)] = min(1.0, (t0 - tick_start) / real_dt) * sim_dt
            for k in range(steps):
                for v in flying:
                    if late and late.get(id(v), 0.0) >= (k + 1) * h:
                        continue
                    v.sim_step(h, now, self.sim_time_s + h)
                self.sim_time_s += h
                self._sample_separation()
        else:
            self.sim_time_s += sim_dt
        for v in self._vehicles:
            v.tick(now, self.sim_time_s)

    def _sample_separation(self) -> None:
        n = len(self._vehicles)
        if n < 2:
            return
        pos = np.array([v.flight.pos for v in self._vehicles])
        air = np.array([v.flight.airborne for v in self._vehicles])
        if not air.any():
            return
        diff = pos[:, None, :] - pos[None, :, :]
        dist = np.sqrt((diff * diff).sum(axis=2))
        mask = (air[:, None] | air[None, :]) & ~np.eye(n, dtype=bool)
        if not mask.any():
            return
        dist = np.where(mask, dist, np.inf)
        k = int(np.argmin(dist))
        i, j = divmod(k, n)
        d = float(dist[i, j])
        self.samples += 1
        if self.min_separation_m is None or d < self.min_separation_m:
            self.min_separation_m = d
            self.min_separation_pair = (min(i, j), max(i, j))
            self.min_separation_sim_time_s = round(self.sim_time_s, 3)


def write_json_atomic(path: Path, data: dict) -> None:
    """Write JSON to a temporary file in the same directory and rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=2, allow_nan=False, default=str)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
