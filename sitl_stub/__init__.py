"""sitl_stub: a pure-Python simulated drone fleet speaking MAVLink over UDP (ArduPilot- and PX4-like profiles).

    from sitl_stub import FleetConfig, StubFleet
    with StubFleet(FleetConfig(vehicles=3, profile="px4", speedup=100)) as fleet:
        fleet.addresses  # [(host, port), ...]

It shares no code with gcs_planner: it is the other side of the wire.
"""

from sitl_stub.config import FleetConfig, StubConfigError
from sitl_stub.fleet import StubFleet

__all__ = ["FleetConfig", "StubConfigError", "StubFleet"]
