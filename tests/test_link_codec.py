"""Protocol values <-> MAVLink 2 packets: every message kind round-trips; legacy MISSION_ITEM and the opaque_id
extension (absent from pymavlink 2.4.50's dialect) are decoded."""

from __future__ import annotations

import math
import os
import struct

os.environ["MAVLINK20"] = "1"

import pytest  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav2  # noqa: E402

from gcs_planner.link.codec import decode, encode, opaque_id, raw_payload  # noqa: E402
from gcs_planner.mission.items import Command, Frame, MissionItem, MissionType  # noqa: E402
from gcs_planner.protocol import (  # noqa: E402
    MissionAck,
    MissionClearAll,
    MissionCount,
    MissionItemMessage,
    MissionRequest,
    MissionRequestList,
)

_GCS = mav2.MAVLink(None, srcSystem=245, srcComponent=190)
_VEH = mav2.MAVLink(None, srcSystem=3, srcComponent=1)


def _wire(msg: object, sender: mav2.MAVLink = _GCS) -> object:
    """Pack and parse back, as a receiver would see it."""
    buf = msg.pack(sender)  # type: ignore[attr-defined]
    rx = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    out = rx.parse_buffer(buf)
    assert out and len(out) == 1
    return out[0]


ITEM = MissionItem(seq=4, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=Command.NAV_WAYPOINT, param1=2.5,
                   param4=math.nan, x=525200123, y=134050456, z=31.25, mission_type=MissionType.MISSION)


@pytest.mark.parametrize("value", [
    MissionCount(12, MissionType.FENCE), MissionRequest(3, MissionType.RALLY), MissionAck(0, MissionType.MISSION),
    MissionItemMessage(ITEM), MissionRequestList(MissionType.FENCE), MissionClearAll(MissionType.ALL),
])
def test_encode_addresses_the_vehicle_and_round_trips(value: object) -> None:
    msg = _wire(encode(value, 3, 1))  # type: ignore[arg-type]
    assert msg.target_system == 3 and msg.target_component == 1  # type: ignore[attr-defined]
    back = decode(msg)
    if isinstance(value, MissionRequestList | MissionClearAll):
        assert back is None  # the vehicle side's messages; the ground never decodes them
        assert msg.mission_type == value.mission_type  # type: ignore[attr-defined]
    elif isinstance(value, MissionItemMessage):
        assert isinstance(back, MissionItemMessage)
        got = back.item
        assert (got.seq, got.frame, got.command, got.x, got.y, got.z, got.param1) == (4, 6, 16, 525200123,
                                                                                   134050456, 31.25, 2.5)
        assert math.isnan(got.param4)
    else:
        assert back == value


def test_legacy_request_and_float_mission_item_are_decoded() -> None:
    req = _wire(mav2.MAVLink_mission_request_message(245, 190, 7, 0), _VEH)
    assert decode(req) == MissionRequest(7, 0, legacy=True)
    it = _wire(mav2.MAVLink_mission_item_message(245, 190, 2, 3, 16, 0, 1, 0, 0, 0, 0, 52.5200123, 13.4050456,
                                                 30.0, 0), _VEH)
    v = decode(it)
    assert isinstance(v, MissionItemMessage)
    # float32 degrees: ~1e-6 deg resolution at these magnitudes (why MISSION_ITEM is deprecated)
    assert abs(v.item.x - 525200123) <= 10 and abs(v.item.y - 134050456) <= 10


def _with_extension(msg: object, extra: bytes) -> object:
    """A packet whose payload carries `extra` bytes after the fields pymavlink 2.4.50 knows (as a newer sender
    would send them), with a valid CRC."""
    from pymavlink.generator.mavcrc import x25crc

    buf = bytearray(msg.pack(_VEH))  # type: ignore[attr-defined]
    payload = bytes(buf[10:-2]) + extra
    header = bytearray(buf[:10])
    header[1] = len(payload)
    crc = x25crc(bytes(header[1:]) + payload)
    crc.accumulate(struct.pack("B", msg.crc_extra))  # type: ignore[attr-defined]
    rx = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    out = rx.parse_buffer(bytes(header) + payload + struct.pack("<H", crc.crc))
    assert out and len(out) == 1
    return out[0]


def test_opaque_id_read_from_the_extension_bytes() -> None:
    ack = mav2.MAVLink_mission_ack_message(245, 190, 0, 0)
    ack.pack(_VEH)
    base_len = len(raw_payload(_wire(ack, _VEH)))
    got = _with_extension(ack, b"\x00" * max(0, 4 - base_len) + struct.pack("<I", 0xDEADBEEF))
    assert opaque_id(got) == 0xDEADBEEF
    assert decode(got) == MissionAck(0, 0, 0xDEADBEEF)
    assert opaque_id(_wire(mav2.MAVLink_mission_ack_message(245, 190, 0, 0), _VEH)) == 0  # absent -> 0
