"""What the upload / fly service takes and returns: frozen values, JSON-ready."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from gcs_planner.errors import FileFormatError
from gcs_planner.protocol.identity import DEFAULT_GCS_COMPID, DEFAULT_GCS_SYSID
from gcs_planner.protocol.transfer import (
    DEFAULT_NO_SPACE_WAIT_S,
    DEFAULT_RETRIES,
    DEFAULT_STALL_S,
    DEFAULT_TIMEOUT_S,
)

Home = tuple[float, float, float]  # (lat_deg, lon_deg, alt_amsl_m)
MAX_WAIT_S = 3600.0  # (s) no single wait of an upload is longer than an hour
MAX_RETRIES = 100
MAX_FLIGHT_S = 86400.0  # (s) bound on a whole flight


def check_wait_s(name: str, value: object, upper_s: float = MAX_WAIT_S, *, zero_ok: bool = False) -> float:
    """`value` as seconds if finite and in (0, upper_s] ([0, ...] with zero_ok); FileFormatError naming it."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and (
        0 <= value if zero_ok else 0 < value) and value <= upper_s
    if not ok:
        raise FileFormatError(f"{name} must be a finite number of seconds in {'[' if zero_ok else '('}0, "
                              f"{upper_s:g}], got {value!r}")
    return float(value)  # type: ignore[arg-type]


@dataclass(frozen=True)
class VehicleTarget:
    """Where to find one vehicle: plan id, connection string, expected sysid (None: whoever answers on a
    dedicated link) and its home (lat_deg, lon_deg, alt_amsl_m) for ArduPilot's seq-0 item."""

    vehicle_id: int
    connection: str
    sysid: int | None
    home: Home


@dataclass(frozen=True)
class UploadOptions:
    """Knobs of an upload. Times in seconds. `timeout_s` / `retries`: the first exchange with a vehicle whose
    link is not measured yet (the spec's 1.5 s, 5 retries); afterwards each link's measured round trip sets the
    timeouts, and `stall_s` without progress ends a transfer or command. `feasibility_wait_s` is how long after
    the mission ACK a PX4-like vehicle may still drop the mission (MISSION_CURRENT.mission_state = NO_MISSION)."""

    timeout_s: float = DEFAULT_TIMEOUT_S
    retries: int = DEFAULT_RETRIES
    stall_s: float = DEFAULT_STALL_S
    gcs_sysid: int = DEFAULT_GCS_SYSID
    gcs_compid: int = DEFAULT_GCS_COMPID
    mission_only: bool = False
    signing_key: bytes | None = field(default=None, repr=False)
    feasibility_wait_s: float = 2.0
    heartbeat_timeout_s: float = 5.0
    capability_timeout_s: float = DEFAULT_STALL_S
    no_space_wait_s: float = DEFAULT_NO_SPACE_WAIT_S
    readback: bool = True
    pace: bool | None = None  # in flight, keep the fleet on its common schedule (flight.pacing); None: for PX4

    def __post_init__(self) -> None:
        # every wait of an upload is bounded by these: inf or NaN would make one unbounded (NaN never expires)
        for name in ("timeout_s", "stall_s", "heartbeat_timeout_s", "capability_timeout_s"):
            check_wait_s(f"upload option {name}", getattr(self, name))
        for name in ("feasibility_wait_s", "no_space_wait_s"):
            check_wait_s(f"upload option {name}", getattr(self, name), zero_ok=True)
        if not (isinstance(self.retries, int) and 0 <= self.retries <= MAX_RETRIES):
            raise FileFormatError(f"upload option retries must be an integer 0-{MAX_RETRIES}, got {self.retries!r}")


@dataclass(frozen=True)
class TransferSummary:
    """One transfer as it happened: mission type name, direction, item count, result name, seconds taken,
    retries (re-sends on our timeouts, plus restarts), the vehicle's opaque_id for the list (0 when it gives none)
    and every message we sent."""

    mission_type: str
    direction: str
    count: int
    result: str
    elapsed_s: float
    retries: int = 0
    opaque_id: int = 0
    sent: int = 0


@dataclass(frozen=True)
class FlightOutcome:
    """How one vehicle's flight went: armed, started, completed (last item reached, landed and disarmed)."""

    armed: bool
    started: bool
    completed: bool
    reached: tuple[int, ...] = ()
    reason: str = ""
    flight_time_s: float | None = None  # start to disarmed, on the vehicle's own clock
    positions: int = 0  # GLOBAL_POSITION_INT samples recorded
    start_resends: int = 0  # MISSION_START re-sent after a loss (within the plan's start tolerance)


@dataclass(frozen=True)
class VehicleResult:
    """One vehicle's verdict. `result` is ACCEPTED or the failure's name (a MAV_MISSION_RESULT name, TIMEOUT,
    READBACK_MISMATCH, OPAQUE_ID_MISMATCH, FEASIBILITY, NO_FENCE_SUPPORT, CHECK_FAILED, NO_HEARTBEAT...);
    `mission_type` and `seq` say which list and item (seq as sent on the wire)."""

    vehicle_id: int
    sysid: int | None
    connection: str
    accepted: bool
    result: str
    firmware: str | None = None
    mission_type: str | None = None
    seq: int | None = None
    item: str = ""
    reason: str = ""
    statustext: tuple[str, ...] = ()
    transfers: tuple[TransferSummary, ...] = ()
    items_sent: int = 0
    elapsed_s: float = 0.0
    flight: FlightOutcome | None = None
    fence: dict[str, Any] | None = None  # the fence as enabled and read back (ArduPilot FENCE_* parameters)
    link: dict[str, Any] | None = None  # the link as measured: round trip and timeout (ms), samples, timeouts

    @property
    def completed(self) -> bool:
        return self.flight is not None and self.flight.completed

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["completed"] = self.completed
        return out


@dataclass(frozen=True)
class FleetResult:
    """Every vehicle's result, whether the fleet was flown and the minimum separation seen (m, None if not
    flown or not measured)."""

    vehicles: tuple[VehicleResult, ...]
    flown: bool = False
    min_separation_m: float | None = None
    elapsed_s: float = 0.0
    note: str = ""
    figures: dict[str, Any] | None = None  # gcs_planner.flight.observed.FleetFigures.to_json() of the flight

    @property
    def all_accepted(self) -> bool:
        return bool(self.vehicles) and all(v.accepted for v in self.vehicles)

    @property
    def all_completed(self) -> bool:
        return self.all_accepted and all(v.completed for v in self.vehicles)

    def to_json(self) -> dict[str, Any]:
        sep = self.min_separation_m
        return {"all_accepted": self.all_accepted, "all_completed": self.all_completed, "flown": self.flown,
                "min_separation_m": None if sep is None or not math.isfinite(sep) else sep,
                "elapsed_s": self.elapsed_s, "note": self.note, "figures": self.figures,
                "vehicles": [v.to_json() for v in self.vehicles]}
