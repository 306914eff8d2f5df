"""Upload a plan directory to N vehicles at once: verify -> encode -> check -> fence, rally, mission -> read back.

One thread per vehicle runs the backend's upload (the protocol core inside it is sans-I/O); a vehicle that is
down or refuses only affects its own result. With `fly=True` the fleet is flown only if every vehicle accepted.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from gcs_planner.errors import FileFormatError, PlannerError, PlanningError
from gcs_planner.mission.checks import check_missions
from gcs_planner.mission.encode import VehicleMissions, encode_vehicle, pad_home
from gcs_planner.mission.fleet_file import FLEET_FILE, FleetFile, read_fleet
from gcs_planner.mission.items import Firmware
from gcs_planner.planning.trajectories import Plan, read_plan
from gcs_planner.planning.verify import verify_plan
from gcs_planner.service.backend import Backend, NativeBackend
from gcs_planner.service.results import (
    MAX_FLIGHT_S,
    FleetResult,
    UploadOptions,
    VehicleResult,
    VehicleTarget,
    check_wait_s,
)

TRAJECTORIES_FILE = "trajectories.json"
ProgressFn = Callable[[int, str], None]  # (vehicle_id, "started" | "accepted" | result name)


@dataclass(frozen=True)
class PreparedUpload:
    """A plan directory read, verified, encoded and checked: what would be sent to each vehicle."""

    plan: Plan
    fleet: FleetFile
    missions: Mapping[int, VehicleMissions]
    problems: Mapping[int, tuple[str, ...]]  # check failures per vehicle id (empty tuple: fit to send)


def prepare_upload(plan_dir: str | Path) -> PreparedUpload:
    """Read DIR/trajectories.json and DIR/fleet.json, refuse an unverified plan (PlanningError: nothing is
    sent), encode every vehicle and run the pre-upload checks. FileFormatError for missing/malformed files."""
    d = Path(plan_dir)
    if not d.is_dir():
        raise FileFormatError(f"{d} is not a plan directory (make one with: gcs-planner plan SCENARIO --out {d})")
    for name in (TRAJECTORIES_FILE, FLEET_FILE):
        if not (d / name).is_file():
            raise FileFormatError(f"{d / name} is missing (make the directory with gcs-planner plan / export)")
    plan = read_plan(d / TRAJECTORIES_FILE)
    if plan.metrics is None or plan.metrics.verified is not True:  # a string "no" is truthy: only True counts
        raise PlanningError(f"{d / TRAJECTORIES_FILE}: metrics.verified is "
                            f"{None if plan.metrics is None else plan.metrics.verified!r}; an unverified plan is "
                            f"never uploaded (run gcs-planner verify {d}); nothing was sent")
    # The stored flag is only a claim (the file may have been edited since): verify the trajectories again.
    report = verify_plan(plan)
    if not report.ok:
        first = "; ".join(f"drone {v.drone_id} segment {v.segment} {v.kind}: {v.detail}"
                          for v in report.violations[:3])
        raise PlanningError(f"{d / TRAJECTORIES_FILE}: the independent verifier rejects the trajectories "
                            f"({len(report.violations)} violation(s), e.g. {first}) although metrics.verified is "
                            f"true; nothing was sent (see gcs-planner verify {d})")
    fleet = read_fleet(d / FLEET_FILE)
    check_fleet_matches_plan(plan, fleet, where=str(d / FLEET_FILE))
    return prepare_from(flight_for(plan, fleet.firmware), fleet)


def check_fleet_matches_plan(plan: Plan, fleet: FleetFile, where: str = FLEET_FILE) -> None:
    """FileFormatError unless fleet.json carries the verified plan's origin, limits, area, zones and pads.

    The pre-upload checks judge the missions against fleet.json; a fleet.json edited apart from
    trajectories.json (wider limits, a zone removed, a moved pad) would make them judge the wrong world."""
    def close(a: float | None, b: float | None, tol: float) -> bool:
        if a is None or b is None:
            return a is b
        return math.isfinite(a) and math.isfinite(b) and abs(a - b) <= tol

    def fail(what: str, got: object, want: object) -> None:
        raise FileFormatError(f"{where}: {what} is {got} but trajectories.json says {want}; fleet.json must be "
                              f"the export of the verified plan (re-run gcs-planner export); nothing was sent")

    o, po = fleet.origin, plan.origin
    if not (close(o.lat_deg, po.lat_deg, 1e-9) and close(o.lon_deg, po.lon_deg, 1e-9)
            and close(o.alt_amsl_m, po.alt_amsl_m, 1e-6)):
        fail("origin", o.to_json(), po.to_json())
    fl, pl = fleet.limits.to_json(fleet.speed_mps), plan.limits.to_json(plan.speed_mps)
    for key in sorted(set(fl) | set(pl)):
        if not close(fl.get(key), pl.get(key), 1e-9):
            fail(f"limits.{key}", fl.get(key), pl.get(key))
    fa = [c for p in fleet.area_m for c in p]
    pa = [c for p in plan.area_m for c in p]
    if len(fa) != len(pa) or not all(close(a, b, 1e-9) for a, b in zip(fa, pa, strict=True)):
        fail("area", fleet.area_m, plan.area_m)

    def zones_equal(za: tuple, zb: tuple) -> bool:
        return len(za) == len(zb) and all(
            len(a) == len(b) and all(close(p[0], q[0], 1e-9) and close(p[1], q[1], 1e-9)
                                     for p, q in zip(a, b, strict=True)) for a, b in zip(za, zb, strict=True))

    if not zones_equal(fleet.no_fly_zones, plan.no_fly_zones):
        fail("no_fly_zones", f"{len(fleet.no_fly_zones)} zone(s) {fleet.no_fly_zones}",
             f"{len(plan.no_fly_zones)} zone(s) {plan.no_fly_zones}")
    drones = {dr.id: dr for dr in plan.drones}
    ids = sorted(v.id for v in fleet.vehicles)
    if ids != sorted(drones):
        fail("the vehicle set", ids, sorted(drones))
    for v in fleet.vehicles:
        dr = drones[v.id]
        if not (close(v.pad_m[0], dr.pad_m[0], 1e-6) and close(v.pad_m[1], dr.pad_m[1], 1e-6)):
            fail(f"vehicle {v.id} pad_m", list(v.pad_m), list(dr.pad_m))
        home = pad_home(plan, dr)
        if not (close(v.home[0], home[0], 1e-7) and close(v.home[1], home[1], 1e-7)
                and close(v.home[2], home[2], 0.01)):
            fail(f"vehicle {v.id} home", list(v.home), [round(c, 8) for c in home])


def flight_for(plan: Plan, firmware: str) -> Plan:
    """The plan with a verified fitted flight for an ArduPilot fleet (gcs_planner.flight.fit): fitted now when
    the plan has none, else the stored missions modelled and verified again. PlanningError (nothing is sent)
    when the modelled flight breaks a rule. Other firmware: the plan as it is."""
    if firmware != Firmware.ARDUPILOT:
        return plan
    from gcs_planner.flight.fit import check_flight

    plan = _fitted(plan, firmware)
    report = check_flight(plan)
    if not report.ok:
        failures = [f"drone {v.drone_id} {v.kind}: {v.detail}" for v in report.violations[:3]]
        raise PlanningError(f"the plan's missions, flown as {firmware} flies them (modelled), break the rules "
                            f"({len(report.violations)} violation(s), e.g. {'; '.join(failures)}); nothing was "
                            f"sent (re-plan it)")
    return plan


def _fitted(plan: Plan, firmware: str) -> Plan:
    if plan.flight is not None and plan.flight.firmware == firmware:
        return plan
    from gcs_planner.flight.fit import fit_flight

    return replace(plan, flight=fit_flight(plan, firmware=firmware))


def prepare_from(plan: Plan, fleet: FleetFile) -> PreparedUpload:
    """Encode and check `plan` for the vehicles of `fleet` (a verified plan; see prepare_upload). An ArduPilot or
    PX4 fleet gets the missions of the plan's flight fitted to its firmware (fitted here if the plan has none);
    a drone whose modelled flight breaks a rule has that as a check problem."""
    from gcs_planner.flight.params import MOTION

    flight_problems: dict[int, list[str]] = {}
    if fleet.firmware in MOTION:
        plan = _fitted(plan, fleet.firmware)
        if plan.flight is not None and not plan.flight.verified:
            from gcs_planner.flight.fit import check_flight

            for v in check_flight(plan).violations:
                flight_problems.setdefault(v.drone_id, []).append(
                    f"vehicle {v.drone_id}: modelled flight: {v.kind}: {v.detail}")
    drones = {dr.id: dr for dr in plan.drones}
    missions: dict[int, VehicleMissions] = {}
    problems: dict[int, tuple[str, ...]] = {}
    for v in fleet.vehicles:
        if v.id not in drones:
            raise FileFormatError(f"fleet.json vehicle {v.id} has no trajectory in trajectories.json")
        try:
            vm = encode_vehicle(plan, drones[v.id], firmware=fleet.firmware)
        except PlannerError as exc:
            missions[v.id] = VehicleMissions(v.id, (), (), ())
            problems[v.id] = (f"vehicle {v.id}: cannot encode: {exc}",)
            continue
        missions[v.id] = vm
        problems[v.id] = (*flight_problems.get(v.id, [])[:3], *(p.text for p in check_missions(vm, fleet)))
    return PreparedUpload(plan, fleet, missions, problems)


def targets_for(fleet: FleetFile, *, vehicles: Mapping[int, str] | None = None, base_port: int | None = None,
                host: str = "127.0.0.1", sysid_from_fleet: bool = True) -> list[VehicleTarget]:
    """Where each fleet vehicle is: `vehicles` maps id -> connection string (only those are uploaded), or
    `base_port` P puts the k-th fleet vehicle at udpout:HOST:P+k (a `sitl-stub --base-port P` fleet)."""
    if vehicles:
        unknown = sorted(set(vehicles) - {v.id for v in fleet.vehicles})
        if unknown:
            raise FileFormatError(f"--vehicle {unknown[0]}: fleet.json has no such vehicle "
                                  f"(vehicles: {', '.join(str(v.id) for v in fleet.vehicles)})")
        return [VehicleTarget(v.id, vehicles[v.id], v.sysid if sysid_from_fleet else None, v.home)
                for v in fleet.vehicles if v.id in vehicles]
    if base_port is None:
        raise FileFormatError("say where the vehicles are: --vehicle ID=CONNECTION ... or --fleet-base-port P")
    if not 1 <= base_port <= 65535 - len(fleet.vehicles):
        raise FileFormatError(f"--fleet-base-port {base_port} is out of range")
    return [VehicleTarget(v.id, f"udpout:{host}:{base_port + k}", v.sysid, v.home)
            for k, v in enumerate(fleet.vehicles)]


def upload_fleet(prepared: PreparedUpload, targets: Sequence[VehicleTarget], options: UploadOptions | None = None,
                 *, backend: Backend | None = None, fly: bool = False, flight_timeout_s: float | None = None,
                 progress: ProgressFn | None = None, clock_rate: float | None = None) -> FleetResult:
    """Upload to every target concurrently; with `fly`, arm and start the fleet only if all accepted
    (`clock_rate`: the vehicles' clock rate if known, a simulator's speed-up: see flight.stream_rates).

    Vehicles failing the pre-upload checks are refused before anything is sent to any vehicle of the fleet
    (result CHECK_FAILED). Raises LinkError only for a connection that cannot be opened at all."""
    options = options or UploadOptions()
    if flight_timeout_s is not None:
        check_wait_s("flight_timeout_s", flight_timeout_s, MAX_FLIGHT_S)
    t0 = time.monotonic()
    own_backend = backend is None
    be: Backend = backend if backend is not None else NativeBackend(targets, options)
    results: dict[int, VehicleResult] = {}
    failing = {t.vehicle_id for t in targets if prepared.problems.get(t.vehicle_id)}
    try:
        if failing:
            for t in targets:
                if t.vehicle_id in failing:
                    probs = prepared.problems[t.vehicle_id]
                    results[t.vehicle_id] = VehicleResult(
                        t.vehicle_id, t.sysid, t.connection, False, "CHECK_FAILED",
                        reason=f"{len(probs)} pre-upload check problem(s): " + "; ".join(probs[:3]))
                else:
                    results[t.vehicle_id] = VehicleResult(
                        t.vehicle_id, t.sysid, t.connection, False, "NOT_SENT",
                        reason="not sent: other vehicles of the fleet failed the pre-upload checks")
        else:
            _run_threads(be, prepared, targets, results, progress)
        ordered = tuple(results[t.vehicle_id] for t in targets)
        fleet_result = FleetResult(ordered, elapsed_s=time.monotonic() - t0)
        if fly:
            if not fleet_result.all_accepted:
                refused = [str(v.vehicle_id) for v in ordered if not v.accepted]
                return replace(fleet_result, note=f"not flown: vehicle(s) {', '.join(refused)} refused; the fleet "
                                                  f"starts only as a whole, so none was armed")
            from gcs_planner.service.flight import PAD_TOLERANCE_M, fly_fleet

            if not isinstance(be, NativeBackend):
                return replace(fleet_result, note=f"not flown: backend {be.name} cannot fly")
            timeout = flight_timeout_s if flight_timeout_s is not None else _flight_timeout(prepared.plan, 1.0)
            fleet_result = fly_fleet(be, targets, fleet_result, prepared.missions, timeout_s=timeout,
                                     pad_tolerance_m=PAD_TOLERANCE_M, plan=prepared.plan, clock_rate=clock_rate)
            fleet_result = replace(fleet_result, elapsed_s=time.monotonic() - t0)
        return fleet_result
    finally:
        if own_backend:
            be.close()


def _run_threads(be: Backend, prepared: PreparedUpload, targets: Sequence[VehicleTarget],
                 results: dict[int, VehicleResult], progress: ProgressFn | None) -> None:
    lock = threading.Lock()

    def work(t: VehicleTarget) -> None:
        if progress:
            progress(t.vehicle_id, "started")
        try:
            r = be.upload(t, prepared.missions[t.vehicle_id])
        except PlannerError as exc:
            r = VehicleResult(t.vehicle_id, t.sysid, t.connection, False, type(exc).__name__, reason=str(exc))
        except Exception as exc:  # a bug in one vehicle's thread must not hide the others' results
            r = VehicleResult(t.vehicle_id, t.sysid, t.connection, False, "INTERNAL_ERROR",
                              reason=f"{type(exc).__name__}: {exc}")
        with lock:
            results[t.vehicle_id] = r
        if progress:
            progress(t.vehicle_id, r.result)

    threads = [threading.Thread(target=work, args=(t,), name=f"upload-{t.vehicle_id}", daemon=True)
               for t in targets]
    for th in threads:
        th.start()
    for th in threads:
        th.join()


def planned_duration_s(plan: Plan) -> float:
    """The plan's flight time (s): its modelled flight's when it has one, else its trajectories' last time."""
    if plan.flight is not None:
        return plan.flight.duration_s
    return max((d.times_s[-1] for d in plan.drones), default=0.0)


def _flight_timeout(plan: Plan, speedup: float) -> float:
    """Bound on a flight (s, ours): the plan's duration at `speedup`, doubled, plus a margin for take-off and
    landing (each vehicle's own clock bounds it more tightly: service.flight)."""
    return 2.0 * planned_duration_s(plan) / max(speedup, 1e-6) + 30.0
