"""Write a whole plan directory from a Plan without ever leaving it mixed.

Everything (trajectories.json, plan.png, plan.geojson, plan.kml, fleet.json, vehicle-<id>.plan/.waypoints) is
rendered in memory first;
then the files are written atomically, stale vehicle files of an earlier plan are removed, and trajectories.json
comes last. When the mission export fails, any earlier fleet.json and vehicle files are removed, so the
directory never pairs new trajectories with an old fleet's missions.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from gcs_planner.errors import OutputError, PlannerError, PlanningError
from gcs_planner.files import ensure_dir, write_bytes_atomic, write_text_atomic
from gcs_planner.gis import GEOJSON_FILE, KML_FILE, plan_geojson_text, plan_kml
from gcs_planner.mission.fleet_file import FLEET_FILE
from gcs_planner.planning.trajectories import Plan

TRAJECTORIES_FILE = "trajectories.json"
PLOT_FILE = "plan.png"
_VEHICLE_GLOBS = ("vehicle-*.plan", "vehicle-*.waypoints")


@dataclass(frozen=True)
class WrittenPlanDir:
    """What was written (names, in the directory) and why the mission export failed ("" when it did not)."""

    files: tuple[str, ...]
    export_error: str = ""
    removed: tuple[str, ...] = ()


def write_plan_dir(plan: Plan, out_dir: str | Path, firmware: str, *, max_items: int | None = None,
                   plot: bool = True) -> WrittenPlanDir:
    """Render then write the plan directory; OutputError when it cannot be written, the export's PlannerError
    is reported in `export_error` (trajectories.json and plan.png are still written: they say why).

    `plot`: draw plan.png (matplotlib: ~0.5 s of import and drawing, so the CLI draws it only on request); when
    not drawn, an earlier plan's plan.png is removed."""
    out = Path(out_dir)
    try:
        traj = json.dumps(plan.to_json(), indent=1, allow_nan=False) + "\n"
    except ValueError as exc:
        raise OutputError(f"{out / TRAJECTORIES_FILE}: the plan holds a value JSON cannot carry: {exc}") from None
    png = _render_png(plan) if plot else None
    try:
        gis = {GEOJSON_FILE: plan_geojson_text(plan).encode("utf-8"), KML_FILE: plan_kml(plan)}
    except ValueError as exc:
        raise OutputError(f"{out / GEOJSON_FILE}: the plan holds a value GeoJSON cannot carry: {exc}") from None
    export_error = ""
    try:
        from gcs_planner.mission.export import render_plan_dir

        mission_files = render_plan_dir(plan, firmware, max_items)
    except PlannerError as exc:
        mission_files, export_error = {}, str(exc)
    ensure_dir(out)
    stale = sorted({p.name for g in _VEHICLE_GLOBS for p in out.glob(g)} - set(mission_files))
    removed: list[str] = []
    if not mission_files and (out / FLEET_FILE).exists():
        stale.insert(0, FLEET_FILE)  # first: an old fleet.json must not outlive its missions
    if png is None and (out / PLOT_FILE).exists():
        stale.append(PLOT_FILE)  # an earlier plan's picture must not stand beside these trajectories
    for name in stale:
        try:
            (out / name).unlink(missing_ok=True)
        except OSError as exc:
            raise OutputError(f"{out / name}: cannot remove the stale file: {exc.strerror or exc}") from None
        removed.append(name)
    written: list[str] = []
    if png is not None:
        write_bytes_atomic(out / PLOT_FILE, png)
        written.append(PLOT_FILE)
    for name, data in gis.items():
        write_bytes_atomic(out / name, data)
        written.append(name)
    for name, text in mission_files.items():
        if name != FLEET_FILE:
            write_text_atomic(out / name, text)
            written.append(name)
    if FLEET_FILE in mission_files:
        write_text_atomic(out / FLEET_FILE, mission_files[FLEET_FILE])
        written.append(FLEET_FILE)
    write_text_atomic(out / TRAJECTORIES_FILE, traj)  # last: a new trajectories.json means a complete directory
    return WrittenPlanDir((TRAJECTORIES_FILE, *written), export_error, tuple(removed))


def _render_png(plan: Plan) -> bytes | None:
    try:
        from gcs_planner.planning.plot import render_plan_png
    except ModuleNotFoundError:  # plotting not built: the rest still works
        return None
    try:
        return render_plan_png(plan)
    except PlannerError:
        raise
    except Exception as exc:  # a plotting failure is named, and nothing has been written yet
        raise PlanningError(f"cannot draw {PLOT_FILE}: {type(exc).__name__}: {exc}") from None
