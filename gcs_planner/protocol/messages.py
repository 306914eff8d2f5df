"""The mission-protocol messages the ground side exchanges, as frozen values (no pymavlink here).

The link layer turns these into MAVLink packets addressed to one vehicle and back; the state machines in
`transfer` only ever see these.
"""

from __future__ import annotations

from dataclasses import dataclass

from gcs_planner.mission.items import MissionItem


@dataclass(frozen=True)
class MissionCount:
    """MISSION_COUNT (44): `count` items of `mission_type` follow; `opaque_id` set by PX4-like vehicles."""

    count: int
    mission_type: int
    opaque_id: int = 0


@dataclass(frozen=True)
class MissionRequest:
    """MISSION_REQUEST_INT (51), or the legacy MISSION_REQUEST (40) when `legacy` is true."""

    seq: int
    mission_type: int
    legacy: bool = False


@dataclass(frozen=True)
class MissionItemMessage:
    """MISSION_ITEM_INT (73) (the legacy float MISSION_ITEM (39) is decoded into the same shape)."""

    item: MissionItem

    @property
    def seq(self) -> int:
        return self.item.seq

    @property
    def mission_type(self) -> int:
        return self.item.mission_type


@dataclass(frozen=True)
class MissionAck:
    """MISSION_ACK (47): `result` is a MAV_MISSION_RESULT value."""

    result: int
    mission_type: int
    opaque_id: int = 0


@dataclass(frozen=True)
class MissionRequestList:
    """MISSION_REQUEST_LIST (43): start a download."""

    mission_type: int


@dataclass(frozen=True)
class MissionClearAll:
    """MISSION_CLEAR_ALL (45)."""

    mission_type: int


ProtocolMessage = MissionCount | MissionRequest | MissionItemMessage | MissionAck | MissionRequestList | MissionClearAll
