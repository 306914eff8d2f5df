"""Fleet configuration: what the user asks for, validated once, resolved to one frozen setting per vehicle."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import pymap3d

PROFILES = ("ardupilot", "px4")
# Default home of vehicle 0 (ArduPilot SITL's CMAC field); the others stand on a line to the east.
DEFAULT_HOME = (-35.363262, 149.165237, 584.0)
DEFAULT_SPACING_M = 10.0
_OVERRIDE_KEYS = frozenset({"profile", "altitude_ceiling_m", "max_items", "silent", "no_fence_support",
                            "forgets_first_mission", "speed_factor", "late_takeoff_s", "drift_mps"})


class StubConfigError(ValueError):
    """Bad fleet configuration (names the field and the offending value)."""


@dataclass(frozen=True)
class FleetConfig:
    """A simulated fleet. Vehicle i has sysid sysid_base + i and binds host:(base_port + i) (0: a free port)."""

    vehicles: int = 1
    base_port: int = 0
    host: str = "127.0.0.1"
    sysid_base: int = 1
    profile: str = "ardupilot"
    gcs: tuple[str, int] | None = None
    speedup: float = 1.0
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    latency_ms: float = 0.0
    seed: int = 0
    signing_key: bytes | None = None
    homes: tuple[tuple[float, float, float], ...] | None = None
    homes_file: str | None = None
    altitude_ceiling_m: float | None = None
    max_items: int = 500
    no_space_s: float = 3.0  # ardupilot: NO_SPACE answers for this long after boot (simulated seconds)
    overrides: dict[int, dict] = field(default_factory=dict)
    report_path: str | None = None
    # px4: for this long (real seconds) after a mission upload, MISSION_CURRENT names the new mission with
    # mission_state NO_MISSION, as PX4 SITL did until its check passed (~1 s after a fresh boot; longer loaded)
    navigator_delay_s: float = 0.0


@dataclass(frozen=True)
class VehicleSettings:
    """Everything one vehicle needs, resolved from FleetConfig, fleet.json and the per-vehicle overrides."""

    index: int
    sysid: int
    port: int
    profile: str
    home_lat_deg: float
    home_lon_deg: float
    home_alt_amsl_m: float
    altitude_ceiling_m: float | None
    max_items: int
    silent: bool
    no_fence_support: bool
    forgets_first_mission: bool = False  # px4: the first mission it accepts is gone at its read-back (boot race)
    speed_factor: float = 1.0  # it flies this many times the commanded cruise speed (a slow or fast vehicle)
    late_takeoff_s: float = 0.0  # it lifts off this much later than the others (a slow spool-up)
    drift_mps: float = 0.0  # in its mission, once 2 m up, it flies east at this speed whatever the mission says,
    # until told to land or return (a flyaway, as one PX4 SITL instance of five flew on a loaded machine)


def _speed_factor(value: object, vehicle: int) -> float:
    if not (isinstance(value, int | float) and math.isfinite(value) and 0.2 <= value <= 5.0):
        raise StubConfigError(f"vehicle {vehicle}: speed_factor must be 0.2..5, got {value!r}")
    return float(value)


def _late_takeoff(value: object, vehicle: int) -> float:
    if not (isinstance(value, int | float) and math.isfinite(value) and 0.0 <= value <= 60.0):
        raise StubConfigError(f"vehicle {vehicle}: late_takeoff_s must be 0..60, got {value!r}")
    return float(value)


def _drift(value: object, vehicle: int) -> float:
    if not (isinstance(value, int | float) and math.isfinite(value) and 0.0 <= value <= 20.0):
        raise StubConfigError(f"vehicle {vehicle}: drift_mps must be 0..20, got {value!r}")
    return float(value)


def _check_fraction(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and 0.0 <= value <= 1.0):
        raise StubConfigError(f"{name} must be a fraction in [0, 1], got {value!r}")


def _check_profile(value: object, where: str) -> str:
    if value not in PROFILES:
        raise StubConfigError(f"{where}: profile must be one of {', '.join(PROFILES)}, got {value!r}")
    return str(value)


def _check_home(home: object, where: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in home)  # type: ignore[union-attr]
    except (TypeError, ValueError) as exc:
        raise StubConfigError(f"{where}: home must be (lat, lon, alt_amsl_m), got {home!r}") from exc
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0 and math.isfinite(lon) and -180.0 <= lon <= 180.0
            and math.isfinite(alt) and -1000.0 < alt < 10000.0):
        raise StubConfigError(f"{where}: home out of range: {home!r}")
    return lat, lon, alt


def read_fleet_homes(path: str) -> list[tuple[int | None, tuple[float, float, float]]]:
    """fleet.json -> [(sysid or None, (lat, lon, alt_amsl_m))] in file order."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise StubConfigError(f"cannot read homes file {path}: {exc.strerror}") from exc
    except json.JSONDecodeError as exc:
        raise StubConfigError(f"homes file {path} is not JSON: {exc}") from exc
    vehicles = data.get("vehicles") if isinstance(data, dict) else None
    if not isinstance(vehicles, list) or not vehicles:
        raise StubConfigError(f"homes file {path}: needs a non-empty 'vehicles' list")
    out: list[tuple[int | None, tuple[float, float, float]]] = []
    for k, veh in enumerate(vehicles):
        where = f"homes file {path}: vehicles[{k}]"
        if not isinstance(veh, dict) or not isinstance(veh.get("home"), dict):
            raise StubConfigError(f"{where} needs a 'home' object with lat, lon, alt_amsl_m")
        home = veh["home"]
        out_home = _check_home((home.get("lat"), home.get("lon"), home.get("alt_amsl_m")), where)
        sysid = veh.get("sysid")
        if sysid is None and isinstance(veh.get("id"), int):
            sysid = veh["id"] + 1
        if sysid is not None and not (isinstance(sysid, int) and 1 <= sysid <= 255):
            raise StubConfigError(f"{where}: sysid must be 1..255, got {sysid!r}")
        out.append((sysid, out_home))
    return out


def default_homes(count: int, first: tuple[float, float, float] = DEFAULT_HOME) -> list[tuple[float, float, float]]:
    """Vehicles DEFAULT_SPACING_M apart on a line going east from `first` (never on one point)."""
    out = []
    for i in range(count):
        lat, lon, alt = pymap3d.enu2geodetic(DEFAULT_SPACING_M * i, 0.0, 0.0, *first)
        out.append((float(lat), float(lon), float(alt)))
    return out


def resolve(config: FleetConfig) -> list[VehicleSettings]:
    """Validate config and return the settings of each vehicle; raises StubConfigError naming the bad field."""
    if not isinstance(config.vehicles, int) or not 1 <= config.vehicles <= 250:
        raise StubConfigError(f"vehicles must be 1..250, got {config.vehicles!r}")
    if not isinstance(config.base_port, int) or not 0 <= config.base_port <= 65535:
        raise StubConfigError(f"base_port must be 0..65535, got {config.base_port!r}")
    if not isinstance(config.speedup, int | float) or not math.isfinite(config.speedup) or config.speedup <= 0:
        raise StubConfigError(f"speedup must be > 0, got {config.speedup!r}")
    for name in ("loss", "duplicate", "reorder"):
        _check_fraction(name, getattr(config, name))
    if not math.isfinite(config.latency_ms) or not 0 <= config.latency_ms <= 10_000:
        raise StubConfigError(f"latency_ms must be 0..10000, got {config.latency_ms!r}")
    if config.signing_key is not None and len(config.signing_key) != 32:
        raise StubConfigError(f"signing_key must be 32 bytes, got {len(config.signing_key)}")
    if not isinstance(config.max_items, int) or config.max_items < 1:
        raise StubConfigError(f"max_items must be >= 1, got {config.max_items!r}")
    if config.no_space_s < 0:
        raise StubConfigError(f"no_space_s must be >= 0, got {config.no_space_s!r}")
    if not (isinstance(config.navigator_delay_s, int | float) and 0 <= config.navigator_delay_s <= 10):
        raise StubConfigError(f"navigator_delay_s must be 0..10 s, got {config.navigator_delay_s!r}")
    if config.gcs is not None and (len(config.gcs) != 2 or not 0 < int(config.gcs[1]) <= 65535):
        raise StubConfigError(f"gcs must be (host, port), got {config.gcs!r}")
    _check_profile(config.profile, "fleet")

    count = config.vehicles
    file_entries: list[tuple[int | None, tuple[float, float, float]]] = []
    if config.homes_file is not None:
        file_entries = read_fleet_homes(config.homes_file)
        if count == 1:
            count = len(file_entries)
        elif count > len(file_entries):
            raise StubConfigError(f"homes file {config.homes_file} has {len(file_entries)} vehicles, "
                                  f"{count} requested")
    if config.homes is not None:
        if len(config.homes) < count:
            raise StubConfigError(f"homes has {len(config.homes)} entries for {count} vehicles")
        homes = [_check_home(h, f"homes[{i}]") for i, h in enumerate(config.homes[:count])]
    elif file_entries:
        homes = [home for _, home in file_entries[:count]]
    else:
        homes = default_homes(count)
    if config.base_port and config.base_port + count - 1 > 65535:
        raise StubConfigError(f"base_port {config.base_port} + {count} vehicles exceeds port 65535")

    for key, ov in config.overrides.items():
        if not isinstance(key, int) or not 0 <= key < count:
            raise StubConfigError(f"overrides key must be a vehicle index 0..{count - 1}, got {key!r}")
        unknown = set(ov) - _OVERRIDE_KEYS
        if unknown:
            raise StubConfigError(f"overrides[{key}]: unknown keys {sorted(unknown)}")

    out = []
    used_sysids: set[int] = set()
    for i in range(count):
        ov = config.overrides.get(i, {})
        sysid = config.sysid_base + i
        if file_entries and i < len(file_entries) and file_entries[i][0] is not None and config.homes is None:
            sysid = int(file_entries[i][0])  # type: ignore[arg-type]
        if not 1 <= sysid <= 254 or sysid in used_sysids:
            raise StubConfigError(f"vehicle {i}: sysid {sysid} is out of 1..254 or used twice")
        used_sysids.add(sysid)
        ceiling = ov.get("altitude_ceiling_m", config.altitude_ceiling_m)
        if ceiling is not None and (not math.isfinite(float(ceiling)) or float(ceiling) <= 0):
            raise StubConfigError(f"vehicle {i}: altitude_ceiling_m must be > 0, got {ceiling!r}")
        max_items = int(ov.get("max_items", config.max_items))
        if max_items < 1:
            raise StubConfigError(f"vehicle {i}: max_items must be >= 1, got {max_items}")
        lat, lon, alt = homes[i]
        out.append(VehicleSettings(
            index=i, sysid=sysid, port=config.base_port + i if config.base_port else 0,
            profile=_check_profile(ov.get("profile", config.profile), f"vehicle {i}"),
            home_lat_deg=lat, home_lon_deg=lon, home_alt_amsl_m=alt,
            altitude_ceiling_m=None if ceiling is None else float(ceiling), max_items=max_items,
            silent=bool(ov.get("silent", False)), no_fence_support=bool(ov.get("no_fence_support", False)),
            forgets_first_mission=bool(ov.get("forgets_first_mission", False)),
            speed_factor=_speed_factor(ov.get("speed_factor", 1.0), i),
            late_takeoff_s=_late_takeoff(ov.get("late_takeoff_s", 0.0), i),
            drift_mps=_drift(ov.get("drift_mps", 0.0), i)))
    return out
