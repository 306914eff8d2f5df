"""`gcs-planner` entry point: one sub-command per module, one error handler, exit codes.

Exit codes: 0 all accepted (and completed, for fly); 1 some vehicle rejected or failed, or a plan/check
failed; 2 bad input or usage. Errors are one clear line, no traceback, unless --debug.
Each command module defines ``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from gcs_planner.errors import PlannerError

# name -> (module, one-line help). Modules are imported only when their command runs.
COMMANDS: dict[str, tuple[str, str]] = {
    "plan": ("gcs_planner.cli.plan_cmd", "plan trajectories for a scenario and write the plan directory"),
    "verify": ("gcs_planner.cli.verify_cmd", "check a plan in continuous time with the independent verifier"),
    "export": ("gcs_planner.cli.export_cmd", "convert trajectories.json into .plan, .waypoints and fleet.json"),
    "check": ("gcs_planner.cli.check_cmd", "pre-upload checks of a plan directory or one .plan file"),
    "upload": ("gcs_planner.cli.upload_cmd", "upload a plan directory to N vehicles over MAVLink"),
    "fly": ("gcs_planner.cli.fly_cmd", "plan, start a simulated fleet, upload, fly and report (the main job)"),
    "bench": ("gcs_planner.cli.bench_cmd", "benchmarks: planners side by side, or uploads to a stub fleet"),
    "serve": ("gcs_planner.cli.serve_cmd", "the planner service: a JSON API and a web console (127.0.0.1 by default)"),
}

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def _wanted(argv: Sequence[str]) -> str | None:
    """The sub-command named in argv (the first word that is one), or None (top-level help, no command)."""
    for word in argv:
        if word in COMMANDS:
            return word
        if not word.startswith("-"):
            return None  # an unknown word: argparse reports it
    return None


def build_parser(only: str | None = None) -> tuple[argparse.ArgumentParser, dict[str, object]]:
    """The parser; only the `only` command's module is imported (and given its arguments), so `--help` and a
    command's start-up never pay for the other commands' imports (the planner, matplotlib, the link stack)."""
    parser = argparse.ArgumentParser(prog="gcs-planner", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules: dict[str, object] = {}
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
        if name != only:
            continue
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue  # command not built yet
        module.add_arguments(p)  # type: ignore[attr-defined]
        modules[name] = module
    return parser, modules


def main(argv: Sequence[str] | None = None) -> int:
    words = list(argv) if argv is not None else sys.argv[1:]
    parser, modules = build_parser(_wanted(words))
    try:
        args = parser.parse_args(words)
    except SystemExit as exc:  # argparse: usage errors exit 2, --help exits 0
        return int(exc.code or 0)
    if not args.command:
        parser.print_help()
        return EXIT_USAGE
    import shlex

    args.command_line = "gcs-planner " + shlex.join(words)
    if args.command not in modules:
        print(f"gcs-planner: error: command {args.command!r} is not available in this build", file=sys.stderr)
        return EXIT_USAGE
    try:
        code = int(modules[args.command].run(args))  # type: ignore[attr-defined]
        sys.stdout.flush()  # a closed pipe shows up here, not at interpreter exit
        return code
    except BrokenPipeError:  # `gcs-planner verify DIR | head`: the reader left; not an error worth a traceback
        _silence_stdout()
        return EXIT_FAILED
    except PlannerError as exc:
        if getattr(args, "debug", False):
            raise
        print(f"gcs-planner {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE if _is_input_error(exc) else EXIT_FAILED
    except KeyboardInterrupt:
        print(f"gcs-planner {args.command}: interrupted", file=sys.stderr)
        return 130


def _silence_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's final flush does not raise BrokenPipeError again."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # stdout without a file descriptor (captured by a test)
        pass


def _is_input_error(exc: PlannerError) -> bool:
    from gcs_planner.errors import FileFormatError, OutputError, ScenarioError

    return isinstance(exc, ScenarioError | FileFormatError | OutputError)


def run() -> None:
    """Console-script wrapper: the only place that calls sys.exit."""
    sys.exit(main())


if __name__ == "__main__":
    run()
