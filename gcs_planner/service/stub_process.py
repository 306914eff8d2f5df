"""Run a `sitl_stub.StubFleet` in a child process, with the few calls `fly` and the upload benchmark need.

Why a process: at 200x simulated speed one millisecond of real time is 0.2 s of flight. In our own process the
stub's loop competes with the client threads for the interpreter lock, so the fleet's MISSION_START burst gets
interleaved with simulation ticks and vehicles start seconds (simulated) apart; in a child process the burst
reaches the stub within a fraction of a millisecond, and the figures of the benchmark are the client's own.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Callable
from typing import Any

from gcs_planner.errors import LinkError

_START_TIMEOUT_S = 30.0
_CALL_TIMEOUT_S = 10.0
_CONFIG_WAIT_S = 600.0  # a child spawned ahead waits this long for its configuration, then exits


def _serve(conn: Any, config_kwargs: dict[str, Any] | None) -> None:
    from sitl_stub import FleetConfig, StubFleet

    if config_kwargs is None:  # spawned ahead (StubProcess.spawn): the configuration follows on the pipe
        if not conn.poll(_CONFIG_WAIT_S):
            return  # the parent never sent it (it failed before it could): exit, bounded
        try:
            config_kwargs = conn.recv()
        except (EOFError, OSError):
            return
        if not isinstance(config_kwargs, dict):
            return
    try:
        fleet = StubFleet(FleetConfig(**config_kwargs)).start()
    except Exception as exc:  # reported to the parent as one line
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    try:
        conn.send(("ok", (fleet.addresses, fleet.sysids)))
        while True:
            if not conn.poll(1.0):
                continue
            cmd = conn.recv()
            if cmd == "report":
                conn.send(fleet.report())
            else:
                break
    except (EOFError, OSError):
        pass  # the parent went away
    finally:
        fleet.stop()
        try:
            conn.send(("stopped", None))
        except (OSError, ValueError):
            pass


class StubProcess:
    """A StubFleet in a child process: `addresses`, `sysids`, `report()`, `wait_until()`, `stop()`.

    `config_kwargs` are FleetConfig fields (plain data: they cross a process boundary)."""

    def __init__(self, **config_kwargs: Any) -> None:
        self._kwargs = config_kwargs
        self._ctx = mp.get_context("spawn")
        self._proc: Any = None
        self._conn: Any = None
        self.addresses: list[tuple[str, int]] = []
        self.sysids: list[int] = []
        self._last_report: dict[str, Any] = {}
        self._spawned_ahead = False

    def spawn(self) -> StubProcess:
        """Start the child process now, its fleet later (`start` sends the configuration): the interpreter's
        start and the stub's imports (~1-2 s) then overlap the caller's own work, e.g. planning the fleet's
        homes. A spawned child that never gets its configuration exits after _CONFIG_WAIT_S or with its parent."""
        if self._proc is None:
            parent, child = self._ctx.Pipe()
            self._conn = parent
            self._proc = self._ctx.Process(target=_serve, args=(child, None), name="sitl-stub", daemon=True)
            self._proc.start()
            self._spawned_ahead = True
        return self

    def start(self, **config_kwargs: Any) -> StubProcess:
        """Start the fleet (once; `config_kwargs` complete the constructor's FleetConfig fields); LinkError if it
        does not come up within 30 s or its configuration is refused."""
        self._kwargs.update(config_kwargs)
        if self._proc is not None and not self._spawned_ahead:
            return self
        if self._proc is None:
            parent, child = self._ctx.Pipe()
            self._conn = parent
            self._proc = self._ctx.Process(target=_serve, args=(child, self._kwargs), name="sitl-stub",
                                           daemon=True)
            self._proc.start()
        else:
            self._spawned_ahead = False
            try:
                self._conn.send(dict(self._kwargs))
            except (OSError, ValueError):
                self.stop()
                raise LinkError("the simulated fleet process exited before it was configured") from None
        parent = self._conn
        if not parent.poll(_START_TIMEOUT_S):
            self.stop()
            raise LinkError(f"the simulated fleet did not start within {_START_TIMEOUT_S:g} s")
        status, payload = parent.recv()
        if status != "ok":
            self.stop()
            raise LinkError(f"cannot start the simulated fleet: {payload}")
        addresses, sysids = payload
        self.addresses = [tuple(a) for a in addresses]  # type: ignore[misc]
        self.sysids = list(sysids)
        return self

    def report(self) -> dict[str, Any]:
        """The stub's JSON report (the last one seen if the child is gone)."""
        if self._conn is None or self._proc is None or not self._proc.is_alive():
            return self._last_report
        try:
            self._conn.send("report")
            if self._conn.poll(_CALL_TIMEOUT_S):
                self._last_report = self._conn.recv()
        except (EOFError, OSError):
            pass
        return self._last_report

    def wait_until(self, predicate: Callable[[dict[str, Any]], bool], timeout_s: float) -> bool:
        """Poll predicate(report()) every 50 ms, for at most `timeout_s` (s)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate(self.report()):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)

    def stop(self) -> None:
        """Stop the fleet (its final report is kept for report()) and reap the process, bounded."""
        if self._proc is None:
            return
        if self._proc.is_alive():
            if not self._spawned_ahead:  # a child still waiting for its configuration has no report
                self.report()
            try:
                self._conn.send("stop")
            except (OSError, ValueError):
                pass
            self._proc.join(_CALL_TIMEOUT_S)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(5.0)
        self._conn.close()
        self._proc = None

    def __enter__(self) -> StubProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
