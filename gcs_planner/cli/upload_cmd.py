"""`gcs-planner upload DIR --vehicle ID=CONNECTION ... | --fleet-base-port P`: upload a plan directory.

Fence, rally and mission go to every vehicle concurrently, each read back and compared; `--fly` then arms and
starts the fleet only if every vehicle accepted. Exit 0 all accepted (and completed with --fly), 1 some vehicle
refused / failed or the plan is not verified, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from gcs_planner.cli._fleet_render import progress_bar, render_figures, render_table
from gcs_planner.cli._pace import add_pace_argument, pace_option
from gcs_planner.errors import FileFormatError
from gcs_planner.protocol.identity import DEFAULT_GCS_COMPID, DEFAULT_GCS_SYSID
from gcs_planner.service.results import UploadOptions, VehicleTarget

if TYPE_CHECKING:
    from gcs_planner.service.backend import Backend

# Heavy modules (pymavlink, the service) are imported when the command runs: the dispatcher loads every
# command's arguments at start-up.


def _native_backend(targets: Sequence[VehicleTarget], options: UploadOptions) -> Backend:
    from gcs_planner.service.backend import NativeBackend

    return NativeBackend(targets, options)


# --backend NAME -> factory(targets, options). Other backends register here.
BACKENDS: dict[str, Callable[[Sequence[VehicleTarget], UploadOptions], Backend]] = {
    "native": lambda targets, options: _native_backend(targets, options),
    "mavsdk": lambda targets, options: _mavsdk_backend(targets, options),
}


def _mavsdk_backend(targets: Sequence[VehicleTarget], options: UploadOptions) -> Backend:
    """MAVSDK's MissionRaw does the transfers; imported only when chosen (it loads MAVSDK's native library)."""
    from gcs_planner.service.mavsdk_backend import MavsdkBackend

    return MavsdkBackend(targets, options)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", type=Path, help="plan directory (trajectories.json, fleet.json, vehicle-*.plan)")
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--vehicle", action="append", metavar="ID=CONNECTION", default=None,
                       help="vehicle ID of fleet.json at udpout:HOST:PORT or udpin:HOST:PORT (repeat; vehicles "
                            "sharing one udpin connection are told apart by the sysid in fleet.json)")
    where.add_argument("--fleet-base-port", type=int, metavar="P",
                       help="k-th vehicle of fleet.json at udpout:HOST:P+k (a sitl-stub --base-port P fleet)")
    parser.add_argument("--host", default="127.0.0.1", help="host for --fleet-base-port [127.0.0.1]")
    parser.add_argument("--stall-s", type=float, default=10.0,
                        help="give up on a transfer or command after this long without progress, s [10]; "
                             "timeouts otherwise follow each link's measured round trip")
    parser.add_argument("--retries", type=int, default=5,
                        help="retries of the first message to a vehicle not measured yet (spec: 5) [5]")
    parser.add_argument("--timeout-ms", type=float, default=1500.0,
                        help="timeout of the first message to a vehicle not measured yet, ms (spec: 1500) [1500]")
    parser.add_argument("--gcs-sysid", type=int, default=DEFAULT_GCS_SYSID,
                        help=f"our MAVLink system id [{DEFAULT_GCS_SYSID}] (255 is ignored by MAVSDK vehicles)")
    parser.add_argument("--gcs-compid", type=int, default=DEFAULT_GCS_COMPID,
                        help=f"our MAVLink component id [{DEFAULT_GCS_COMPID}]")
    parser.add_argument("--mission-only", action="store_true",
                        help="skip fence and rally (for a vehicle that cannot take them)")
    parser.add_argument("--signing-key-file", type=Path, default=None,
                        help="MAVLink 2 signing key: 64 hex chars, 32 raw bytes or a passphrase (SHA-256)")
    parser.add_argument("--feasibility-wait-ms", type=float, default=2000.0,
                        help="PX4-like vehicles: how long after the ACK the mission must stay loaded, ms [2000]")
    parser.add_argument("--fly", action="store_true", help="then arm and start the whole fleet and watch it")
    parser.add_argument("--flight-timeout-s", type=float, default=None,
                        help="bound on the flight, s [twice the plan's duration + 30]")
    add_pace_argument(parser)
    parser.add_argument("--backend", default="native", choices=sorted(BACKENDS), help="upload backend [native]")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")


def parse_vehicle_args(values: Sequence[str]) -> dict[int, str]:
    """['3=udpout:127.0.0.1:14551', ...] -> {3: 'udpout:127.0.0.1:14551'}; FileFormatError names a bad one."""
    from gcs_planner.link.connection import parse_connection

    out: dict[int, str] = {}
    for v in values:
        vid, sep, conn = v.partition("=")
        try:
            key = int(vid)
        except ValueError:
            key = -1
        if not sep or key < 0:
            raise FileFormatError(f"--vehicle {v!r} must be ID=CONNECTION, e.g. 0=udpout:127.0.0.1:14550")
        if key in out:
            raise FileFormatError(f"--vehicle {key} given twice")
        try:
            parse_connection(conn)
        except Exception as exc:
            raise FileFormatError(f"--vehicle {v!r}: {exc}") from None
        out[key] = conn
    return out


def options_from_args(args: argparse.Namespace) -> UploadOptions:
    from gcs_planner.service.results import MAX_FLIGHT_S, MAX_RETRIES, check_wait_s

    if not 0 <= args.retries <= MAX_RETRIES:
        raise FileFormatError(f"--retries must be 0-{MAX_RETRIES}, got {args.retries}")
    # finite and bounded: --timeout-ms inf would hang, NaN never expires
    check_wait_s("--timeout-ms (in s)", args.timeout_ms / 1000.0, 60.0)
    check_wait_s("--stall-s", args.stall_s, 3600.0)
    check_wait_s("--feasibility-wait-ms (in s)", args.feasibility_wait_ms / 1000.0, 60.0, zero_ok=True)
    if args.flight_timeout_s is not None:
        check_wait_s("--flight-timeout-s", args.flight_timeout_s, MAX_FLIGHT_S)
    if not (1 <= args.gcs_sysid <= 255 and 0 <= args.gcs_compid <= 255):
        raise FileFormatError(f"--gcs-sysid must be 1-255 and --gcs-compid 0-255, got {args.gcs_sysid}/"
                              f"{args.gcs_compid}")
    key = None
    if args.signing_key_file is not None:
        from gcs_planner.link.connection import read_signing_key

        try:
            key = read_signing_key(args.signing_key_file)
        except Exception as exc:
            raise FileFormatError(str(exc)) from None
    timeout_s = args.timeout_ms / 1000.0
    return UploadOptions(timeout_s=timeout_s, retries=args.retries, stall_s=args.stall_s, gcs_sysid=args.gcs_sysid,
                         gcs_compid=args.gcs_compid, mission_only=args.mission_only, signing_key=key,
                         feasibility_wait_s=args.feasibility_wait_ms / 1000.0,
                         # a lossy link loses heartbeats and capability answers too: as patient as a transfer
                         heartbeat_timeout_s=max(5.0, 3 * timeout_s, 0.5 * timeout_s * (args.retries + 1)),
                         capability_timeout_s=max(args.stall_s, 2 * timeout_s, timeout_s * (args.retries + 1)),
                         pace=pace_option(args.pace))


def run(args: argparse.Namespace) -> int:
    from gcs_planner.service.upload import prepare_upload, targets_for, upload_fleet

    options = options_from_args(args)  # bad knobs are refused before anything is read or sent
    prepared = prepare_upload(args.dir)
    vehicles = parse_vehicle_args(args.vehicle) if args.vehicle else None
    targets = targets_for(prepared.fleet, vehicles=vehicles, base_port=args.fleet_base_port, host=args.host)
    backend = BACKENDS[args.backend](targets, options)
    try:
        with progress_bar(len(targets), "uploading", not args.json) as step:
            result = upload_fleet(prepared, targets, options, backend=backend, fly=args.fly,
                                  flight_timeout_s=args.flight_timeout_s, progress=step)
    finally:
        close = getattr(backend, "close", None)
        if close is not None:
            close()
    if args.json:
        print(json.dumps(result.to_json(), indent=1))
    else:
        render_table(result, f"upload {args.dir} ({len(targets)} vehicles, backend {args.backend})")
        render_figures(result)
    ok = result.all_completed if args.fly else result.all_accepted
    return 0 if ok else 1
