"""FaultyRelay: a lossy UDP relay between a ground station and a real autopilot, both on 127.0.0.1.

The stub applies its link faults at its own sockets; a real autopilot (ArduCopter SITL) has no such knob, so the
relay sits on the wire and applies the same seeded faults (sitl_stub.faults) to each direction:

    autopilot --serial0 udpclient:127.0.0.1:VEHICLE_PORT  ->  relay  ->  ground station (udpin:127.0.0.1:P)

The autopilot sends to `vehicle_port`; the relay learns the autopilot's address from its first datagram and
forwards what it sends, after the faults, from a second (ephemeral) socket to `forward_to`. What the ground station
sends back to that socket goes, after the faults of the other direction, to the autopilot from `vehicle_port`
(a udpclient link only takes datagrams from the address it sends to). One daemon thread, one selector, a heap of
scheduled deliveries; every wait is bounded.

    python -m sitl_stub.relay --listen-port 14560 --forward-to 127.0.0.1:14550 --loss 0.3 --latency-ms 200 --seed 1
"""

from __future__ import annotations

import argparse
import heapq
import ipaddress
import itertools
import json
import math
import selectors
import signal
import socket
import sys
import threading
import time
from collections.abc import Sequence

from sitl_stub.config import StubConfigError
from sitl_stub.faults import FaultInjector, FaultSpec

Addr = tuple[str, int]
SELECT_S = 0.02  # the longest the loop sleeps: close() and scheduled deliveries wait at most this long
JOIN_S = 2.0
MAX_QUEUED = 65_536  # scheduled datagrams kept at most (a bound on memory at high rate x long latency)
_RECV_BATCH = 256
_MAX_LATENCY_MS = 10_000.0
DIRECTIONS = ("to_gcs", "to_vehicle")


class RelayConfigError(StubConfigError):
    """Bad relay settings (names the setting and the offending value)."""


def check_spec(spec: FaultSpec) -> FaultSpec:
    """The spec if every probability is in [0, 1] and latency_ms in [0, 10000]; else RelayConfigError."""
    for name in ("loss", "duplicate", "reorder"):
        value = getattr(spec, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and 0.0 <= value <= 1.0):
            raise RelayConfigError(f"{name} must be a probability in [0, 1], got {value!r}")
    lat = spec.latency_ms
    if not (isinstance(lat, int | float) and math.isfinite(lat) and 0.0 <= lat <= _MAX_LATENCY_MS):
        raise RelayConfigError(f"latency_ms must be in [0, {_MAX_LATENCY_MS:g}], got {lat!r}")
    return spec


def check_loopback(addr: Addr, what: str = "forward_to") -> Addr:
    """(127.x.x.x, port 1..65535) with 'localhost' spelled 127.0.0.1: the relay talks to this machine only."""
    try:
        host, port = addr
    except (TypeError, ValueError):
        raise RelayConfigError(f"{what} must be (host, port), got {addr!r}") from None
    host = "127.0.0.1" if host == "localhost" else str(host)
    try:
        loopback = ipaddress.IPv4Address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise RelayConfigError(f"{what} host must be a loopback address such as 127.0.0.1, got {host!r}")
    if not isinstance(port, int) or not 1 <= port <= 65535:
        raise RelayConfigError(f"{what} port must be 1..65535, got {port!r}")
    return host, port


class _Direction:
    """One way through the relay: where datagrams come in, leave, and the faults on the way."""

    def __init__(self, name: str, inbound: socket.socket, outbound: socket.socket, faults: FaultInjector) -> None:
        self.name = name
        self.inbound = inbound
        self.outbound = outbound
        self.faults = faults
        self.counters = {"received": 0, "delivered": 0, "ignored": 0, "overflow": 0, "send_errors": 0}

    def snapshot(self) -> dict[str, int]:
        out = dict(self.counters)
        out.update(self.faults.counters)  # dropped, duplicated, reordered, delayed
        return out


def _udp_socket(port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.bind(("127.0.0.1", port))
    except OSError:
        sock.close()
        raise
    sock.setblocking(False)
    return sock


class FaultyRelay:
    """A seeded lossy UDP relay for one autopilot; bound when built, running after start(); a context manager."""

    def __init__(self, forward_to: tuple[str, int], spec: FaultSpec, seed: int = 0, listen_port: int = 0) -> None:
        """forward_to: where the ground station listens (127.0.0.1 only); listen_port: the port the autopilot
        sends to (0: a free one, see vehicle_port). Raises RelayConfigError for bad settings, OSError when the
        port cannot be bound."""
        self.forward_to = check_loopback(forward_to)
        self.spec = check_spec(spec)
        if not isinstance(listen_port, int) or not 0 <= listen_port <= 65535:
            raise RelayConfigError(f"listen_port must be 0..65535, got {listen_port!r}")
        self.seed = seed
        self._vsock = _udp_socket(listen_port)
        try:
            self._gsock = _udp_socket(0)
        except OSError:
            self._vsock.close()
            raise
        # seeded per direction, so what one direction draws never shifts the other's faults
        self._to_gcs = _Direction("to_gcs", self._vsock, self._gsock, FaultInjector(spec, 2 * seed))
        self._to_vehicle = _Direction("to_vehicle", self._gsock, self._vsock, FaultInjector(spec, 2 * seed + 1))
        self._vehicle: Addr | None = None
        self._heap: list[tuple[float, int, _Direction, bytes, Addr]] = []
        self._order = itertools.count()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._selector: selectors.BaseSelector | None = None
        self._closed = False
        self.loop_errors = 0

    # ------------------------------------------------------------------ addresses and figures
    @property
    def vehicle_port(self) -> int:
        """The port the autopilot must send to (its --serial0 udpclient:127.0.0.1:PORT)."""
        return int(self._vsock.getsockname()[1])

    @property
    def gcs_side_address(self) -> Addr:
        """Where the ground station sees the vehicle: the relay's forwarding socket."""
        host, port = self._gsock.getsockname()[:2]
        return str(host), int(port)

    @property
    def vehicle_address(self) -> Addr | None:
        """The autopilot's address, learned from its first datagram (None until then)."""
        return self._vehicle

    @property
    def counters(self) -> dict[str, dict[str, int]]:
        """Per direction (to_gcs, to_vehicle): received, delivered (copies written), dropped, duplicated,
        reordered, delayed, ignored (foreign source or no destination yet), overflow, send_errors."""
        with self._lock:
            return {d.name: d.snapshot() for d in (self._to_gcs, self._to_vehicle)}

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> FaultyRelay:
        """Start the relay thread (once); RuntimeError after close()."""
        if self._closed:
            raise RuntimeError("relay is closed")
        if self._thread is not None:
            return self
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._vsock, selectors.EVENT_READ, self._to_gcs)
        self._selector.register(self._gsock, selectors.EVENT_READ, self._to_vehicle)
        self._thread = threading.Thread(target=self._run, name=f"faulty-relay-{self.vehicle_port}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread (joined within JOIN_S), drop what is still scheduled, close both sockets."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=JOIN_S)
        with self._lock:
            if self._selector is not None:
                self._selector.close()
            self._heap.clear()
            self._vsock.close()
            self._gsock.close()

    def __enter__(self) -> FaultyRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ loop
    def _run(self) -> None:
        assert self._selector is not None
        while not self._stop.is_set():
            timeout = SELECT_S
            if self._heap:
                timeout = min(timeout, max(0.0, self._heap[0][0] - time.monotonic()))
            try:
                events = self._selector.select(timeout)
            except (OSError, ValueError):
                self.loop_errors += 1
                self._stop.wait(SELECT_S)
                continue
            with self._lock:
                try:
                    now = time.monotonic()
                    for key, _ in events:
                        self._drain(key.data, now)
                    while self._heap and self._heap[0][0] <= now:
                        _, _, direction, data, dest = heapq.heappop(self._heap)
                        self._send(direction, data, dest)
                except Exception:  # noqa: BLE001 - the relay must outlive anything a peer sends
                    self.loop_errors += 1

    def _drain(self, direction: _Direction, now: float) -> None:
        for _ in range(_RECV_BATCH):
            try:
                data, src = direction.inbound.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                direction.counters["send_errors"] += 1  # an ICMP error of an earlier send surfaces on recv
                return
            src = (str(src[0]), int(src[1]))
            direction.counters["received"] += 1
            dest = self._destination(direction, src)
            if dest is None:
                direction.counters["ignored"] += 1
                continue
            for when in direction.faults.deliveries(now):
                if when <= now:
                    self._send(direction, data, dest)
                elif len(self._heap) < MAX_QUEUED:
                    heapq.heappush(self._heap, (when, next(self._order), direction, data, dest))
                else:
                    direction.counters["overflow"] += 1

    def _destination(self, direction: _Direction, src: Addr) -> Addr | None:
        """Where a datagram from src goes, or None when src is not this relay's autopilot or ground station."""
        if direction is self._to_gcs:
            if self._vehicle is None:
                self._vehicle = src  # learned before the faults: a dropped first datagram still names it
            return self.forward_to if src == self._vehicle else None
        return self._vehicle if src == self.forward_to else None

    @staticmethod
    def _send(direction: _Direction, data: bytes, dest: Addr) -> None:
        try:
            direction.outbound.sendto(data, dest)
        except OSError:
            direction.counters["send_errors"] += 1
            return
        direction.counters["delivered"] += 1


class RelayFleet:
    """One FaultyRelay per vehicle (relay k forwards to forward_to[k], seeded seed * 1000 + k); a context
    manager. Raises what FaultyRelay raises; relays already built are closed again."""

    def __init__(self, forward_to: Sequence[tuple[str, int]], spec: FaultSpec, seed: int = 0) -> None:
        self.relays: list[FaultyRelay] = []
        try:
            for k, target in enumerate(forward_to):
                self.relays.append(FaultyRelay(target, spec, seed * 1000 + k))
        except BaseException:
            self.close()
            raise

    @property
    def vehicle_ports(self) -> list[int]:
        return [r.vehicle_port for r in self.relays]

    def counters(self) -> list[dict[str, dict[str, int]]]:
        return [r.counters for r in self.relays]

    def start(self) -> RelayFleet:
        for r in self.relays:
            r.start()
        return self

    def close(self) -> None:
        for r in self.relays:
            r.close()

    def __enter__(self) -> RelayFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------- CLI
def _port(text: str) -> int:
    if not text.isdigit() or not 1 <= int(text) <= 65535:
        raise argparse.ArgumentTypeError(f"port must be 1..65535, got {text!r}")
    return int(text)


def _target(text: str) -> Addr:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    try:
        return check_loopback((host, _port(port)))
    except RelayConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise argparse.ArgumentTypeError(f"must be a probability in [0, 1], got {text!r}")
    return value


def _latency(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0.0 <= value <= _MAX_LATENCY_MS):
        raise argparse.ArgumentTypeError(f"must be in [0, {_MAX_LATENCY_MS:g}] ms, got {text!r}")
    return value


def _duration(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sitl_stub.relay", description="Lossy UDP relay between a real "
                                "autopilot (sending to 127.0.0.1:LISTEN_PORT) and a ground station at HOST:PORT.")
    p.add_argument("--listen-port", type=_port, required=True, help="the port the autopilot sends to")
    p.add_argument("--forward-to", type=_target, required=True, help="HOST:PORT of the ground station (loopback)")
    p.add_argument("--loss", type=_probability, default=0.0, help="datagram loss probability, each way")
    p.add_argument("--duplicate", type=_probability, default=0.0, help="duplication probability, each way")
    p.add_argument("--reorder", type=_probability, default=0.0, help="reordering probability, each way")
    p.add_argument("--latency-ms", type=_latency, default=0.0, help="one-way latency (each datagram 50-100 %%)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration-s", type=_duration, default=None, help="stop by itself after this many seconds")
    p.add_argument("--json", action="store_true", help="print the final counters as JSON")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run one relay until SIGINT/SIGTERM or --duration-s; 0 on a clean stop, 2 when the port cannot be bound."""
    args = build_parser().parse_args(argv)
    spec = FaultSpec(args.loss, args.duplicate, args.reorder, args.latency_ms)
    try:
        relay = FaultyRelay(args.forward_to, spec, args.seed, listen_port=args.listen_port)
    except (RelayConfigError, OSError) as exc:
        print(f"relay: error: {exc}", file=sys.stderr)
        return 2
    done = threading.Event()

    def _on_signal(signum: int, _frame: object) -> None:
        done.set()

    old = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        relay.start()
        host, port = relay.forward_to
        print(f"relay: autopilot -> 127.0.0.1:{relay.vehicle_port} -> {host}:{port} (loss {spec.loss:g}, "
              f"latency {spec.latency_ms:g} ms, duplicate {spec.duplicate:g}, reorder {spec.reorder:g}, "
              f"seed {args.seed})", flush=True)
        done.wait(timeout=args.duration_s)
    finally:
        relay.close()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    counters = relay.counters
    if args.json:
        print(json.dumps(counters, indent=2, sort_keys=True))
    else:
        for name in DIRECTIONS:
            c = counters[name]
            print(f"relay: {name}: received {c['received']}, delivered {c['delivered']}, dropped {c['dropped']}, "
                  f"duplicated {c['duplicated']}, reordered {c['reordered']}, ignored {c['ignored']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
