"""PX4-like mission motion for the px4 profile: the copter navigator of `copter.CopterFlight`, with PX4's
parameters and the constants measured on PX4 SITL (`../shared/px4/`, PX4 main of 2026-05, SIH quadcopter).

Measured there (paper-5's PX4 missions at speed factor 1, every waypoint pass and the take-off from the vehicles'
own GLOBAL_POSITION_INT): nothing moves for ~4.3 s after the start (spool-up, MPC_TKO_RAMP_T); the climb runs at
MPC_TKO_SPEED (1.5 m/s) up to ~11.6 m, then at ~2.6 m/s (MPC_Z_V_AUTO_UP 3); the legs, flown at MPC_XY_CRUISE
with MPC_ACC_HOR and MPC_JERK_AUTO, take ~1.14 times a jerk-limited profile's time and PX4 slows for its corners
more than ArduCopter does (fitted as a lower corner acceleration); a waypoint without a hold within NAV_ACC_RAD of
the one flown to before it is reached at once (PX4 switches waypoints on entering that radius), a held one that
close is held from the moment it becomes the current one (PX4's hold timer runs from the acceptance radius: the
vehicle leaves when the hold is over, on its way there or stopped), and its final
NAV_LAND is reported reached when it has landed. These are PX4's behaviours as flown, fitted with
the same rest-to-rest-legs-and-blends navigator, not PX4's own trajectory code.
"""

from __future__ import annotations

from collections.abc import Mapping

from sitl_stub.copter import ClimbTable, CopterFlight

# PX4 parameter defaults this motion reads (PX4 units: m, m/s, m/s^2, m/s^3)
PX4_MOTION_PARAMS: dict[str, float] = {
    "MPC_XY_CRUISE": 5.0, "MPC_ACC_HOR": 3.0, "MPC_JERK_AUTO": 4.0, "NAV_ACC_RAD": 2.0, "MPC_Z_V_AUTO_UP": 3.0,
    "MPC_Z_V_AUTO_DN": 1.5, "MPC_TKO_SPEED": 1.5, "MPC_LAND_SPEED": 0.7,
}
# fitted on PX4 SITL (see the module docstring): what its flight adds to the navigator's parameters
ACCEL_HOR_MPS2 = 2.54  # MPC_ACC_HOR 3, as flown
JERK_MPS3 = 9.95  # MPC_JERK_AUTO 4, as flown
CORNER_ACCEL_MPS2 = 1.66  # corners flown slower than ArduCopter's 2 x WPNAV_ACCEL
ACCEL_Z_MPS2 = 1.45  # on legs that climb or descend
CLIMB_MPS = 2.69  # MPC_Z_V_AUTO_UP 3, as flown on legs
SLOW_CLIMB_M = 11.6  # the take-off: MPC_TKO_SPEED up to here ...
TAKEOFF_FAST_MPS = 2.59  # ... then this (of MPC_Z_V_AUTO_UP 3) ...
TAKEOFF_ACCEL_MPS2 = 1.95  # ... with this acceleration
LAND_SLOW_BELOW_M = 8.8  # the landing slows to MPC_LAND_SPEED below about MPC_LAND_ALT1


class Px4Flight(CopterFlight):
    """Flight of a PX4-like multicopter; `params` are PX4 parameter values (see PX4_MOTION_PARAMS)."""

    takeoff_delay_s = 4.32
    takeoff_settle_s = 0.98
    blend_delay_s = 0.01
    stop_extra_s = 0.0
    land_extra_s = 0.95
    disarm_delay_s = 2.0  # COM_DISARM_LAND
    time_scale = 1.133
    vertical_time_scale = 1.082
    cruise_scale = 0.83  # PX4 SITL flew a commanded 5 m/s at ~4.1 m/s

    def __init__(self, home_enu_m: tuple[float, float, float], params: Mapping[str, float] | None = None) -> None:
        px4 = dict(PX4_MOTION_PARAMS)
        px4.update({k: float(v) for k, v in (params or {}).items() if k in PX4_MOTION_PARAMS})
        self.px4 = px4
        self.accept_radius_m = px4["NAV_ACC_RAD"]
        self.climb_mps = CLIMB_MPS * px4["MPC_Z_V_AUTO_UP"] / 3.0
        # the base reads ArduPilot names in ArduPilot units (cm, cm/s, cm/s^2)
        super().__init__(home_enu_m, {
            "WPNAV_SPEED": 100.0 * px4["MPC_XY_CRUISE"], "WPNAV_SPEED_UP": 100.0 * self.climb_mps,
            "WPNAV_SPEED_DN": 100.0 * px4["MPC_Z_V_AUTO_DN"], "WPNAV_ACCEL": 100.0 * ACCEL_HOR_MPS2,
            "WPNAV_ACCEL_Z": 100.0 * ACCEL_Z_MPS2, "WPNAV_ACCEL_C": 100.0 * CORNER_ACCEL_MPS2,
            "WPNAV_JERK": JERK_MPS3, "WPNAV_RADIUS": 100.0 * px4["NAV_ACC_RAD"], "ATC_INPUT_TC": 0.15,
            "PSC_JERK_Z": 4.0, "LAND_SPEED": 100.0 * px4["MPC_LAND_SPEED"],
            "LAND_SPEED_HIGH": 100.0 * px4["MPC_Z_V_AUTO_DN"], "LAND_ALT_LOW": 100.0 * LAND_SLOW_BELOW_M,
        })

    def step(self, dt: float) -> list[tuple[str, int]]:
        """As the copter's, but PX4 reports its final NAV_LAND reached when it has landed (ArduPilot does not)."""
        events = super().step(dt)
        landed = next((k for k, (kind, _) in enumerate(events) if kind == "landed"), None)
        if landed is not None:
            land = next((st for st in reversed(self.steps) if st.kind == "land"), None)
            if land is not None and land.seq not in self.reached:
                self.reached.append(land.seq)
                events.insert(landed, ("reached", land.seq))
        return events

    def _climb_table(self, height_m: float) -> ClimbTable:
        fast = TAKEOFF_FAST_MPS * self.px4["MPC_Z_V_AUTO_UP"] / 3.0
        return ClimbTable(height_m, self.px4["MPC_TKO_SPEED"], SLOW_CLIMB_M, fast, TAKEOFF_ACCEL_MPS2)
