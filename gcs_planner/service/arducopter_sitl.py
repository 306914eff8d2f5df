"""Run a fleet of real ArduCopter SITL vehicles (`../shared/ardupilot/arducopter`) for `fly --sim arducopter`,
the calibration tool and the tests that meet the real autopilot.

Each vehicle is its own process in its own working directory (it writes eeprom.bin and logs there), with its own
instance number (-I k: ArduPilot derives its TCP and simulator ports from k, so k is chosen where those ports are
free), `MAV_SYSID` = the fleet.json sysid, its home at the fleet.json home, and serial0 sending to a UDP port on
127.0.0.1 where the ground station listens (`udpin:127.0.0.1:PORT`; ArduPilot streams to a link only once it has
heard a heartbeat on it). An optional second link per vehicle (serial1) goes to another port, for an independent
listener. Stopped with SIGTERM (SIGKILL after 5 s); the working directories are removed unless kept.
"""

from __future__ import annotations

import os
import random
import shutil
import socket
import subprocess
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from gcs_planner.errors import LinkError
from gcs_planner.service.sitl_processes import find_executable, port_free, stop_processes

BINARY_ENV = "GCS_ARDUCOPTER"
_REPO = Path(__file__).resolve().parents[2]
DEFAULT_BINARY = _REPO.parent / "shared" / "ardupilot" / "arducopter"
PARM_FILE = "copter.parm"  # the SITL's default parameters, beside the binary (Tools/autotest/default_params)
_MAX_INSTANCE = 250
_STOP_WAIT_S = 5.0


def find_binary() -> Path | None:
    """The ArduCopter SITL binary: $GCS_ARDUCOPTER, else ../shared/ardupilot/arducopter beside the repository."""
    return find_executable(BINARY_ENV, DEFAULT_BINARY)


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port nobody is bound to right now (bind port 0, read it, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _ports_free(instance: int) -> bool:
    """True if the ports ArduPilot SITL derives from -I instance are free: TCP 5760-5763 and UDP 5501, 9002-9005,
    each + 10 x instance."""
    base = 10 * instance
    checks = [(socket.SOCK_STREAM, 5760 + base + k) for k in range(4)]
    checks += [(socket.SOCK_DGRAM, p + base) for p in (5501, 9002, 9003, 9005)]
    return all(port_free(port, kind) for kind, port in checks)


@dataclass(frozen=True)
class SitlVehicle:
    """One running ArduCopter: its sysid, where the ground station listens for it, its process and directory."""

    sysid: int
    instance: int
    gcs_port: int
    listener_port: int | None
    workdir: Path
    process: subprocess.Popen  # type: ignore[type-arg]

    @property
    def connection(self) -> str:
        return f"udpin:127.0.0.1:{self.gcs_port}"


class ArduCopterFleet:
    """N ArduCopter SITL processes; use as a context manager. `vehicles[k].connection` is vehicle k's link."""

    def __init__(self, homes: Sequence[tuple[float, float, float]], sysids: Sequence[int], *, speedup: float = 5.0,
                 binary: Path | None = None, params: Mapping[str, float] | None = None, listeners: bool = False,
                 keep_dirs: bool = False, workdir: Path | None = None) -> None:
        if len(homes) != len(sysids) or not homes:
            raise LinkError("an ArduCopter fleet needs one home per sysid (and at least one vehicle)")
        found = binary if binary is not None else find_binary()
        if found is None or not Path(found).is_file():
            raise LinkError(f"ArduCopter SITL binary not found (set ${BINARY_ENV} or put it at {DEFAULT_BINARY})")
        if not (0 < speedup <= 100):
            raise LinkError(f"--speedup for ArduCopter SITL must be in (0, 100], got {speedup}")
        self.binary = Path(found)
        self.homes = [tuple(h) for h in homes]
        self.sysids = list(sysids)
        self.speedup = float(speedup)
        self.params = dict(params or {})
        self.listeners = listeners
        self.keep_dirs = keep_dirs
        self._root = workdir
        self._own_root: Path | None = None
        self.vehicles: list[SitlVehicle] = []

    def start(self) -> ArduCopterFleet:
        """Start every vehicle; LinkError when one cannot start (the others are stopped again)."""
        root = self._root
        if root is None:
            root = Path(tempfile.mkdtemp(prefix="arducopter-fleet-"))
            self._own_root = root
        used: set[int] = set()
        rng = random.Random(os.getpid() ^ int(time.monotonic() * 1e6))
        try:
            for k, (home, sysid) in enumerate(zip(self.homes, self.sysids, strict=True)):
                self.vehicles.append(self._start_one(root / f"vehicle-{k}-sysid-{sysid}", home, sysid, used, rng))
        except BaseException:
            self.stop()
            raise
        return self

    def _start_one(self, wd: Path, home: tuple[float, ...], sysid: int, used: set[int],
                   rng: random.Random) -> SitlVehicle:
        wd.mkdir(parents=True, exist_ok=True)
        lines = [f"MAV_SYSID {int(sysid)}"] + [f"{name} {value:g}" for name, value in self.params.items()]
        (wd / "extra.parm").write_text("\n".join(lines) + "\n", encoding="utf-8")
        parm = self.binary.parent / PARM_FILE
        defaults = f"{parm},extra.parm" if parm.is_file() else "extra.parm"
        for _ in range(40):
            instance = rng.randrange(1, _MAX_INSTANCE)
            if instance in used or not _ports_free(instance):
                continue
            used.add(instance)
            gcs_port = free_udp_port()
            listener = free_udp_port() if self.listeners else None
            cmd = [str(self.binary), "-I", str(instance), "-w", "--model", "+", "--speedup", f"{self.speedup:g}",
                   "--defaults", defaults, "--home", f"{home[0]:.9f},{home[1]:.9f},{home[2]:.3f},0",
                   "--serial0", f"udpclient:127.0.0.1:{gcs_port}"]
            if listener is not None:
                cmd += ["--serial1", f"udpclient:127.0.0.1:{listener}"]
            log = open(wd / "arducopter.log", "wb")  # noqa: SIM115 - the child owns it for its lifetime
            try:
                proc = subprocess.Popen(cmd, cwd=wd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        start_new_session=True)
            except OSError as exc:
                log.close()
                raise LinkError(f"cannot start {self.binary}: {exc}") from None
            log.close()
            time.sleep(0.3)
            if proc.poll() is None:
                return SitlVehicle(int(sysid), instance, gcs_port, listener, wd, proc)
            tail = (wd / "arducopter.log").read_text(errors="replace")[-300:]
            if "bind" not in tail.lower():
                raise LinkError(f"ArduCopter SITL (sysid {sysid}) exited at start: {tail.strip()}")
        raise LinkError("no free ArduCopter SITL instance number found (ports 5760+10k in use)")

    def stop(self) -> None:
        """SIGTERM every vehicle, SIGKILL what is still running after 5 s; remove the working directories."""
        stop_processes([v.process for v in self.vehicles], _STOP_WAIT_S, group=False)
        self.vehicles = []
        if self._own_root is not None and not self.keep_dirs:
            shutil.rmtree(self._own_root, ignore_errors=True)
            self._own_root = None

    def __enter__(self) -> ArduCopterFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
