"""Run a fleet of real PX4 SITL vehicles (`../shared/px4/run.sh`: PX4 with its SIH quadcopter, no Gazebo) for
`fly --sim px4` and the tests that meet the real autopilot.

PX4 fixes a vehicle's identity and ports by its instance number N: MAV_SYS_ID = N + 1 (set at every boot), the
ground-station link listens on UDP 18570 + N and sends to 127.0.0.1:14550 until it hears a ground station, then
answers where that one sends from (and its other links use 14580 + N, 14280 + N, 13030 + N). So the vehicle of
fleet.json sysid S is instance S - 1, its ports must be free, and the ground station reaches it in one of two ways:

- one port per vehicle: `udpout:127.0.0.1:<18570 + N>` (our own ephemeral port; PX4 answers to it);
- PX4's usual shared link: every vehicle on `udpin:127.0.0.1:14550`, told apart by sysid (`shared_link=True`).

Each vehicle runs in a fresh working directory (PX4 keeps parameters.bson and the home there), with its home from
PX4_HOME_LAT/LON/ALT and its simulation speed from PX4_SIM_SPEED_FACTOR. Stopped with SIGTERM (SIGKILL after 5 s);
the directories are removed unless kept.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from gcs_planner.errors import LinkError
from gcs_planner.service.sitl_processes import find_executable, port_free, stop_processes

RUN_ENV = "GCS_PX4_RUN"
_REPO = Path(__file__).resolve().parents[2]
DEFAULT_RUN = _REPO.parent / "shared" / "px4" / "run.sh"
SHARED_PORT = 14550
GCS_PORT_BASE = 18570
_OTHER_PORT_BASES = (14580, 14280, 13030)  # offboard, payload, gimbal links of instance N (+ N)
_MAX_SYSID = 100
_STOP_WAIT_S = 5.0
_START_CHECK_S = 0.5


def find_run_script() -> Path | None:
    """PX4 SITL's start script: $GCS_PX4_RUN, else ../shared/px4/run.sh beside the repository."""
    return find_executable(RUN_ENV, DEFAULT_RUN)


def busy_ports(sysids: Sequence[int], shared_link: bool) -> list[int]:
    """The UDP ports PX4 instances for these sysids (and the shared link) need that someone else holds."""
    ports = [base + s - 1 for s in sysids for base in (GCS_PORT_BASE, *_OTHER_PORT_BASES)]
    if shared_link:
        ports.append(SHARED_PORT)
    return [p for p in ports if not port_free(p)]


@dataclass(frozen=True)
class Px4Vehicle:
    """One running PX4: its sysid and instance, how the ground station reaches it, its process and directory."""

    sysid: int
    instance: int
    connection: str
    workdir: Path
    process: subprocess.Popen  # type: ignore[type-arg]


class Px4Fleet:
    """N PX4 SITL processes; use as a context manager. `vehicles[k].connection` is vehicle k's link."""

    def __init__(self, homes: Sequence[tuple[float, float, float]], sysids: Sequence[int], *,
                 speed_factor: float = 1.0, shared_link: bool = False, run_script: Path | None = None,
                 keep_dirs: bool = False) -> None:
        if len(homes) != len(sysids) or not homes:
            raise LinkError("a PX4 fleet needs one home per sysid (and at least one vehicle)")
        if len(set(sysids)) != len(sysids) or not all(1 <= int(s) <= _MAX_SYSID for s in sysids):
            raise LinkError(f"PX4 SITL sysids must be distinct, 1..{_MAX_SYSID} (instance = sysid - 1), got "
                            f"{list(sysids)}")
        found = run_script if run_script is not None else find_run_script()
        if found is None or not Path(found).is_file():
            raise LinkError(f"PX4 SITL not found (set ${RUN_ENV} or put run.sh at {DEFAULT_RUN})")
        if not (0 < speed_factor <= 20):
            raise LinkError(f"--speedup for PX4 SITL must be in (0, 20], got {speed_factor}")
        self.run_script = Path(found)
        self.homes = [tuple(float(x) for x in h) for h in homes]
        self.sysids = [int(s) for s in sysids]
        self.speed_factor = float(speed_factor)
        self.shared_link = shared_link
        self.keep_dirs = keep_dirs
        self._root: Path | None = None
        self.vehicles: list[Px4Vehicle] = []

    def start(self) -> Px4Fleet:
        """Start every vehicle; LinkError when its ports are taken or one exits at once (the others are stopped)."""
        busy = busy_ports(self.sysids, self.shared_link)
        if busy:
            raise LinkError(f"PX4 SITL needs UDP ports {', '.join(map(str, busy))} on 127.0.0.1 (fixed by its "
                            f"instance numbers, sysid - 1{', and the shared link' if self.shared_link else ''}), "
                            f"and they are in use")
        self._root = Path(tempfile.mkdtemp(prefix="px4-fleet-"))
        try:
            for home, sysid in zip(self.homes, self.sysids, strict=True):
                self.vehicles.append(self._start_one(home, sysid))
            time.sleep(_START_CHECK_S)
            for v in self.vehicles:
                if v.process.poll() is not None:
                    tail = (v.workdir / "px4.log").read_text(errors="replace")[-400:]
                    raise LinkError(f"PX4 SITL (sysid {v.sysid}) exited at start: {tail.strip()}")
        except BaseException:
            self.stop()
            raise
        return self

    def _start_one(self, home: tuple[float, ...], sysid: int) -> Px4Vehicle:
        assert self._root is not None
        instance = sysid - 1
        wd = self._root / f"instance-{instance}"
        env = dict(os.environ, PX4_HOME_LAT=f"{home[0]:.9f}", PX4_HOME_LON=f"{home[1]:.9f}",
                   PX4_HOME_ALT=f"{home[2]:.3f}")
        env.pop("PX4_SIM_SPEED_FACTOR", None)
        if self.speed_factor != 1.0:  # (PX4's rcS scales its link-loss timeouts by it, with `bc`)
            env["PX4_SIM_SPEED_FACTOR"] = f"{self.speed_factor:g}"
        wd.mkdir(parents=True)
        log = open(wd / "px4.log", "wb")  # noqa: SIM115 - the child owns it for its lifetime
        try:
            proc = subprocess.Popen([str(self.run_script), str(instance), str(wd / "work")], env=env, cwd=wd,
                                    stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    start_new_session=True)
        except OSError as exc:
            raise LinkError(f"cannot start {self.run_script}: {exc}") from None
        finally:
            log.close()
        conn = (f"udpin:127.0.0.1:{SHARED_PORT}" if self.shared_link
                else f"udpout:127.0.0.1:{GCS_PORT_BASE + instance}")
        return Px4Vehicle(sysid, instance, conn, wd, proc)

    def stop(self) -> None:
        """SIGTERM every vehicle (its process group: run.sh execs px4), SIGKILL what still runs after 5 s; remove
        the working directories."""
        stop_processes([v.process for v in self.vehicles], _STOP_WAIT_S, group=True)
        self.vehicles = []
        if self._root is not None and not self.keep_dirs:
            shutil.rmtree(self._root, ignore_errors=True)
            self._root = None

    def __enter__(self) -> Px4Fleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
