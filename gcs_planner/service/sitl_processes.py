"""What running a fleet of real-autopilot SITL processes needs, whichever autopilot it is: find the executable,
tell whether a local port is free, stop the processes (SIGTERM, then SIGKILL after a bounded wait)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path


def find_executable(env_var: str, default: Path) -> Path | None:
    """$env_var if it names an executable file, else `default` if it is one, else None."""
    env = os.environ.get(env_var)
    for cand in ([Path(env)] if env else []) + [default]:
        if cand.is_file() and os.access(cand, os.X_OK):
            return cand
    return None


def port_free(port: int, kind: int = socket.SOCK_DGRAM) -> bool:
    """True if nobody holds `port` (UDP, or TCP with kind SOCK_STREAM) on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def stop_processes(processes: Sequence[subprocess.Popen], wait_s: float, *, group: bool) -> None:  # type: ignore[type-arg]
    """SIGTERM every running process (its whole process group with `group`), wait up to wait_s for all of them
    together, SIGKILL what still runs and wait for it (up to wait_s more each)."""
    for p in processes:
        if p.poll() is None:
            _signal(p, signal.SIGTERM, group)
    deadline = time.monotonic() + wait_s
    for p in processes:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            _signal(p, signal.SIGKILL, group)
            p.wait(timeout=wait_s)


def _signal(p: subprocess.Popen, sig: int, group: bool) -> None:  # type: ignore[type-arg]
    try:
        if group:
            os.killpg(p.pid, sig)
        else:
            p.send_signal(sig)
    except OSError:
        pass
