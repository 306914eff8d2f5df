"""The parameters a simulated vehicle exposes over the MAVLink parameter protocol (pure).

ArduPilot names and defaults are ArduCopter 4.7's (read from the SITL build in `../shared/ardupilot/`): the fence
parameters (FENCE_ENABLE stays 0 after a fence upload until someone sets it, as measured), the navigation
parameters the copter motion reads (`copter.DEFAULT_PARAMS`) and MAV_SYSID. PX4 exposes its geofence ceiling and
action and the navigation parameters its motion reads (`px4_motion.PX4_MOTION_PARAMS`). Values are floats
(PARAM_VALUE carries float32, MAV_PARAM_TYPE_REAL32).
"""

from __future__ import annotations

import math

from sitl_stub.copter import DEFAULT_PARAMS as COPTER_PARAMS
from sitl_stub.px4_motion import PX4_MOTION_PARAMS

MAV_PARAM_TYPE_REAL32 = 9
FENCE_TYPE_ALT_MAX = 1
FENCE_TYPE_POLYGON = 4

ARDUPILOT_DEFAULTS: dict[str, float] = {
    "FENCE_ENABLE": 0.0, "FENCE_TYPE": 7.0, "FENCE_ACTION": 1.0, "FENCE_ALT_MAX": 100.0, "FENCE_MARGIN": 2.0,
    "FENCE_RADIUS": 150.0, **COPTER_PARAMS,
}
PX4_DEFAULTS: dict[str, float] = {"GF_ACTION": 2.0, "GF_MAX_VER_DIST": 0.0, **PX4_MOTION_PARAMS}
# parameters whose value must stay within these bounds (a PARAM_SET outside them is ignored and counted)
_BOUNDS: dict[str, tuple[float, float]] = {
    "FENCE_ENABLE": (0, 1), "FENCE_TYPE": (0, 15), "FENCE_ACTION": (0, 7), "FENCE_ALT_MAX": (0, 1e5),
    "FENCE_MARGIN": (0, 1e4), "FENCE_RADIUS": (0, 1e6), "GF_MAX_VER_DIST": (0, 1e5), "GF_ACTION": (0, 5),
    "WPNAV_SPEED": (10, 2000), "WPNAV_SPEED_UP": (10, 1000), "WPNAV_SPEED_DN": (10, 500), "WPNAV_ACCEL": (50, 500),
    "WPNAV_ACCEL_Z": (50, 500), "WPNAV_ACCEL_C": (0, 500), "WPNAV_JERK": (1, 20), "WPNAV_RADIUS": (5, 1000),
    "ATC_INPUT_TC": (0.05, 1.0), "PSC_JERK_Z": (5, 50), "LAND_SPEED": (30, 200), "LAND_SPEED_HIGH": (0, 500),
    "LAND_ALT_LOW": (100, 10000), "MPC_XY_CRUISE": (0, 20), "MPC_ACC_HOR": (0.5, 15), "MPC_JERK_AUTO": (1, 80),
    "NAV_ACC_RAD": (0.05, 200), "MPC_Z_V_AUTO_UP": (0.5, 8), "MPC_Z_V_AUTO_DN": (0.5, 4), "MPC_TKO_SPEED": (1, 5),
    "MPC_LAND_SPEED": (0.6, 2),
}


class ParamTable:
    """One vehicle's parameters: ordered names, values, bounded updates."""

    def __init__(self, profile: str, sysid: int, ceiling_m: float | None) -> None:
        defaults = dict(ARDUPILOT_DEFAULTS if profile == "ardupilot" else PX4_DEFAULTS)
        if profile == "ardupilot":
            defaults["MAV_SYSID"] = float(sysid)
            if ceiling_m is not None:
                defaults["FENCE_ALT_MAX"] = float(ceiling_m)
        else:
            defaults["MAV_SYS_ID"] = float(sysid)
            defaults["GF_MAX_VER_DIST"] = float(ceiling_m or 0.0)
        self.values = defaults
        self.names = list(defaults)

    def get(self, name: str) -> float | None:
        return self.values.get(name)

    def set(self, name: str, value: float) -> bool:
        """Set a known, writable parameter within its bounds; False (nothing changed) otherwise."""
        if name not in self.values or name in ("MAV_SYSID", "MAV_SYS_ID") or not math.isfinite(value):
            return False
        lo, hi = _BOUNDS.get(name, (-1e9, 1e9))
        if not lo <= value <= hi:
            return False
        self.values[name] = float(value)
        return True

    def index(self, name: str) -> int:
        return self.names.index(name)
