"""MAVLink 2 signature checks on received frames (our own, so the report can tell unsigned, bad and replayed).

Signed frame: header(10) payload crc(2) link_id(1) timestamp(6, 10 us units) signature(6), where signature is the
first 6 bytes of sha256(key + frame without the signature).
"""

from __future__ import annotations

import hashlib
import time

_IFLAG_SIGNED = 0x01
_MAGIC_V2 = 0xFD
_EPOCH_S = 1420070400  # signing timestamps count 10 us units from 2015-01-01
NEW_STREAM_MAX_AGE = 60 * 100_000  # a new stream may start at most one minute in the past (the spec's rule)


def now_timestamp() -> int:
    """The current time as a MAVLink signing timestamp."""
    return int((time.time() - _EPOCH_S) * 100_000)


class SignatureChecker:
    """Accepts only frames signed with `key` whose timestamp increases per (link_id, sysid, compid) stream and
    whose first timestamp is at most a minute old."""

    def __init__(self, key: bytes) -> None:
        self._key = key
        self._streams: dict[tuple[int, int, int], int] = {}

    def check(self, frame: bytes | bytearray) -> str | None:
        """None if the frame is acceptable, else 'unsigned', 'bad_signature' or 'replayed'."""
        if len(frame) < 10 + 2 + 13 or frame[0] != _MAGIC_V2 or not frame[2] & _IFLAG_SIGNED:
            return "unsigned"
        if hashlib.sha256(self._key + bytes(frame[:-6])).digest()[:6] != bytes(frame[-6:]):
            return "bad_signature"
        link_id = frame[-13]
        timestamp = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[5], frame[6])
        last = self._streams.get(stream)
        if last is not None and timestamp <= last:
            return "replayed"
        if last is None and timestamp + NEW_STREAM_MAX_AGE < now_timestamp():
            return "replayed"  # an old recording played to us as a "new" stream
        self._streams[stream] = timestamp
        return None
