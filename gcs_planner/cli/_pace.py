"""The --pace option of the commands that fly a fleet (fly, upload --fly)."""

from __future__ import annotations

import argparse


def add_pace_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--pace", default="auto", choices=["auto", "on", "off"],
                        help="in flight, ask each vehicle for the speed that keeps it on the fleet's common "
                             "schedule (MAV_CMD_DO_CHANGE_SPEED from its observed lateness); auto: for a "
                             "fleet flying a PX4-fitted plan [auto]")


def pace_option(value: str) -> bool | None:
    return {"auto": None, "on": True, "off": False}[value]
