"""Ground-side MAVLink mission protocol, without I/O: transfer state machines and read-back comparison."""

from gcs_planner.protocol.messages import (
    MissionAck,
    MissionClearAll,
    MissionCount,
    MissionItemMessage,
    MissionRequest,
    MissionRequestList,
    ProtocolMessage,
)
from gcs_planner.protocol.readback import Mismatch, compare_readback, strip_vehicle_home
from gcs_planner.protocol.transfer import (
    CANCELLED,
    TIMEOUT,
    Clear,
    Download,
    Transfer,
    TransferConfig,
    TransferResult,
    Upload,
    result_name,
)

__all__ = [
    "CANCELLED", "TIMEOUT", "Clear", "Download", "Mismatch", "MissionAck", "MissionClearAll", "MissionCount",
    "MissionItemMessage", "MissionRequest", "MissionRequestList", "ProtocolMessage", "Transfer", "TransferConfig",
    "TransferResult", "Upload", "compare_readback", "result_name", "strip_vehicle_home",
]
