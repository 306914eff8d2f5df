"""`gcs-planner serve`: the planner service and its web console (gcs_planner.server; docs/console.md).

Binds 127.0.0.1 by default; any other address needs --token-file (every request must then carry the token).
Prints the console's URL once listening (with --port 0, the port it got), serves until Ctrl-C. Exit 2 on bad
input (a non-loopback --host without a token, an unreadable token file, an address that cannot be bound).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DEFAULT_STORE = "out/plan-store"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on [127.0.0.1]")
    parser.add_argument("--port", type=int, default=8765, help="TCP port, 0 for any free one [8765]")
    parser.add_argument("--store", type=Path, default=Path(DEFAULT_STORE),
                        help=f"plan store directory: one plan directory per plan id [{DEFAULT_STORE}]")
    parser.add_argument("--token-file", type=Path, default=None,
                        help="file holding the token every request must carry (required off loopback)")
    parser.add_argument("--max-body-kb", type=int, default=1024, help="largest request body accepted, kB [1024]")
    parser.add_argument("--plan-workers", type=int, default=1, help="planning worker processes [1]")
    parser.add_argument("--run-workers", type=int, default=2, help="uploads/flights run at once [2]")
    parser.add_argument("--access-log", action="store_true", help="log every request on stderr")
    parser.add_argument("--json", action="store_true", help="print the listening address as JSON")


def run(args: argparse.Namespace) -> int:
    from gcs_planner.errors import ScenarioError
    from gcs_planner.server.app import ServerConfig
    from gcs_planner.server.serving import read_token, serve

    if not 1 <= args.max_body_kb <= 64 * 1024:
        raise ScenarioError(f"--max-body-kb must be 1-65536, got {args.max_body_kb}")
    if not 1 <= args.plan_workers <= 16 or not 1 <= args.run_workers <= 16:
        raise ScenarioError("--plan-workers and --run-workers must be 1-16")
    token = read_token(args.token_file) if args.token_file is not None else None
    config = ServerConfig(store_dir=args.store, token=token, loopback_only=False if token else True,
                          max_body_bytes=args.max_body_kb * 1024, plan_workers=args.plan_workers,
                          run_workers=args.run_workers)

    def ready(url: str) -> None:
        if args.json:
            print(json.dumps({"url": url, "store": str(args.store), "auth": token is not None}), flush=True)
        else:
            print(f"gcs-planner serving on {url}/ (store {args.store}{', token required' if token else ''}); "
                  f"Ctrl-C stops", flush=True)

    try:
        serve(config, args.host, args.port, access_log=args.access_log, on_ready=ready)
    except KeyboardInterrupt:
        pass
    sys.stdout.flush()
    return 0
