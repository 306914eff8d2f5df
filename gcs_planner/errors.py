"""The one exception tree of gcs-planner.

    PlannerError
    ├── ScenarioError      a scenario file or its values are malformed or inconsistent
    ├── FileFormatError    a trajectories.json, fleet.json, .plan or .waypoints file is malformed
    ├── PlanningError      no safe plan was found (carries the reason / certificate)
    ├── SolverError        a QP/conic solve failed (carries the solver status)
    ├── EncodingError      a trajectory cannot become a mission
    ├── CheckError         a mission failed its pre-upload checks (carries one message per item)
    ├── LinkError          a MAVLink connection could not be opened or used
    ├── ProtocolError      a mission transfer failed (timeout, error ACK, read-back mismatch)
    └── OutputError        an output file or directory could not be written (bad --out, disk full)

Every message says what failed, the offending value, and what to do next.
"""

from __future__ import annotations


class PlannerError(Exception):
    """Root of every error gcs-planner raises on purpose."""


class ScenarioError(PlannerError):
    """A scenario file is malformed or inconsistent; the message names the key."""


class FileFormatError(PlannerError):
    """A plan, fleet, .plan or .waypoints file is malformed; the message names the field or line."""


class PlanningError(PlannerError):
    """No safe plan was found; `reason` says why (a certificate where one exists)."""

    def __init__(self, message: str, reason: str = "") -> None:
        super().__init__(message)
        self.reason = reason or message


class SolverError(PlannerError):
    """A solver did not return a usable solution; `status` is the solver's own status."""

    def __init__(self, message: str, status: str = "") -> None:
        super().__init__(message)
        self.status = status


class EncodingError(PlannerError):
    """A trajectory could not be turned into mission items."""


class CheckError(PlannerError):
    """Pre-upload checks failed; `problems` holds one message per offending item."""

    def __init__(self, message: str, problems: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.problems = problems


class LinkError(PlannerError):
    """A MAVLink link could not be opened or used."""


class ProtocolError(PlannerError):
    """A mission transfer failed: timeout, error ACK, or read-back mismatch."""


class OutputError(PlannerError):
    """An output file or directory could not be written; the message names the path and the OS reason."""
