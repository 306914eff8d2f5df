"""Test helper: a UDP relay between a ground station and one stub vehicle that can record, count and cut.

The ground station talks to `proxy.address` instead of the vehicle. Every datagram from the ground station is
recorded (for replay attacks) and counted by MAVLink 2 message id; `cut()` makes the vehicle unreachable both
ways (the link is gone, the GCS process may go on), `cut_after_items(n)` cuts once n MISSION_ITEM_INT frames went
through. Bounded: the relay thread polls every 20 ms and `close()` joins it.
"""

from __future__ import annotations

import selectors
import socket
import threading
from collections import Counter

MSG_MISSION_ITEM_INT = 73


def msgid_of(datagram: bytes) -> int | None:
    """The message id of a single-frame MAVLink 2 (or 1) datagram, None for anything else."""
    if len(datagram) >= 10 and datagram[0] == 0xFD:
        return int.from_bytes(datagram[7:10], "little")
    if len(datagram) >= 6 and datagram[0] == 0xFE:
        return datagram[5]
    return None


class UdpProxy:
    """Relay 127.0.0.1:<free port> <-> `upstream`; see the module docstring."""

    def __init__(self, upstream: tuple[str, int]) -> None:
        self.upstream = upstream
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.address: tuple[str, int] = self.front.getsockname()[:2]
        self.recorded: list[bytes] = []  # GCS -> vehicle datagrams, in order
        self.counts: Counter[int] = Counter()
        self._client: tuple[str, int] | None = None
        self._cut = threading.Event()
        self._cut_after: int | None = None
        self._stop = threading.Event()
        self._sel = selectors.DefaultSelector()
        self._sel.register(self.front, selectors.EVENT_READ, "front")
        self._sel.register(self.back, selectors.EVENT_READ, "back")
        self._thread = threading.Thread(target=self._run, name="udp-proxy", daemon=True)
        self._thread.start()

    @property
    def is_cut(self) -> bool:
        return self._cut.is_set()

    def cut(self) -> None:
        self._cut.set()

    def restore(self) -> None:
        """Forward again (and forget any cut_after_items)."""
        self._cut_after = None
        self._cut.clear()

    def cut_after_items(self, n: int) -> None:
        self._cut_after = n

    def _run(self) -> None:
        while not self._stop.is_set():
            for key, _ in self._sel.select(0.02):
                sock = key.fileobj
                try:
                    data, addr = sock.recvfrom(65535)  # type: ignore[union-attr]
                except OSError:
                    continue
                if key.data == "front":
                    self._client = addr[:2]
                    if self._cut.is_set():
                        continue
                    self.recorded.append(data)
                    mid = msgid_of(data)
                    if mid is not None:
                        self.counts[mid] += 1
                    if (self._cut_after is not None and mid == MSG_MISSION_ITEM_INT
                            and self.counts[MSG_MISSION_ITEM_INT] > self._cut_after):
                        self._cut.set()  # this item and everything after it is lost
                        continue
                    self._send(self.back, data, self.upstream)
                elif self._client is not None and not self._cut.is_set():
                    self._send(self.front, data, self._client)

    @staticmethod
    def _send(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:
            pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sel.close()
        self.front.close()
        self.back.close()

    def __enter__(self) -> UdpProxy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
