"""MAVLink links (pymavlink UDP sockets) and the thin driver loop around the sans-I/O protocol core."""

from gcs_planner.link.connection import (
    DEFAULT_GCS_COMPID,
    DEFAULT_GCS_SYSID,
    MavLink,
    VehicleChannel,
    parse_connection,
    read_signing_key,
)
from gcs_planner.link.driver import VehicleSession

__all__ = ["DEFAULT_GCS_COMPID", "DEFAULT_GCS_SYSID", "MavLink", "VehicleChannel", "VehicleSession",
           "parse_connection", "read_signing_key"]
