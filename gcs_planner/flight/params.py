"""How a vehicle moves when it flies a mission: its navigation parameters and our calibration of them.

The values are ArduCopter 4.7's defaults (`copter.parm` plus the firmware defaults, read from the SITL build in
`../shared/ardupilot/` with PARAM_REQUEST_LIST), in SI units; `from_vehicle_params` reads the same names from a
vehicle's parameter list so a plan can be fitted to a vehicle whose tuning differs. The calibration constants
(`*_s`, `time_scale`) are what the physics of a real vehicle adds to its navigator's target motion; they were
fitted on ArduCopter SITL flights (checked against tests/data/arducopter-mission-reached.json) and, for `PX4`, on
PX4 SITL flights (tests/data/px4-sitl-flown.json; docs/flight.md says how).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace

from gcs_planner.errors import EncodingError


@dataclass(frozen=True)
class MotionParams:
    """One vehicle's mission motion. Speeds m/s, accelerations m/s^2, jerk m/s^3, times s, distances m."""

    speed_up_mps: float = 2.5  # WPNAV_SPEED_UP
    speed_down_mps: float = 1.5  # WPNAV_SPEED_DN
    accel_mps2: float = 2.5  # WPNAV_ACCEL
    accel_z_mps2: float = 1.0  # WPNAV_ACCEL_Z
    jerk_mps3: float = 1.0  # WPNAV_JERK
    jerk_z_mps3: float = 5.0  # PSC_JERK_Z: the take-off climb's jerk
    rise_s: float = 0.15  # ATC_INPUT_TC: the raised-cosine jerk rise time
    radius_m: float = 2.0  # WPNAV_RADIUS: how far from a waypoint the middle of a blended turn may be
    corner_accel_mps2: float = 5.0  # WPNAV_ACCEL_C (0 means 2 x WPNAV_ACCEL)
    land_speed_mps: float = 0.5  # LAND_SPEED
    land_speed_high_mps: float = 0.0  # LAND_SPEED_HIGH (0: WPNAV_SPEED_DN)
    land_alt_low_m: float = 10.0  # LAND_ALT_LOW
    max_speed_mps: float = 20.0  # the navigator's own cap on a commanded speed
    takeoff_speed_mps: float = 0.0  # the take-off climb's speed (0: speed_up_mps, as ArduCopter; PX4 MPC_TKO_SPEED)
    takeoff_slow_alt_m: float = 0.0  # ... up to this height, then speed_up_mps (0: all the way; PX4 climbs faster
    # once clear of the ground)
    accept_radius_m: float = 0.0  # a waypoint without a hold this close to the one flown to before it is reached at
    # once (PX4 switches waypoints on entering NAV_ACC_RAD); 0: every leg is flown (ArduCopter)
    takeoff_fast_mps: float = 0.0  # that two-speed take-off's speed above it (0: speed_up_mps)
    takeoff_accel_mps2: float = 0.0  # and its acceleration (0: accel_z_mps2)
    # calibration: what the vehicle adds to its navigator's target motion (fitted, see the module docstring)
    time_scale: float = 1.0  # horizontal legs take this many times their profile's time
    vertical_time_scale: float = 0.0  # a vertical leg's time_scale (0: time_scale; a slanted leg blends the two by
    # its horizontal share: PX4's climbs and descents keep their profile, its horizontal legs do not)
    cruise_scale: float = 1.0  # a leg's cruise is this many times the commanded speed (PX4 SITL: 5 m/s flies ~4.1)
    takeoff_delay_s: float = 1.7  # MISSION_START (armed >= 3 s) to lift-off: spool-up
    takeoff_settle_s: float = 0.65  # added to the climb profile before the take-off counts as done
    blend_delay_s: float = 0.15  # each blended corner starts its next leg this much later (the vehicle lags)
    stop_extra_s: float = 0.6  # a stop at a waypoint (a hold, the sync) counts as reached this much later
    land_extra_s: float = 1.8  # a descent takes its two constant-rate phases plus this
    disarm_delay_s: float = 2.1  # touch-down to disarmed

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            zero_ok = f.name in ("land_speed_high_mps", "takeoff_speed_mps", "takeoff_slow_alt_m", "takeoff_accel_mps2",
                                 "takeoff_fast_mps", "accept_radius_m", "vertical_time_scale",
                                 "takeoff_settle_s",
                                 "takeoff_delay_s",
                                 "land_extra_s", "disarm_delay_s", "blend_delay_s", "stop_extra_s")
            if not (isinstance(value, int | float) and math.isfinite(value) and (value >= 0 if zero_ok else value > 0)):
                raise EncodingError(f"motion parameter {f.name} must be a finite number "
                                    f"{'>= 0' if zero_ok else '> 0'}, got {value!r}")

    @property
    def climb_mps(self) -> float:
        """The take-off climb's speed."""
        return self.takeoff_speed_mps if self.takeoff_speed_mps > 0 else self.speed_up_mps

    @property
    def descent_mps(self) -> float:
        """Landing descent rate above land_alt_low_m."""
        return self.land_speed_high_mps if self.land_speed_high_mps > 0 else self.speed_down_mps

    def to_json(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


ARDUCOPTER = MotionParams()

# PX4 main (2026-05) multicopter, read from the SITL build in ../shared/px4/ with PARAM_REQUEST_READ: MPC_XY_CRUISE 5,
# MPC_XY_VEL_MAX 12, MPC_ACC_HOR 3, MPC_JERK_AUTO 4, NAV_ACC_RAD 2, MPC_Z_V_AUTO_UP 3, MPC_Z_V_AUTO_DN 1.5,
# MPC_TKO_SPEED 1.5, MPC_LAND_SPEED 0.7, MPC_LAND_ALT1 10, COM_DISARM_LAND 2. PX4's navigator is not ArduCopter's
# (it slows to a corner speed from the turn's angle and NAV_ACC_RAD, and switches waypoints on entering NAV_ACC_RAD),
# so the wpnav model's constants are fitted on PX4 SITL flights of paper-5's PX4 missions, per waypoint pass
# (`docs/real-autopilot.md`): lift-off ~4.3 s after the start, MPC_TKO_SPEED to ~11.6 m, then ~2.6 m/s (of
# MPC_Z_V_AUTO_UP 3); legs ~1.14 x a jerk-limited profile's time; corners slower than ArduCopter's; a waypoint
# within NAV_ACC_RAD of the one before it reached at once.
PX4 = MotionParams(speed_up_mps=2.69, speed_down_mps=1.5, accel_mps2=2.54, accel_z_mps2=1.45, jerk_mps3=9.95,
                   jerk_z_mps3=4.0, rise_s=0.15, radius_m=2.0, corner_accel_mps2=1.66, land_speed_mps=0.7,
                   land_speed_high_mps=1.5, land_alt_low_m=8.8, max_speed_mps=12.0, takeoff_speed_mps=1.5,
                   takeoff_slow_alt_m=11.6, takeoff_fast_mps=2.59, takeoff_accel_mps2=1.95, time_scale=1.133,
                   vertical_time_scale=1.082, cruise_scale=0.83,
                   takeoff_delay_s=4.32, takeoff_settle_s=0.98, blend_delay_s=0.01, stop_extra_s=0.0,
                   land_extra_s=0.95, disarm_delay_s=2.0, accept_radius_m=2.0)

MOTION = {"ardupilot": ARDUCOPTER, "px4": PX4}  # each firmware profile's motion, for the fit

# ArduPilot parameter name -> (field, scale to SI). WPNAV_* are in cm, cm/s, cm/s/s; LAND_ALT_LOW in cm.
ARDUPILOT_PARAM_FIELDS: dict[str, tuple[str, float]] = {
    "WPNAV_SPEED_UP": ("speed_up_mps", 0.01), "WPNAV_SPEED_DN": ("speed_down_mps", 0.01),
    "WPNAV_ACCEL": ("accel_mps2", 0.01), "WPNAV_ACCEL_Z": ("accel_z_mps2", 0.01), "WPNAV_JERK": ("jerk_mps3", 1.0),
    "PSC_JERK_Z": ("jerk_z_mps3", 1.0),
    "ATC_INPUT_TC": ("rise_s", 1.0), "WPNAV_RADIUS": ("radius_m", 0.01), "LAND_SPEED": ("land_speed_mps", 0.01),
    "LAND_SPEED_HIGH": ("land_speed_high_mps", 0.01), "LAND_ALT_LOW": ("land_alt_low_m", 0.01),
}


def from_vehicle_params(values: Mapping[str, float], base: MotionParams = ARDUCOPTER) -> MotionParams:
    """MotionParams with the ArduPilot parameters found in `values` (others from `base`). WPNAV_ACCEL_C = 0
    means twice WPNAV_ACCEL, as in the navigator. Raises EncodingError for a value that is not usable."""
    changes: dict[str, float] = {}
    for name, (field_name, scale) in ARDUPILOT_PARAM_FIELDS.items():
        if name in values:
            changes[field_name] = float(values[name]) * scale
    if "WPNAV_ACCEL_C" in values:
        c = float(values["WPNAV_ACCEL_C"]) * 0.01
        changes["corner_accel_mps2"] = c if c > 0 else 2.0 * changes.get("accel_mps2", base.accel_mps2)
    elif "accel_mps2" in changes:
        changes["corner_accel_mps2"] = 2.0 * changes["accel_mps2"]
    return replace(base, **changes)


def motion_differences(a: MotionParams, b: MotionParams, rel_tol: float = 1e-3) -> list[str]:
    """Names (field: a vs b) of the navigation parameters that differ; calibration constants are not compared."""
    skip = {"time_scale", "vertical_time_scale", "cruise_scale", "takeoff_delay_s", "takeoff_settle_s",
            "land_extra_s", "disarm_delay_s", "blend_delay_s", "stop_extra_s"}
    out = []
    for f in fields(MotionParams):
        if f.name in skip:
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if abs(x - y) > rel_tol * max(1.0, abs(x), abs(y)):
            out.append(f"{f.name}: {x:g} vs {y:g}")
    return out
