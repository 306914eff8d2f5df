"""Plan -> the mission files of a plan directory: fleet.json, vehicle-<id>.plan, vehicle-<id>.waypoints.

Everything is encoded and rendered in memory first (a failing encode writes nothing), then each file is written
atomically (temp file + rename); fleet.json is written last, so a complete fleet.json means complete files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gcs_planner.errors import EncodingError
from gcs_planner.files import write_text_atomic
from gcs_planner.mission.encode import Home, VehicleMissions, encode_vehicle, mission_for_firmware, pad_home
from gcs_planner.mission.fleet_file import (
    FLEET_FILE,
    FleetFile,
    VehicleEntry,
    plan_file_name,
    waypoints_file_name,
)
from gcs_planner.mission.items import Firmware
from gcs_planner.mission.qgc_plan import plan_to_text
from gcs_planner.mission.wpl import to_wpl
from gcs_planner.planning.trajectories import Plan


@dataclass(frozen=True)
class ExportedVehicle:
    """One vehicle's encoded missions and where they go."""

    entry: VehicleEntry
    missions: VehicleMissions


def fleet_for_plan(plan: Plan, firmware: str, max_items: int | None = None) -> FleetFile:
    """The fleet.json content of a plan (sysid = id + 1, home = the pad on the ground)."""
    entries = tuple(VehicleEntry(id=d.id, sysid=d.id + 1, plan_file=plan_file_name(d.id),
                                 waypoints_file=waypoints_file_name(d.id), pad_m=(float(d.pad_m[0]),
                                                                                   float(d.pad_m[1])),
                                 home=pad_home(plan, d)) for d in plan.drones)
    if any(e.sysid > 255 for e in entries):
        raise EncodingError(f"drone ids must be <= 254 to get a MAVLink system id (id + 1); got "
                            f"{max(d.id for d in plan.drones)}")
    return FleetFile(scenario=plan.scenario, firmware=firmware, origin=plan.origin, limits=plan.limits,
                     speed_mps=plan.speed_mps, area_m=plan.area_m, no_fly_zones=plan.no_fly_zones,
                     max_items=max_items, vehicles=entries)


def render_plan_dir(plan: Plan, firmware: str = Firmware.ARDUPILOT,
                    max_items: int | None = None) -> dict[str, str]:
    """File name -> text for every file export_plan_dir writes (pure). Raises EncodingError."""
    if firmware not in Firmware.ALL:
        raise EncodingError(f"unknown firmware profile {firmware!r} (known: {', '.join(Firmware.ALL)})")
    if max_items is not None and max_items < 1:
        raise EncodingError(f"max_items must be >= 1, got {max_items}")
    fleet = fleet_for_plan(plan, firmware, max_items)
    files: dict[str, str] = {}
    for drone, entry in zip(plan.drones, fleet.vehicles, strict=True):
        missions = encode_vehicle(plan, drone, firmware=firmware)
        home: Home = entry.home
        files[entry.plan_file] = plan_to_text(missions, home, firmware, cruise_speed_mps=plan.speed_mps,
                                              hover_speed_mps=plan.speed_mps, scenario=plan.scenario)
        files[entry.waypoints_file] = to_wpl(mission_for_firmware(missions, Firmware.ARDUPILOT, home)
                                             if firmware == Firmware.ARDUPILOT else
                                             _px4_with_home(missions, home))
    import json

    files[FLEET_FILE] = json.dumps(fleet.to_json(), indent=1, allow_nan=False) + "\n"
    return files


def _px4_with_home(missions: VehicleMissions, home: Home) -> tuple:
    """WPL always has home as row 0; for PX4 the rows after it are the PX4 items (NaN yaw kept)."""
    from gcs_planner.mission.encode import home_item

    items = mission_for_firmware(missions, Firmware.PX4, home)
    return (home_item(home), *items)


def export_plan_dir(plan: Plan, out_dir: Path, firmware: str = Firmware.ARDUPILOT,
                    max_items: int | None = None) -> None:
    """Write fleet.json, vehicle-<id>.plan and vehicle-<id>.waypoints into out_dir, each atomically.
    Raises EncodingError (and writes nothing) when any drone cannot be encoded."""
    files = render_plan_dir(plan, firmware, max_items)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        if name != FLEET_FILE:
            write_text_atomic(out_dir / name, text)
    write_text_atomic(out_dir / FLEET_FILE, files[FLEET_FILE])
