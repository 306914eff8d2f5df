"""The plan store: one plan directory per plan id under STORE/plans/, runs (uploads, flights) under STORE/runs/.

A plan is planned into STORE/staging/ and renamed into place with its plan-info.json already inside, so a plan
directory is either complete or absent, and a restart (or a crash mid-plan) loses nothing and shows nothing
half-written. Every id and file name that comes from a request is checked against a strict pattern before it
is joined to a path, and the joined path is checked to stay inside the store.
"""

from __future__ import annotations

import json
import re
import secrets
import shutil
import threading
import time
from pathlib import Path
from typing import Any

from gcs_planner.errors import OutputError
from gcs_planner.files import ensure_dir, write_json_atomic
from gcs_planner.server.scenario_input import PLAN_ID_HEX

PLANS_DIR, RUNS_DIR, STAGING_DIR = "plans", "runs", "staging"
INFO_FILE = "plan-info.json"
SCENARIO_FILE = "scenario.json"
RUN_FILE = "run.json"
RUN_ID_HEX = 16
PLAN_ID_RE = re.compile(rf"[0-9a-f]{{{PLAN_ID_HEX}}}")
RUN_ID_RE = re.compile(rf"[0-9a-f]{{{RUN_ID_HEX}}}")
# a file a plan directory serves: one listed in its plan-info.json "files" (or plan-info.json), named plainly
FILE_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}\.[a-z]{1,10}")
FINISHED = ("done", "failed", "interrupted")


class BadId(ValueError):
    """A plan id, run id or file name that does not have the expected form (HTTP 400)."""


class NotFound(LookupError):
    """No such plan, run or file in the store (HTTP 404)."""


def check_plan_id(plan_id: str) -> str:
    if not PLAN_ID_RE.fullmatch(plan_id):
        raise BadId(f"plan id {plan_id[:40]!r} is not {PLAN_ID_HEX} lowercase hex digits")
    return plan_id


def check_run_id(run_id: str) -> str:
    if not RUN_ID_RE.fullmatch(run_id):
        raise BadId(f"run id {run_id[:40]!r} is not {RUN_ID_HEX} lowercase hex digits")
    return run_id


class PlanStore:
    """Plans and runs on disk with an in-memory index of their plan-info.json / run.json (thread-safe)."""

    def __init__(self, root: str | Path) -> None:
        self.root = ensure_dir(root).resolve()
        self._plans_dir = ensure_dir(self.root / PLANS_DIR)
        self._runs_dir = ensure_dir(self.root / RUNS_DIR)
        self._staging_dir = self.root / STAGING_DIR
        shutil.rmtree(self._staging_dir, ignore_errors=True)  # plans that were being made when we stopped
        ensure_dir(self._staging_dir)
        self._lock = threading.Lock()
        self._plans: dict[str, dict[str, Any]] = {}
        self._runs: dict[str, dict[str, Any]] = {}
        self.skipped: list[str] = []  # directories that are not a complete plan or run (named, left alone)
        self._load()

    # -- loading ----------------------------------------------------------------------------------------------
    def _load(self) -> None:
        for d in sorted(self._plans_dir.iterdir()):
            info = _read_json(d / INFO_FILE) if d.is_dir() and PLAN_ID_RE.fullmatch(d.name) else None
            if info is None or info.get("id") != d.name or not (d / "trajectories.json").is_file():
                self.skipped.append(str(d))
                continue
            self._plans[d.name] = info
        for d in sorted(self._runs_dir.iterdir()):
            run = _read_json(d / RUN_FILE) if d.is_dir() and RUN_ID_RE.fullmatch(d.name) else None
            if run is None or run.get("id") != d.name:
                self.skipped.append(str(d))
                continue
            if run.get("status") not in FINISHED:  # it was running when the service stopped
                run = {**run, "status": "interrupted", "error": "the service stopped during this run"}
                write_json_atomic(d / RUN_FILE, run)
            self._runs[d.name] = run

    # -- plans ------------------------------------------------------------------------------------------------
    def has_plan(self, plan_id: str) -> bool:
        with self._lock:
            return plan_id in self._plans

    def plan_info(self, plan_id: str) -> dict[str, Any]:
        """The plan's plan-info.json; BadId / NotFound."""
        check_plan_id(plan_id)
        with self._lock:
            info = self._plans.get(plan_id)
        if info is None:
            raise NotFound(f"no plan {plan_id} in the store")
        return info

    def plans(self) -> list[dict[str, Any]]:
        """Every plan's info, newest first."""
        with self._lock:
            return sorted(self._plans.values(), key=lambda i: str(i.get("created_utc", "")), reverse=True)

    def plan_dir(self, plan_id: str) -> Path:
        self.plan_info(plan_id)
        return self._plans_dir / plan_id

    def plan_file(self, plan_id: str, name: str) -> Path:
        """DIR/name of a stored plan: only the files its plan-info.json lists, and only inside it."""
        info = self.plan_info(plan_id)
        d = self._plans_dir / plan_id
        served = [*info.get("files", []), INFO_FILE]
        if not FILE_RE.fullmatch(name) or name not in served:
            raise NotFound(f"plan {plan_id} serves no file {name[:60]!r} (it serves {', '.join(served)})")
        path = (d / name).resolve()
        if path.parent != d.resolve() or not path.is_file():
            raise NotFound(f"plan {plan_id} has no {name}")
        return path

    def staging(self, plan_id: str) -> Path:
        """A fresh directory to plan `plan_id` into (removed by commit or discard)."""
        check_plan_id(plan_id)
        return ensure_dir(self._staging_dir / f"{plan_id}-{secrets.token_hex(4)}")

    def commit(self, plan_id: str, staging: Path, info: dict[str, Any]) -> dict[str, Any]:
        """Write info into the staged directory and rename it into place; a plan already there is kept (the
        same id is the same plan) and the staged copy discarded. Returns the stored info."""
        check_plan_id(plan_id)
        info = {**info, "id": plan_id}
        write_json_atomic(staging / INFO_FILE, info)
        target = self._plans_dir / plan_id
        with self._lock:
            if plan_id in self._plans:
                shutil.rmtree(staging, ignore_errors=True)
                return self._plans[plan_id]
            try:
                staging.rename(target)
            except OSError as exc:
                shutil.rmtree(staging, ignore_errors=True)
                raise OutputError(f"{target}: cannot store the plan: {exc.strerror or exc}") from None
            self._plans[plan_id] = info
        return info

    @staticmethod
    def discard(staging: Path) -> None:
        shutil.rmtree(staging, ignore_errors=True)

    # -- runs -------------------------------------------------------------------------------------------------
    def new_run_id(self) -> str:
        with self._lock:
            while True:
                run_id = secrets.token_hex(RUN_ID_HEX // 2)
                if run_id not in self._runs:
                    self._runs[run_id] = {"id": run_id, "status": "new"}
                    return run_id

    def run_dir(self, run_id: str) -> Path:
        check_run_id(run_id)
        return ensure_dir(self._runs_dir / run_id)

    def save_run(self, record: dict[str, Any]) -> None:
        """Write runs/<id>/run.json (atomic) and index it."""
        run_id = check_run_id(str(record["id"]))
        write_json_atomic(self.run_dir(run_id) / RUN_FILE, record)
        with self._lock:
            self._runs[run_id] = record

    def run_record(self, run_id: str) -> dict[str, Any]:
        check_run_id(run_id)
        with self._lock:
            run = self._runs.get(run_id)
        if run is None or run.get("status") == "new":
            raise NotFound(f"no run {run_id} in the store")
        return run

    def runs(self) -> list[dict[str, Any]]:
        with self._lock:
            return sorted((r for r in self._runs.values() if r.get("status") != "new"),
                          key=lambda r: float(r.get("created_s") or 0.0), reverse=True)


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    return data if isinstance(data, dict) else None


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
