"""The main job: plan a scenario, write the plan directory, start an embedded simulated fleet on the pads,
upload, fly at high simulated speed and report (`gcs-planner fly`).

The simulated fleet (`sitl_stub`) runs in a child process started and stopped here; the vehicles are reached over
real UDP on 127.0.0.1 exactly like a field fleet would be.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from gcs_planner.errors import EncodingError, LinkError, PlanningError, ScenarioError
from gcs_planner.files import ensure_dir, write_json_atomic
from gcs_planner.mission.fleet_file import FLEET_FILE, read_fleet
from gcs_planner.mission.items import Firmware
from gcs_planner.planning.trajectories import Plan
from gcs_planner.service.plan_dir import write_plan_dir
from gcs_planner.service.results import MAX_FLIGHT_S, FleetResult, UploadOptions, VehicleTarget, check_wait_s
from gcs_planner.service.stub_process import StubProcess
from gcs_planner.service.upload import ProgressFn, planned_duration_s, prepare_from, upload_fleet

DEFAULT_SCENARIO = "missions/paper-5.toml"
REPORT_FILE = "report.json"
SIM_STUB = "stub"
SIM_ARDUCOPTER = "arducopter"
SIM_PX4 = "px4"
SITL_HEARTBEAT_WAIT_S = 20.0
SITL_BOOT_ALLOWANCE_S = 120.0  # simulated seconds a SITL fleet may need before it arms (EKF, GPS)


def default_scenario_path() -> Path:
    """missions/paper-5.toml: from the working directory, else beside the package (an editable install)."""
    here = Path(DEFAULT_SCENARIO)
    if here.is_file():
        return here
    repo = Path(__file__).resolve().parents[2] / DEFAULT_SCENARIO
    return repo if repo.is_file() else here


@dataclass(frozen=True)
class FlyReport:
    """Everything `fly` found out; `ok` = every vehicle accepted and completed its flight, apart as required."""

    scenario: str
    method: str
    profile: str
    speedup: float
    out_dir: str
    fleet: FleetResult
    stub_report: dict[str, Any]
    separation_required_m: float
    min_separation_m: float | None
    breaches: int
    plan_metrics: dict[str, Any] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    planned_separation_m: float | None = None  # the modelled flight's closest approach

    @property
    def ok(self) -> bool:
        """Every vehicle accepted and completed its flight, and the fleet kept its separation as flown (from the
        vehicles' own positions): a fleet that flew closer than allowed is no success, whatever the plan said."""
        return self.fleet.all_completed and (self.separation_ok or len(self.fleet.vehicles) < 2)

    @property
    def separation_ok(self) -> bool:
        return self.min_separation_m is not None and self.min_separation_m >= self.separation_required_m

    def to_json(self) -> dict[str, Any]:
        sep = self.min_separation_m
        return {"scenario": self.scenario, "method": self.method, "profile": self.profile, "speedup": self.speedup,
                "out_dir": self.out_dir, "ok": self.ok, "separation_ok": self.separation_ok,
                "separation_required_m": self.separation_required_m,
                "min_separation_m": None if sep is None or not math.isfinite(sep) else sep,
                "planned_separation_m": self.planned_separation_m,
                "breaches": self.breaches, "plan_metrics": self.plan_metrics, "timings_s": self.timings_s,
                "fleet": self.fleet.to_json(), "stub": self.stub_report}


def plan_for(scenario_path: Path | None, method: str, progress: Callable[[Any], None] | None = None,
             firmware: str = Firmware.ARDUPILOT) -> tuple[Plan, str]:
    """Load and plan the scenario (default missions/paper-5.toml) for `firmware`; returns (plan, name)."""
    from gcs_planner.planning.service import plan_scenario
    from gcs_planner.world.scenario import load_scenario

    path = scenario_path if scenario_path is not None else default_scenario_path()
    if not Path(path).is_file():
        raise ScenarioError(f"scenario file {path} not found (default: {DEFAULT_SCENARIO} in the repository)")
    scenario = load_scenario(path)
    return plan_scenario(scenario, method, progress, firmware), scenario.name


def fly(scenario_path: Path | None = None, out_dir: Path | None = None, *, method: str = "trsco",
        profile: str = Firmware.ARDUPILOT, speedup: float = 200.0, options: UploadOptions | None = None,
        plan: Plan | None = None, stub: Mapping[str, Any] | None = None, flight_timeout_s: float | None = None,
        progress: ProgressFn | None = None, stub_process: bool = True, sim: str = SIM_STUB,
        plot: bool = False, shared_link: bool = False) -> FlyReport:
    """Plan (or take `plan`), write DIR (trajectories.json, fleet.json, .plan, .waypoints; plan.png if `plot`),
    start a simulated fleet with each vehicle on its pad (`sim`: "stub", the fast sitl_stub, started while the plan
    is made; "arducopter", one real ArduCopter SITL per vehicle from ../shared/ardupilot/; "px4", one real PX4 SITL
    per vehicle from ../shared/px4/, on `shared_link` or a port each), upload, fly, write DIR/report.json.

    `stub` adds FleetConfig fields (e.g. overrides, no_space_s) for tests; the fleet runs in a child process
    (`stub_process`, see service.stub_process for why) or, if false, on a thread of this one. Raises
    PlanningError for a plan the verifier rejected (written, never uploaded), ScenarioError for a bad scenario,
    LinkError when the simulated fleet cannot start."""
    if profile not in Firmware.ALL:
        raise ScenarioError(f"--profile {profile!r} unknown (known: {', '.join(Firmware.ALL)})")
    if not (math.isfinite(speedup) and 0 < speedup <= 1e4):
        raise ScenarioError(f"--speedup must be a finite number in (0, 10000], got {speedup}")
    if flight_timeout_s is not None:
        check_wait_s("flight_timeout_s", flight_timeout_s, MAX_FLIGHT_S)
    timings: dict[str, float] = {}
    t0 = time.monotonic()
    # the stub's process starts now and imports while we plan (its homes come from the plan): ~1-2 s saved
    early = StubProcess().spawn() if sim == SIM_STUB and stub_process else None
    try:
        name = plan.scenario if plan is not None else ""
        if plan is None:
            plan, name = plan_for(scenario_path, method, firmware=profile)
        timings["plan_s"] = time.monotonic() - t0
        out = Path(out_dir) if out_dir is not None else Path("out") / f"fly-{name or 'plan'}"
        if out.exists() and not out.is_dir():
            raise ScenarioError(f"--out {out} exists and is not a directory")
        ensure_dir(out)
        # in memory first, trajectories.json last, no stale files
        written = write_plan_dir(plan, out, profile, plot=plot)
        if plan.metrics is None or plan.metrics.verified is not True:
            raise PlanningError(f"the plan for {name!r} did not pass the independent verifier; written to {out} but "
                                f"never uploaded or flown (see gcs-planner verify {out})")
        if plan.flight is not None and not plan.flight.verified:
            raise PlanningError(f"the plan for {name!r}, flown as {profile} missions (modelled), breaks the rules: "
                                f"{'; '.join(plan.flight.violations[:3])}; written to {out} but never uploaded or "
                                f"flown")
        if written.export_error:
            raise EncodingError(f"the plan for {name!r} cannot become missions: {written.export_error}; nothing "
                                f"was uploaded or flown")
        fleet_file = read_fleet(out / FLEET_FILE)
        prepared = prepare_from(plan, fleet_file)
        timings["write_s"] = time.monotonic() - t0 - timings["plan_s"]
        options = options or UploadOptions()
        duration = planned_duration_s(prepared.plan)
        if sim == SIM_ARDUCOPTER:
            if profile != Firmware.ARDUPILOT:
                raise ScenarioError("--sim arducopter flies the ardupilot profile (use --profile ardupilot)")
            result, stub_report = _fly_arducopter(prepared, fleet_file, options, speedup, duration, flight_timeout_s,
                                                  progress, timings)
            return _finish(out, name, plan, method, profile, speedup, result, stub_report, timings, t0)
        if sim == SIM_PX4:
            if profile != Firmware.PX4:
                raise ScenarioError("--sim px4 flies the px4 profile (use --profile px4)")
            result, stub_report = _fly_px4(prepared, fleet_file, options, speedup, duration, flight_timeout_s,
                                           progress, timings, shared_link)
            return _finish(out, name, plan, method, profile, speedup, result, stub_report, timings, t0)
        if sim != SIM_STUB:
            raise ScenarioError(f"--sim {sim!r} unknown (known: {SIM_STUB}, {SIM_ARDUCOPTER}, {SIM_PX4})")
        extra = dict(stub or {})
        kwargs = dict(vehicles=len(fleet_file.vehicles), base_port=0, profile=profile, speedup=speedup,
                      homes_file=str(out / FLEET_FILE), **extra)
        stub_fleet: Any
        if early is not None:
            stub_fleet = early.start(**kwargs)
        else:
            from sitl_stub import FleetConfig, StubFleet

            try:
                stub_fleet = StubFleet(FleetConfig(**kwargs)).start()
            except (ValueError, OSError) as exc:  # StubConfigError is a ValueError
                raise LinkError(f"cannot start the simulated fleet: {exc}") from None
        timeout = flight_timeout_s if flight_timeout_s is not None else 3.0 * duration / speedup + 20.0
        with stub_fleet as fleet:
            links = zip(fleet_file.vehicles, fleet.addresses, fleet.sysids, strict=True)
            targets = [VehicleTarget(v.id, f"udpout:{host}:{port}", sysid, v.home) for v, (host, port), sysid in links]
            t1 = time.monotonic()
            result = upload_fleet(prepared, targets, options, fly=True, flight_timeout_s=timeout, progress=progress,
                                  clock_rate=speedup)
            timings["upload_and_flight_s"] = time.monotonic() - t1
            if result.flown:
                fleet.wait_until(lambda r: _all_landed(r), 2.0)  # let the stub's last samples land in its report
            stub_report = fleet.report()
        return _finish(out, name, plan, method, profile, speedup, result, stub_report, timings, t0)
    finally:
        if early is not None:
            early.stop()


def _finish(out: Path, name: str, plan: Plan, method: str, profile: str, speedup: float, result: FleetResult,
            stub_report: dict[str, Any], timings: dict[str, float], t0: float) -> FlyReport:
    """The report (min separation: from the vehicles' own positions) written to DIR/report.json."""
    breaches = sum(int((v.get("flight") or {}).get("breaches") or 0) for v in stub_report.get("vehicles", []))
    breaches += sum(1 for v in result.vehicles for t in v.statustext if "fence breach" in t.lower())
    timings["total_s"] = time.monotonic() - t0
    assert plan.metrics is not None
    report = FlyReport(scenario=name, method=plan.method or method, profile=profile, speedup=speedup,
                       out_dir=str(out), fleet=result, stub_report=stub_report,
                       separation_required_m=plan.limits.separation_m, min_separation_m=result.min_separation_m,
                       breaches=breaches, plan_metrics=plan.metrics.to_json(),
                       timings_s={k: round(v, 3) for k, v in timings.items()},
                       planned_separation_m=None if plan.flight is None else plan.flight.min_separation_m)
    write_json_atomic(out / REPORT_FILE, _json_safe(report.to_json()))
    return report


def _fly_arducopter(prepared: Any, fleet_file: Any, options: UploadOptions, speedup: float, duration: float,
                    flight_timeout_s: float | None, progress: ProgressFn | None,
                    timings: dict[str, float]) -> tuple[FleetResult, dict[str, Any]]:
    """Start one ArduCopter SITL per fleet.json vehicle (its sysid, at its home), upload, fly, stop them."""
    from gcs_planner.service.arducopter_sitl import ArduCopterFleet

    with ArduCopterFleet([v.home for v in fleet_file.vehicles], [v.sysid for v in fleet_file.vehicles],
                         speedup=speedup) as sitl:
        result = _upload_and_fly_sitl(sitl.vehicles, prepared, fleet_file, options, speedup, duration,
                                      flight_timeout_s, progress, timings)
        info = {"sim": SIM_ARDUCOPTER, "binary": str(sitl.binary), "speedup": speedup,
                "vehicles": _sitl_vehicles(sitl.vehicles)}
    return result, info


def _fly_px4(prepared: Any, fleet_file: Any, options: UploadOptions, speed_factor: float, duration: float,
             flight_timeout_s: float | None, progress: ProgressFn | None, timings: dict[str, float],
             shared_link: bool) -> tuple[FleetResult, dict[str, Any]]:
    """Start one PX4 SITL per fleet.json vehicle (instance sysid - 1, at its home), upload, fly, stop them."""
    from gcs_planner.service.px4_sitl import Px4Fleet

    with Px4Fleet([v.home for v in fleet_file.vehicles], [v.sysid for v in fleet_file.vehicles],
                  speed_factor=speed_factor, shared_link=shared_link) as sitl:
        result = _upload_and_fly_sitl(sitl.vehicles, prepared, fleet_file, options, speed_factor, duration,
                                      flight_timeout_s, progress, timings)
        info = {"sim": SIM_PX4, "run_script": str(sitl.run_script), "speedup": speed_factor,
                "shared_link": shared_link, "vehicles": _sitl_vehicles(sitl.vehicles)}
    return result, info


def _upload_and_fly_sitl(vehicles: Any, prepared: Any, fleet_file: Any, options: UploadOptions, speedup: float,
                         duration: float, flight_timeout_s: float | None, progress: ProgressFn | None,
                         timings: dict[str, float]) -> FleetResult:
    """Upload to and fly the SITL vehicles started for fleet.json's (one each, in its order), which take ~1 s to
    come up and, ArduCopter, ~47 s of their own time before their pre-arm checks pass."""
    options = replace(options, heartbeat_timeout_s=max(options.heartbeat_timeout_s, SITL_HEARTBEAT_WAIT_S))
    timeout = (flight_timeout_s if flight_timeout_s is not None
               else 3.0 * duration / speedup + SITL_BOOT_ALLOWANCE_S / speedup + 60.0)
    targets = [VehicleTarget(v.id, veh.connection, v.sysid, v.home)
               for v, veh in zip(fleet_file.vehicles, vehicles, strict=True)]
    t1 = time.monotonic()
    result = upload_fleet(prepared, targets, options, fly=True, flight_timeout_s=min(timeout, MAX_FLIGHT_S),
                          progress=progress, clock_rate=speedup)
    timings["upload_and_flight_s"] = time.monotonic() - t1
    return result


def _sitl_vehicles(vehicles: Any) -> list[dict[str, Any]]:
    return [{"sysid": v.sysid, "instance": v.instance, "connection": v.connection} for v in vehicles]


def _all_landed(report: dict[str, Any]) -> bool:
    vs = report.get("vehicles", [])
    return bool(vs) and all(not (v.get("flight") or {}).get("armed", False) for v in vs)


def _json_safe(obj: Any) -> Any:
    """NaN/inf -> None, tuples -> lists, bytes -> hex: report.json is strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, bytes):
        return obj.hex()
    return obj
