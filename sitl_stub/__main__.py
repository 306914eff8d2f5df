"""`python -m sitl_stub` / `sitl-stub`: run a simulated fleet until SIGINT/SIGTERM or --duration-s, then write
the report. Exit codes: 0 clean stop, 2 bad arguments or a port that cannot be bound."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence

from sitl_stub.config import PROFILES, FleetConfig, StubConfigError
from sitl_stub.fleet import StubFleet


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def _hex_key(text: str) -> bytes:
    try:
        key = bytes.fromhex(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"signing key must be hex, got {text!r}") from exc
    if len(key) != 32:
        raise argparse.ArgumentTypeError(f"signing key must be 32 bytes (64 hex digits), got {len(key)} bytes")
    return key


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sitl-stub", description="Simulated MAVLink drone fleet (ArduPilot/PX4 "
                                "profiles) on UDP: vehicle i has sysid SYSID_BASE+i and listens on HOST:BASE_PORT+i.")
    p.add_argument("--vehicles", type=int, default=1, help="number of vehicles (default 1; with --homes: all)")
    p.add_argument("--base-port", type=int, default=14550, help="vehicle i binds BASE_PORT+i (0: free ports)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--sysid-base", type=int, default=1)
    p.add_argument("--profile", choices=PROFILES, default="ardupilot")
    p.add_argument("--gcs", type=_host_port, default=None, help="also send heartbeats/telemetry to HOST:PORT")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated seconds per real second")
    p.add_argument("--loss", type=float, default=0.0, help="datagram loss probability, each way")
    p.add_argument("--duplicate", type=float, default=0.0)
    p.add_argument("--reorder", type=float, default=0.0)
    p.add_argument("--latency-ms", type=float, default=0.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--signing-key", type=_hex_key, default=None, help="32-byte MAVLink 2 signing key in hex")
    p.add_argument("--homes", default=None, help="fleet.json: put each vehicle on its pad (vehicles[k].home)")
    p.add_argument("--altitude-ceiling-m", type=float, default=None)
    p.add_argument("--max-items", type=int, default=500)
    p.add_argument("--no-space-s", type=float, default=3.0, help="ardupilot: NO_SPACE this long after start")
    p.add_argument("--report", default=None, help="write the JSON report here on exit")
    p.add_argument("--duration-s", type=float, default=None, help="stop by itself after this many real seconds")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    config = FleetConfig(
        vehicles=args.vehicles, base_port=args.base_port, host=args.host, sysid_base=args.sysid_base,
        profile=args.profile, gcs=args.gcs, speedup=args.speedup, loss=args.loss, duplicate=args.duplicate,
        reorder=args.reorder, latency_ms=args.latency_ms, seed=args.seed, signing_key=args.signing_key,
        homes_file=args.homes, altitude_ceiling_m=args.altitude_ceiling_m, max_items=args.max_items,
        no_space_s=args.no_space_s, report_path=args.report)
    try:
        fleet = StubFleet(config)
        fleet.start()
    except StubConfigError as exc:
        print(f"sitl-stub: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"sitl-stub: error: {exc.strerror}", file=sys.stderr)
        return 2
    done = threading.Event()

    def _on_signal(signum: int, _frame: object) -> None:
        done.set()

    old = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        ports = ", ".join(f"{h}:{p}" for h, p in fleet.addresses)
        print(f"sitl-stub: {len(fleet.addresses)} {args.profile} vehicle(s), sysids {fleet.sysids[0]}.."
              f"{fleet.sysids[-1]} on {ports}", flush=True)
        done.wait(timeout=args.duration_s)
    finally:
        fleet.stop()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    if args.report:
        print(f"sitl-stub: report written to {args.report}", flush=True)
    return 0


def run() -> None:
    """Console-script entry point."""
    raise SystemExit(main())


if __name__ == "__main__":
    run()
