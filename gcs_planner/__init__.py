"""gcs-planner: plan safe multi-drone thermal-screening trajectories, turn them into MAVLink missions, upload.

Layers import one way: world -> planning -> mission (encoding, files) -> protocol (no I/O) -> link (sockets)
-> service -> cli.
"""

from gcs_planner.errors import PlannerError

__all__ = ["PlannerError"]
__version__ = "0.1.0"
