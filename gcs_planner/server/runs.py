"""Uploads and flights of stored plans, off the request path, each watched live (`live.FleetWatch`).

A run is one upload of a stored plan to vehicles, flown or not: `fly` starts a simulated fleet (sitl_stub in a
child process, every vehicle on its pad) and uploads and flies the plan on it as `gcs-planner fly` does;
`upload` sends the plan to named vehicles (fleet.json ids -> MAVLink connections) as `gcs-planner upload` does.
Both go through `prepare_upload`, which refuses a plan whose trajectories or modelled flight do not verify
again, and `upload_fleet`, the CLI's own code: the service only adds the watch. A run's record
(STORE/runs/<id>/run.json) is written when it starts and ends, with the final FleetResult and each vehicle's
trail; its live state is in memory and streamed.
"""

from __future__ import annotations

import concurrent.futures as cf
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs_planner.errors import PlannerError
from gcs_planner.mission.fleet_file import FLEET_FILE
from gcs_planner.server.live import FleetWatch
from gcs_planner.server.store import PlanStore
from gcs_planner.service.backend import NativeBackend
from gcs_planner.service.results import FleetResult, UploadOptions, VehicleTarget
from gcs_planner.service.upload import PreparedUpload, planned_duration_s, prepare_upload, targets_for, upload_fleet

KIND_FLY, KIND_UPLOAD = "fly", "upload"
MAX_SPEEDUP = 1000.0
DEFAULT_SPEEDUP = 20.0
SetFn = Callable[..., None]  # Runner._set(run, **changes): a run's status/phase changes, counted for the stream


@dataclass
class Run:
    """One upload or flight: its parameters, status (queued, running, done, failed), result and live watch."""

    id: str
    plan_id: str
    kind: str
    params: dict[str, Any]
    created_s: float = field(default_factory=time.time)
    status: str = "queued"
    phase: str = "queued"
    started_s: float | None = None
    finished_s: float | None = None
    error: str = ""
    result: dict[str, Any] | None = None
    watch: FleetWatch | None = None
    version: int = 0  # changes of status/phase (the watch counts its own samples)

    def record(self, trails: bool = True) -> dict[str, Any]:
        """JSON of the run (with the last live state, and each vehicle's trail when `trails`)."""
        out: dict[str, Any] = {"id": self.id, "plan_id": self.plan_id, "kind": self.kind, "params": self.params,
                               "status": self.status, "phase": self.phase, "created_s": self.created_s,
                               "started_s": self.started_s, "finished_s": self.finished_s, "error": self.error,
                               "result": self.result}
        if self.watch is not None:
            out["live"] = self.watch.snapshot()
            if trails:
                out["trails"] = self.watch.trails()
        return out

    @property
    def finished(self) -> bool:
        return self.status in ("done", "failed")

    def stamp(self) -> int:
        """Changes so far: the stream sends when this moves."""
        return self.version + (self.watch.version if self.watch is not None else 0)


class Runner:
    """Runs on a small thread pool (each run has its own threads per vehicle underneath)."""

    def __init__(self, store: PlanStore, workers: int = 2) -> None:
        self.store = store
        self._pool = cf.ThreadPoolExecutor(max(1, workers), thread_name_prefix="gcs-run")
        self._lock = threading.Lock()
        self._runs: dict[str, Run] = {}

    def get(self, run_id: str) -> Run | None:
        with self._lock:
            return self._runs.get(run_id)

    def start(self, plan_id: str, kind: str, params: dict[str, Any]) -> Run:
        run = Run(self.store.new_run_id(), plan_id, kind, params)
        with self._lock:
            self._runs[run.id] = run
        self.store.save_run(json_safe(run.record()))
        self._pool.submit(self._work, run)
        return run

    def _set(self, run: Run, **changes: Any) -> None:
        for k, v in changes.items():
            setattr(run, k, v)
        run.version += 1

    def _work(self, run: Run) -> None:
        self._set(run, status="running", phase="preparing", started_s=time.time())
        self.store.save_run(json_safe(run.record()))
        outcome: dict[str, Any]
        try:
            plan_dir = self.store.plan_dir(run.plan_id)
            work = fly_on_stub if run.kind == KIND_FLY else upload_to
            result = work(plan_dir, run, self._set)
            outcome = {"status": "done", "result": result}
        except PlannerError as exc:
            outcome = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
        except Exception as exc:  # a bug must end the run, named, not leave it running forever
            outcome = {"status": "failed", "error": f"internal error: {type(exc).__name__}: {exc}"}
        if run.watch is not None:
            run.watch.set_phase(outcome["status"])
        try:
            self.store.save_run(json_safe({**run.record(), **outcome, "phase": outcome["status"],
                                           "finished_s": time.time()}))
        except PlannerError:
            pass
        self._set(run, phase=outcome["status"], finished_s=time.time(), **outcome)  # last: the stream ends on it

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


def _watched(prepared: PreparedUpload, targets: list[VehicleTarget], options: UploadOptions, run: Run,
             set_: SetFn, *, fly: bool, flight_timeout_s: float | None,
             clock_rate: float | None = None) -> FleetResult:
    """upload_fleet with our own backend, whose sessions the watch samples on its own thread (`clock_rate`: the
    simulation's speed-up, for the telemetry rates)."""
    watch = FleetWatch(prepared.plan, targets, prepared.missions, prepared.fleet.firmware)
    run.watch = watch
    set_(run, phase="uploading")
    watch.set_phase("uploading")
    backend = NativeBackend(targets, options)
    stop = threading.Event()
    sampler = threading.Thread(target=watch.run_sampler, args=(backend, stop), name=f"watch-{run.id}", daemon=True)
    sampler.start()

    accepted: set[int] = set()

    def progress(vehicle_id: int, result: str) -> None:
        watch.on_upload(vehicle_id, result)
        if result == "ACCEPTED":
            accepted.add(vehicle_id)
        if fly and len(accepted) == len(targets) and run.phase == "uploading":
            set_(run, phase="flying")
            watch.set_phase("flying")

    try:
        result = upload_fleet(prepared, targets, options, backend=backend, fly=fly,
                              flight_timeout_s=flight_timeout_s, progress=progress, clock_rate=clock_rate)
    finally:
        stop.set()
        sampler.join(2.0)
        backend.close()
    watch.finish(result)
    watch.sample(backend)
    return result


def fly_on_stub(plan_dir: Path, run: Run, set_: SetFn, options: UploadOptions | None = None,
                stub: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Start a simulated fleet on the plan's pads (fleet.json homes), upload, fly, report (as `gcs-planner fly`
    does for a plan directory). PlanningError for a plan that does not verify again: nothing is started."""
    from gcs_planner.service.stub_process import StubProcess

    speedup = float(run.params.get("speedup", DEFAULT_SPEEDUP))
    prepared = prepare_upload(plan_dir)
    fleet_file = prepared.fleet
    options = options or UploadOptions()
    set_(run, phase="starting the simulated fleet")
    kwargs = dict(vehicles=len(fleet_file.vehicles), base_port=0, profile=fleet_file.firmware, speedup=speedup,
                  homes_file=str(plan_dir / FLEET_FILE), **dict(stub or {}))
    timeout = 3.0 * planned_duration_s(prepared.plan) / speedup + 20.0
    t0 = time.monotonic()
    with StubProcess(**kwargs) as fleet:
        targets = [VehicleTarget(v.id, f"udpout:{host}:{port}", sysid, v.home)
                   for v, (host, port), sysid in zip(fleet_file.vehicles, fleet.addresses, fleet.sysids, strict=True)]
        result = _watched(prepared, targets, options, run, set_, fly=True, flight_timeout_s=timeout,
                          clock_rate=speedup)
        if result.flown:
            fleet.wait_until(_all_landed, 2.0)
        stub_report = fleet.report()
    plan = prepared.plan
    breaches = sum(int((v.get("flight") or {}).get("breaches") or 0) for v in stub_report.get("vehicles", []))
    return json_safe({"ok": result.all_completed, "sim": "stub", "speedup": speedup, "profile": fleet_file.firmware,
                      "separation_required_m": plan.limits.separation_m,
                      "planned_separation_m": None if plan.flight is None else plan.flight.min_separation_m,
                      "breaches": breaches, "elapsed_s": round(time.monotonic() - t0, 3),
                      "fleet": result.to_json(), "stub": stub_report})


def upload_to(plan_dir: Path, run: Run, set_: SetFn) -> dict[str, Any]:
    """Upload (and with params.fly, fly) the plan to the vehicles named in params.vehicles (id -> connection)."""
    p = run.params
    prepared = prepare_upload(plan_dir)
    vehicles = {int(k): str(v) for k, v in dict(p["vehicles"]).items()}
    targets = targets_for(prepared.fleet, vehicles=vehicles)
    options = UploadOptions(stall_s=float(p.get("stall_s", UploadOptions.stall_s)),
                            mission_only=bool(p.get("mission_only", False)))
    fly = bool(p.get("fly", False))
    result = _watched(prepared, targets, options, run, set_, fly=fly, flight_timeout_s=p.get("flight_timeout_s"))
    return json_safe({"ok": result.all_completed if fly else result.all_accepted, "fly": fly,
                      "separation_required_m": prepared.plan.limits.separation_m, "fleet": result.to_json()})


def _all_landed(report: dict[str, Any]) -> bool:
    vs = report.get("vehicles", [])
    return bool(vs) and all(not (v.get("flight") or {}).get("armed", False) for v in vs)


def json_safe(obj: Any) -> Any:
    """NaN/inf -> None, tuples -> lists, bytes -> hex: strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, bytes):
        return obj.hex()
    return obj
