"""Planning off the request path: a worker process plans a posted scenario into the store's staging area.

Why a process: planning is CPU-bound Python and numpy for ~0.1-2 s; on a thread it would hold the interpreter
lock against the event loop that serves the console and the flight streams. One job per plan id: a scenario
posted again while it is being planned waits for the same job, and one already stored is never planned again.
A planner's refusal (PlanningError: no plan found) is remembered for the id, since planning again would refuse
again; a worker that died is not.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs_planner.errors import PlannerError
from gcs_planner.server.scenario_input import PostedScenario
from gcs_planner.server.store import PlanStore, utc_now

MAX_VIOLATIONS_SHOWN = 50
# refusals that planning the same scenario again would repeat (kept for its id); others (disk full) are retried
_DETERMINISTIC = ("PlanningError", "SolverError", "EncodingError", "ScenarioError")


def _init_worker() -> None:
    """A planning worker: headless plotting, MAVLink 2, and the planner imported before the first job."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    os.environ.setdefault("MAVLINK20", "1")
    import gcs_planner.planning.service  # noqa: F401
    import gcs_planner.service.plan_dir  # noqa: F401


def _warm() -> bool:
    return True


def plan_into(staging: str, document: dict[str, Any], method: str, firmware: str) -> dict[str, Any]:
    """(In the worker.) Plan the scenario, write the plan directory into `staging`, return its plan-info; a
    PlannerError comes back as {"error": kind, "message": text} (exceptions with extra fields pickle badly)."""
    from gcs_planner.files import write_json_atomic
    from gcs_planner.planning.service import plan_scenario_full
    from gcs_planner.server.store import SCENARIO_FILE
    from gcs_planner.service.plan_dir import write_plan_dir
    from gcs_planner.world.scenario import parse_scenario

    try:
        scenario = parse_scenario(document, None)
        t0 = time.perf_counter()
        outcome = plan_scenario_full(scenario, method, firmware=firmware)
        planned_s = time.perf_counter() - t0
        written = write_plan_dir(outcome.plan, staging, firmware)
        write_json_atomic(Path(staging) / SCENARIO_FILE, document)
    except PlannerError as exc:
        return {"error": type(exc).__name__, "message": str(exc)}
    plan = outcome.plan
    m = plan.metrics
    assert m is not None
    metrics = {k: v for k, v in m.to_json().items() if k != "iteration_times_s"}
    fl = plan.flight
    flight = None if fl is None else {
        "firmware": fl.firmware, "model": fl.model, "verified": fl.verified, "duration_s": round(fl.duration_s, 3),
        "min_separation_m": _fin(fl.min_separation_m), "min_clearance_m": _fin(fl.min_clearance_m),
        "start_tolerance_s": fl.start_tolerance_s, "violations": list(fl.violations[:MAX_VIOLATIONS_SHOWN]),
        "waypoints": sum(len(d.waypoints_m) for d in fl.drones)}
    verified = m.verified is True
    flyable = verified and (fl is None or fl.verified) and not written.export_error
    return {"scenario": scenario.name, "method": method, "firmware": firmware, "drones": len(plan.drones),
            "vehicles": [d.id for d in plan.drones], "verified": verified,
            "flight_verified": None if fl is None else fl.verified, "flyable": flyable,
            "export_error": written.export_error, "files": sorted(written.files) + [SCENARIO_FILE],
            "metrics": metrics, "verify": {**outcome.report.to_json(),
                                           "violations": [v.to_json() for v in
                                                          outcome.report.violations[:MAX_VIOLATIONS_SHOWN]],
                                           "violation_count": len(outcome.report.violations)},
            "flight": flight, "planning_s": round(planned_s, 3), "verify_s": round(outcome.verify_s, 4)}


def _fin(v: float) -> float | None:
    return v if v == v and v not in (float("inf"), float("-inf")) else None


@dataclass
class PlanJob:
    """One plan being made; `settled` resolves once it is stored or has failed (status ready / failed)."""

    plan_id: str
    scenario: str
    method: str
    firmware: str
    submitted_s: float = field(default_factory=time.time)
    finished_s: float | None = None
    status: str = "queued"
    error: str = ""
    message: str = ""
    future: cf.Future[Any] | None = None
    settled: cf.Future[None] = field(default_factory=cf.Future)

    def to_json(self) -> dict[str, Any]:
        status = self.status
        if status == "queued" and self.future is not None and self.future.running():
            status = "planning"
        end = self.finished_s if self.finished_s is not None else time.time()
        out: dict[str, Any] = {"id": self.plan_id, "status": status, "scenario": self.scenario, "method": self.method,
                               "firmware": self.firmware, "elapsed_s": round(end - self.submitted_s, 3)}
        if self.error:
            out.update(error=self.error, message=self.message)
        return out


class Planner:
    """The planning worker pool and the jobs it runs, keyed by plan id."""

    def __init__(self, store: PlanStore, workers: int = 1) -> None:
        self.store = store
        self.workers = max(1, workers)
        self._lock = threading.RLock()
        self._jobs: dict[str, PlanJob] = {}
        self._pool: cf.ProcessPoolExecutor | None = None
        self._closed = False

    def _executor(self) -> cf.ProcessPoolExecutor:
        if self._pool is None:
            self._pool = cf.ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"),
                                                initializer=_init_worker)
        return self._pool

    def warm(self) -> None:
        """Start the worker process now, so the first plan does not wait for its imports."""
        with self._lock:
            self._executor().submit(_warm)

    def job(self, plan_id: str) -> PlanJob | None:
        with self._lock:
            return self._jobs.get(plan_id)

    def submit(self, posted: PostedScenario) -> PlanJob | None:
        """The job making posted.plan_id (started now, or the one already running or failed); None when the
        plan is already stored."""
        with self._lock:
            if self.store.has_plan(posted.plan_id):
                return None
            job = self._jobs.get(posted.plan_id)
            if job is not None:
                return job
            if self._closed:
                raise RuntimeError("the service is stopping")
            staging = self.store.staging(posted.plan_id)
            job = PlanJob(posted.plan_id, posted.scenario.name, posted.method, posted.firmware)
            self._jobs[posted.plan_id] = job
            try:
                job.future = self._executor().submit(plan_into, str(staging), posted.document, posted.method,
                                                     posted.firmware)
            except Exception as exc:
                self._settle(job, staging, None, exc)
                return job
        job.future.add_done_callback(lambda f: self._done(job, staging, f))
        return job

    def _done(self, job: PlanJob, staging: Path, fut: cf.Future[Any]) -> None:
        if fut.cancelled():
            self._settle(job, staging, None, RuntimeError("cancelled: the service is stopping"))
            return
        exc = fut.exception()
        self._settle(job, staging, None if exc is not None else fut.result(), exc)

    def _settle(self, job: PlanJob, staging: Path, info: dict[str, Any] | None, exc: BaseException | None) -> None:
        try:
            if info is not None and "error" not in info:
                self.store.commit(job.plan_id, staging, {**info, "created_utc": utc_now()})
                job.status = "ready"
                with self._lock:
                    self._jobs.pop(job.plan_id, None)  # the store answers from now on
            else:
                self.store.discard(staging)
                job.status = "failed"
                if info is not None:
                    job.error, job.message = str(info["error"]), str(info["message"])
                    if job.error not in _DETERMINISTIC:
                        with self._lock:
                            self._jobs.pop(job.plan_id, None)
                else:
                    job.error = "WorkerError"
                    job.message = f"the planning worker failed: {type(exc).__name__}: {exc}"
                    with self._lock:  # not the scenario's fault: the next request plans it again
                        self._jobs.pop(job.plan_id, None)
                        if isinstance(exc, cf.process.BrokenProcessPool) and self._pool is not None:
                            self._pool.shutdown(wait=False, cancel_futures=True)
                            self._pool = None
        except PlannerError as err:  # the store could not take it (disk full ...)
            job.status, job.error, job.message = "failed", type(err).__name__, str(err)
            with self._lock:
                self._jobs.pop(job.plan_id, None)
        finally:
            job.finished_s = time.time()
            if not job.settled.done():
                job.settled.set_result(None)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
