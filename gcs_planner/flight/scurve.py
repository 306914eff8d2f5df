"""Jerk-limited speed profiles along one straight leg, stop to stop (pure math, numpy-vectorised sampling).

A multicopter autopilot does not jump to a commanded speed: ArduCopter's waypoint navigator (AC_WPNav with
SCurve) moves its position target along each leg with a speed profile whose jerk rises and falls as a raised
cosine (the rise time `rise_s` is the attitude controller's input time constant, ATC_INPUT_TC), is capped at
`jerk_mps3` (WPNAV_JERK), whose acceleration is capped at `accel_mps2` and whose speed is capped at `speed_mps`.
Every leg on its own starts and ends at rest; `gcs_planner.flight.wpnav` overlaps consecutive legs the way the
navigator does, which is how a vehicle flies through a corner without stopping.

A speed change by dv is the jerk pattern ``rise(J) const(J, t2) fall(J) | zero(t4) | rise(-J) const(-J, t2)
fall(-J)``: its peak acceleration is A = J (rise_s + t2), it gains dv = A (2 rise_s + t2 + t4) and lasts
T = 2 (2 rise_s + t2) + t4; its speed curve is point-symmetric about its middle, so from rest it covers dv T / 2.
Given dv the profile with the largest acceleration that fits is chosen (t4 > 0 only at the acceleration cap); a
very small change shortens the rise time at constant snap (jerk per rise time). A leg too short to reach its
speed gets the fastest profile whose speed-up and slow-down together fit in it.

The formulas are derived here from those definitions (raised-cosine jerk integrated three times).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

# piece kinds: jerk constant, jerk rising as (1 - cos)/2 to its peak, jerk falling as (1 + cos)/2 from its peak
_CONST, _RISE, _FALL = 0, 1, 2


@dataclass(frozen=True)
class SpeedChange:
    """The jerk pattern of one speed change from rest by `dv_mps`; see the module docstring."""

    dv_mps: float
    jerk_mps3: float  # peak jerk (may be below the limit for a tiny change)
    rise_s: float  # raised-cosine rise / fall time
    t2_s: float  # constant-jerk time inside each jerk pulse
    t4_s: float  # constant-acceleration time

    @property
    def duration_s(self) -> float:
        return 2.0 * (2.0 * self.rise_s + self.t2_s) + self.t4_s

    @property
    def distance_m(self) -> float:
        """Distance covered speeding up from rest (equal to the distance slowing down to rest)."""
        return 0.5 * self.dv_mps * self.duration_s


def speed_change(dv_mps: float, accel_mps2: float, jerk_mps3: float, rise_s: float) -> SpeedChange:
    """The fastest raised-cosine-jerk profile that changes speed by dv_mps (> 0) within the limits."""
    if dv_mps <= 0.0:
        return SpeedChange(0.0, jerk_mps3, rise_s, 0.0, 0.0)
    j, tj, a = jerk_mps3, rise_s, accel_mps2
    if a >= j * tj:  # the acceleration cap can be reached at all
        t2 = a / j - tj
        t4 = dv_mps / a - (2.0 * tj + t2)
        if t4 >= 0.0:
            return SpeedChange(dv_mps, j, tj, t2, t4)
    # below the acceleration cap, no constant-acceleration phase: dv = A (tj + A / j)
    a = 0.5 * j * (-tj + math.sqrt(tj * tj + 4.0 * dv_mps / j))
    t2 = a / j - tj
    if t2 >= 0.0:
        return SpeedChange(dv_mps, j, tj, t2, 0.0)
    # bare pulses at constant snap s = j pi / (2 tj): dv = 2 j' tj'^2 with j' = 2 s tj' / pi
    snap = j * math.pi / (2.0 * tj)
    tj2 = (dv_mps * math.pi / (4.0 * snap)) ** (1.0 / 3.0)
    return SpeedChange(dv_mps, 2.0 * snap * tj2 / math.pi, tj2, 0.0, 0.0)


@dataclass(frozen=True)
class LegProfile:
    """Distance along a leg against time, rest to rest: speed up, cruise, slow down."""

    length_m: float
    cruise_mps: float  # the speed actually reached (below the cap on a short leg)
    change: SpeedChange
    cruise_s: float
    _t: np.ndarray  # piece start times
    _kind: np.ndarray
    _jerk: np.ndarray  # signed jerk scale of each piece
    _omega: np.ndarray  # pi / rise time of each cosine piece (1 for constant pieces: unused)
    _a: np.ndarray  # acceleration, speed and distance at each piece start
    _v: np.ndarray
    _s: np.ndarray

    @property
    def duration_s(self) -> float:
        return 2.0 * self.change.duration_s + self.cruise_s

    @property
    def accel_end_s(self) -> float:
        """When the speed-up ends (and cruising starts)."""
        return self.change.duration_s

    @property
    def decel_start_s(self) -> float:
        return self.change.duration_s + self.cruise_s

    def at(self, t_s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(distance m, speed m/s, acceleration m/s^2) at time(s) t_s; clamped outside [0, duration]."""
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, self.duration_s)
        k = np.searchsorted(self._t, t, side="right") - 1
        k = np.clip(k, 0, len(self._t) - 1)
        tau = t - self._t[k]
        return _piece_state(self._kind[k], self._jerk[k], self._omega[k], self._a[k], self._v[k], self._s[k], tau)


def _piece_state(kind: np.ndarray, j: np.ndarray, w: np.ndarray, a0: np.ndarray, v0: np.ndarray, s0: np.ndarray,
                 tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State after tau inside a piece, closed form for the three jerk shapes (j is the piece's jerk scale)."""
    tau = np.asarray(tau, dtype=float)
    base_v = v0 + a0 * tau
    base_s = s0 + v0 * tau + 0.5 * a0 * tau * tau
    cubic = tau ** 3 / 6.0
    # constant jerk
    a_c = a0 + j * tau
    v_c = base_v + 0.5 * j * tau * tau
    s_c = base_s + j * cubic
    # raised cosine: j/2 (1 -+ cos w tau); the +-sin/cos terms flip sign between rise and fall
    sw, cw = np.sin(w * tau), np.cos(w * tau)
    sign = np.where(kind == _RISE, -1.0, 1.0)
    half = 0.5 * j
    a_r = a0 + half * (tau + sign * sw / w)
    v_r = base_v + half * (0.5 * tau * tau + sign * (1.0 - cw) / (w * w))
    s_r = base_s + half * (cubic + sign * (tau - sw / w) / (w * w))
    cos_piece = kind != _CONST
    return (np.where(cos_piece, s_r, s_c), np.where(cos_piece, v_r, v_c), np.where(cos_piece, a_r, a_c))


def _change_pieces(c: SpeedChange, sign: float) -> list[tuple[int, float, float]]:
    """(kind, signed jerk, duration) of a speed-up (sign +1) or slow-down (sign -1)."""
    j = sign * c.jerk_mps3
    up = [(_RISE, j, c.rise_s), (_CONST, j, c.t2_s), (_FALL, j, c.rise_s)]
    down = [(_RISE, -j, c.rise_s), (_CONST, -j, c.t2_s), (_FALL, -j, c.rise_s)]
    return [*up, (_CONST, 0.0, c.t4_s), *down]


def _scalar_step(kind: int, j: float, w: float, a0: float, v0: float, s0: float,
                 tau: float) -> tuple[float, float, float]:
    """(acceleration, speed, distance) after tau inside a piece: _piece_state for one scalar."""
    if kind == _CONST:
        return (a0 + j * tau, v0 + a0 * tau + 0.5 * j * tau * tau,
                s0 + v0 * tau + 0.5 * a0 * tau * tau + j * tau ** 3 / 6.0)
    sign = -1.0 if kind == _RISE else 1.0
    half = 0.5 * j
    sw, cw = math.sin(w * tau), math.cos(w * tau)
    return (a0 + half * (tau + sign * sw / w),
            v0 + a0 * tau + half * (0.5 * tau * tau + sign * (1.0 - cw) / (w * w)),
            s0 + v0 * tau + 0.5 * a0 * tau * tau + half * (tau ** 3 / 6.0 + sign * (tau - sw / w) / (w * w)))


@lru_cache(maxsize=8192)
def leg_profile(length_m: float, speed_mps: float, accel_mps2: float, jerk_mps3: float,
                rise_s: float) -> LegProfile:
    """The rest-to-rest profile of a leg of length_m (>= 0) under the given caps (all > 0). Cached: a fleet's
    legs are modelled again each time a mission is mended, most of them unchanged."""
    for name, value in (("speed_mps", speed_mps), ("accel_mps2", accel_mps2), ("jerk_mps3", jerk_mps3),
                        ("rise_s", rise_s)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"leg_profile: {name} must be a finite number > 0, got {value!r}")
    if not (math.isfinite(length_m) and length_m >= 0.0):
        raise ValueError(f"leg_profile: length_m must be a finite number >= 0, got {length_m!r}")
    change = speed_change(speed_mps, accel_mps2, jerk_mps3, rise_s)
    if 2.0 * change.distance_m <= length_m:
        cruise_v, cruise_s = speed_mps, (length_m - 2.0 * change.distance_m) / speed_mps
    else:  # too short to reach the speed: the fastest profile whose two halves fit (distance grows with dv)
        lo, hi = 0.0, speed_mps
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if 2.0 * speed_change(mid, accel_mps2, jerk_mps3, rise_s).distance_m <= length_m:
                lo = mid
            else:
                hi = mid
        cruise_v = lo
        change = speed_change(lo, accel_mps2, jerk_mps3, rise_s)
        cruise_s = max(0.0, (length_m - 2.0 * change.distance_m) / lo) if lo > 0 else 0.0
    pieces = [*_change_pieces(change, 1.0), (_CONST, 0.0, cruise_s), *_change_pieces(change, -1.0)]
    n = len(pieces)
    t = np.zeros(n)
    kind = np.array([p[0] for p in pieces])
    jerk = np.array([p[1] for p in pieces])
    dur = np.array([p[2] for p in pieces])
    omega = np.where((kind != _CONST) & (dur > 0), math.pi / np.maximum(dur, 1e-12), 1.0)
    a, v, s = np.zeros(n), np.zeros(n), np.zeros(n)
    ak = vk = sk = tk = 0.0
    for k in range(1, n):
        kind_k, j_k, w_k, d_k = pieces[k - 1][0], pieces[k - 1][1], float(omega[k - 1]), pieces[k - 1][2]
        ak, vk, sk = _scalar_step(kind_k, j_k, w_k, ak, vk, sk, d_k)
        tk += d_k
        t[k], a[k], v[k], s[k] = tk, ak, vk, sk
    for arr in (t, kind, jerk, omega, a, v, s):
        arr.setflags(write=False)
    return LegProfile(length_m, cruise_v, change, cruise_s, t, kind, jerk, omega, a, v, s)
