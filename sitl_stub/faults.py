"""Seeded link faults applied at a vehicle's socket, both directions: loss, duplication, reordering, latency."""

from __future__ import annotations

import random
from dataclasses import dataclass


@dataclass(frozen=True)
class FaultSpec:
    """Probabilities per datagram (0..1) and a one-way latency in milliseconds."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    latency_ms: float = 0.0

    @property
    def active(self) -> bool:
        return bool(self.loss or self.duplicate or self.reorder or self.latency_ms)


class FaultInjector:
    """Decides, per datagram, when (if ever) each copy of it is delivered. Deterministic for a given seed."""

    def __init__(self, spec: FaultSpec, seed: int) -> None:
        self.spec = spec
        self._rng = random.Random(seed)
        self.counters = {"dropped": 0, "duplicated": 0, "reordered": 0, "delayed": 0}

    def deliveries(self, now_s: float) -> list[float]:
        """Delivery times (monotonic seconds) for one datagram: [] dropped, two entries duplicated."""
        spec, rng = self.spec, self._rng
        if spec.loss and rng.random() < spec.loss:
            self.counters["dropped"] += 1
            return []
        delay_s = spec.latency_ms / 1000.0 * (0.5 + 0.5 * rng.random()) if spec.latency_ms else 0.0
        if spec.reorder and rng.random() < spec.reorder:
            # held back long enough that the datagrams sent just after it overtake it
            delay_s += 0.005 + 0.025 * rng.random()
            self.counters["reordered"] += 1
        if delay_s:
            self.counters["delayed"] += 1
        times = [now_s + delay_s]
        if spec.duplicate and rng.random() < spec.duplicate:
            self.counters["duplicated"] += 1
            times.append(now_s + delay_s + 0.001 + 0.01 * rng.random())
        return times
