"""What the vehicles really flew, against what their missions were modelled to fly (pure: numpy, no I/O).

Every figure here comes from the positions the vehicles reported (GLOBAL_POSITION_INT, on each vehicle's own
clock, time_boot_ms), never from what they were asked to do:

* times are seconds since the vehicle's own mission start, so a fleet of simulators that do not all keep pace
  with their --speedup (two cores, ten ArduCopters) is still compared as if each flew in real time;
* lateness at a waypoint: when the reported track passes closest to it minus when the modelled track does (the
  same definition on both, so a blended corner counts at the middle of its turn); the waypoints after the climb
  (the sync waypoint is where the fleet waits, so it is left out); the fleet's common lateness is the median of
  all of them, and each vehicle's spread is measured from it;
* track deviation: the distance from each reported position to the modelled track (where it flew, whenever);
* separation: every pair's distance on a common time grid, both tracks linearly interpolated.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_planner.geo import Origin
from gcs_planner.planning.trajectories import DroneFlight

PASS_WINDOW_S = 30.0  # a waypoint's pass is searched this far (s) around its modelled one
PASS_NEAR_M = 5.0  # ... and of the passes this close to the closest one, the one best in time and distance:
PASS_S_PER_M = 5.0  # a metre farther from the waypoint counts as this many seconds farther from the modelled pass
GRID_S = 0.05  # separation grid


@dataclass(frozen=True)
class Track:
    """Positions of one vehicle: times (s since its mission start) and local points (x east, y north, z above
    its home), in time order."""

    times_s: np.ndarray
    points_m: np.ndarray


def to_local(origin: Origin, samples: Sequence[tuple[float, float, float, float]], start_s: float,
             home_alt_offset_m: float = 0.0) -> Track:
    """(vehicle time s, lat, lon, alt above home) samples -> Track in the plan's frame, times from start_s.
    Duplicated or out-of-order samples (a lossy link reorders) are dropped."""
    import pymap3d

    if not samples:
        return Track(np.zeros(0), np.zeros((0, 3)))
    arr = np.asarray(samples, dtype=float)
    arr = arr[np.argsort(arr[:, 0], kind="stable")]
    keep = np.concatenate([[True], np.diff(arr[:, 0]) > 1e-6])
    arr = arr[keep]
    e, n, _ = pymap3d.geodetic2enu(arr[:, 1], arr[:, 2], np.full(len(arr), origin.alt_amsl_m), origin.lat_deg,
                                   origin.lon_deg, origin.alt_amsl_m)
    pts = np.column_stack([e, n, arr[:, 3] + home_alt_offset_m])
    return Track(arr[:, 0] - start_s, pts)


def _pass_time(times: np.ndarray, pts: np.ndarray, target: np.ndarray, around_s: float,
               window_s: float = PASS_WINDOW_S) -> tuple[float, float] | None:
    """(time, distance) of the track's closest approach to target within around_s +- window_s, interpolated
    along the segments; None when the track has no sample there."""
    sel = np.flatnonzero((times >= around_s - window_s) & (times <= around_s + window_s))
    if sel.size == 0:
        return None
    lo, hi = max(sel[0] - 1, 0), min(sel[-1] + 1, len(times) - 1)
    if hi == lo:
        return float(times[lo]), float(np.linalg.norm(pts[lo] - target))
    a, b = pts[lo:hi], pts[lo + 1:hi + 1]
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    s = np.where(dd > 1e-12, np.clip(np.einsum("ij,ij->i", target - a, d) / np.maximum(dd, 1e-12), 0.0, 1.0), 0.0)
    closest = a + s[:, None] * d
    dist = np.linalg.norm(closest - target, axis=1)
    t = times[lo:hi] + s * (times[lo + 1:hi + 1] - times[lo:hi])
    # a path that comes back near the same waypoint later has several passes (local minima of the distance): the
    # one that is close both in space and to the modelled pass in time, a metre counting as PASS_S_PER_M seconds
    # (measured on PX4 SITL, paper-10: the closest pass, 29 s before the modelled one, was another part of the
    # path crossing near the waypoint, and the vehicle passed it a little farther off on time)
    left = np.concatenate([[np.inf], dist[:-1]])
    right = np.concatenate([dist[1:], [np.inf]])
    minima = np.flatnonzero((dist <= left) & (dist <= right) & (dist <= dist.min() + PASS_NEAR_M))
    k = int(minima[np.argmin(dist[minima] * PASS_S_PER_M + np.abs(t[minima] - around_s))])
    while k > 0 and dist[k - 1] <= dist[k] + 1e-3:  # a stop at the waypoint: its pass is the arrival
        k -= 1
    return float(t[k]), float(dist[k])


_CHUNK = 64  # reported samples handled together: consecutive ones are close, so they share candidate segments


def distance_to_polyline(pts: np.ndarray, line: np.ndarray, upper_m: np.ndarray | None = None) -> np.ndarray:
    """Distance of each point to the polyline (N and M points), exact.

    `upper_m`: an upper bound of each point's distance (e.g. to where the model is at the same time). A segment
    closer than the bound lies within it of the point, so only segments whose bounding box comes within the
    bound of a chunk's bounding box are measured: ~1500 x 1500 pairs per vehicle become a few thousand."""
    if len(line) == 1:
        return np.linalg.norm(pts - line[0], axis=1)
    a, b = line[:-1], line[1:]
    d = b - a
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    seg_lo, seg_hi = np.minimum(a, b), np.maximum(a, b)
    out = np.full(len(pts), np.inf)
    step = _CHUNK if upper_m is not None else 2048
    for chunk in range(0, len(pts), step):
        p = pts[chunk:chunk + step]
        aa, dk, ddk = a, d, dd
        if upper_m is not None:
            reach = float(np.max(upper_m[chunk:chunk + step])) + 1e-9
            lo, hi = p.min(axis=0) - reach, p.max(axis=0) + reach
            near = np.flatnonzero(np.all((seg_hi >= lo) & (seg_lo <= hi), axis=1))
            if len(near):
                aa, dk, ddk = a[near], d[near], dd[near]
        s = np.clip(np.einsum("nij,ij->ni", p[:, None, :] - aa[None, :, :], dk) / ddk, 0.0, 1.0)
        c = aa[None, :, :] + s[..., None] * dk[None, :, :]
        out[chunk:chunk + step] = np.linalg.norm(p[:, None, :] - c, axis=2).min(axis=1)
    return out


def _same_time_distance(times: np.ndarray, pts: np.ndarray, model_t: np.ndarray,
                        model_p: np.ndarray) -> np.ndarray:
    """Distance of each reported sample to where the model is at the same time: an upper bound of its distance
    to the modelled path."""
    at = np.stack([np.interp(times, model_t, model_p[:, k]) for k in range(3)], axis=1)
    return np.linalg.norm(pts - at, axis=1)


@dataclass(frozen=True)
class VehicleFigures:
    """One vehicle's flight as reported, against its modelled flight."""

    vehicle_id: int
    samples: int
    lateness_s: tuple[float | None, ...]  # per commanded waypoint after the sync waypoint (None: not passed)
    pass_miss_m: tuple[float | None, ...]  # how far from each waypoint the track passed
    deviation_max_m: float
    deviation_p95_m: float
    landing_offset_m: float | None
    flight_time_s: float | None  # start to disarmed, on the vehicle's clock
    planned_s: float

    def to_json(self) -> dict[str, Any]:
        late = [x for x in self.lateness_s if x is not None]
        return {"vehicle_id": self.vehicle_id, "samples": self.samples,
                "lateness_s": [None if x is None else round(x, 3) for x in self.lateness_s],
                "lateness_mean_s": round(float(np.mean(late)), 3) if late else None,
                "pass_miss_m": [None if x is None else round(x, 3) for x in self.pass_miss_m],
                "deviation_max_m": _r(self.deviation_max_m), "deviation_p95_m": _r(self.deviation_p95_m),
                "landing_offset_m": _r(self.landing_offset_m), "flight_time_s": _r(self.flight_time_s),
                "planned_s": _r(self.planned_s)}


@dataclass(frozen=True)
class FleetFigures:
    """The fleet's flight as reported: per vehicle, and what only the fleet has (separation, common lateness)."""

    vehicles: tuple[VehicleFigures, ...]
    min_separation_m: float | None
    min_separation_pair: tuple[int, int] | None
    min_separation_at_s: float | None
    common_lateness_s: float | None
    max_spread_s: float | None  # largest |lateness - common| over every vehicle and waypoint
    flight_time_s: float | None
    planned_s: float

    def spread_of(self, vehicle_id: int) -> float | None:
        v = next((x for x in self.vehicles if x.vehicle_id == vehicle_id), None)
        if v is None or self.common_lateness_s is None:
            return None
        late = [abs(x - self.common_lateness_s) for x in v.lateness_s if x is not None]
        return max(late) if late else None

    def to_json(self) -> dict[str, Any]:
        return {"min_separation_m": _r(self.min_separation_m),
                "min_separation_pair": None if self.min_separation_pair is None else list(self.min_separation_pair),
                "min_separation_at_s": _r(self.min_separation_at_s), "common_lateness_s": _r(self.common_lateness_s),
                "max_spread_s": _r(self.max_spread_s), "flight_time_s": _r(self.flight_time_s),
                "planned_s": _r(self.planned_s),
                "flight_time_ratio": None if self.flight_time_s is None or not self.planned_s
                else round(self.flight_time_s / self.planned_s, 4),
                "vehicles": [dict(v.to_json(), spread_s=_r(self.spread_of(v.vehicle_id))) for v in self.vehicles]}


def _r(v: float | None, nd: int = 3) -> float | None:
    return None if v is None or not math.isfinite(v) else round(float(v), nd)


def min_separation(tracks: Mapping[int, Track]) -> tuple[float, tuple[int, int], float] | None:
    """(distance, (id a, id b), time) of the closest pair on a GRID_S time grid over their common span."""
    best: tuple[float, tuple[int, int], float] | None = None
    ids = sorted(k for k, t in tracks.items() if len(t.times_s) >= 2)
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            ta, tb = tracks[a], tracks[b]
            lo, hi = max(ta.times_s[0], tb.times_s[0]), min(ta.times_s[-1], tb.times_s[-1])
            if hi <= lo:
                continue
            grid = np.arange(lo, hi, GRID_S)
            pa = np.column_stack([np.interp(grid, ta.times_s, ta.points_m[:, k]) for k in range(3)])
            pb = np.column_stack([np.interp(grid, tb.times_s, tb.points_m[:, k]) for k in range(3)])
            dist = np.linalg.norm(pa - pb, axis=1)
            k = int(np.argmin(dist))
            if best is None or dist[k] < best[0]:
                best = (float(dist[k]), (a, b), float(grid[k]))
    return best


def compare(flights: Mapping[int, DroneFlight], modelled: Mapping[int, tuple[np.ndarray, np.ndarray]],
            tracks: Mapping[int, Track], pads: Mapping[int, tuple[float, float]],
            flight_times_s: Mapping[int, float | None]) -> FleetFigures:
    """Figures of the reported tracks against the modelled ones (`modelled`: id -> (times, points) sampled
    densely from the model). `flight_times_s`: start to disarmed per vehicle, on its clock (None: unknown)."""
    def passes(vid: int, fl: DroneFlight, shift_s: float) -> tuple[list[float | None], list[float | None]]:
        tr = tracks.get(vid, Track(np.zeros(0), np.zeros((0, 3))))
        mt, mp = modelled[vid]
        late: list[float | None] = []
        miss: list[float | None] = []
        for k in range(1, len(fl.waypoints_m)):
            target = np.asarray(fl.waypoints_m[k], dtype=float)
            want = _pass_time(mt, mp, target, fl.reach_s[k], window_s=5.0)
            got = (_pass_time(tr.times_s, tr.points_m, target, fl.reach_s[k] + shift_s) if len(tr.times_s)
                   else None)
            late.append(None if want is None or got is None else got[0] - want[0])
            miss.append(None if got is None else got[1])
        return late, miss

    # a fleet released early from its sync runs early as a whole: each pass is looked for around its modelled
    # time shifted by the fleet's common lateness (measured on PX4 SITL, paper-10, the fleet 4.3 s early: vehicle
    # 5's pass of a waypoint it comes back near 10.7 s later was taken for the later one, a 9.3 s "spread")
    first = [x for vid, fl in flights.items() for x in passes(vid, fl, 0.0)[0] if x is not None]
    shift = float(np.median(first)) if first else 0.0
    per: list[VehicleFigures] = []
    for vid, fl in sorted(flights.items()):
        tr = tracks.get(vid, Track(np.zeros(0), np.zeros((0, 3))))
        mt, mp = modelled[vid]
        late, miss = passes(vid, fl, shift)
        if len(tr.times_s):
            dev = distance_to_polyline(tr.points_m, mp, _same_time_distance(tr.times_s, tr.points_m, mt, mp))
            dev_max, dev_p95 = float(dev.max()), float(np.percentile(dev, 95))
            pad = pads[vid]
            landing = float(math.hypot(tr.points_m[-1, 0] - pad[0], tr.points_m[-1, 1] - pad[1]))
        else:
            dev_max = dev_p95 = math.inf
            landing = None
        per.append(VehicleFigures(vid, len(tr.times_s), tuple(late), tuple(miss), dev_max, dev_p95, landing,
                                  flight_times_s.get(vid), fl.disarm_s))
    every = [x for v in per for x in v.lateness_s if x is not None]
    common = float(np.median(every)) if every else None
    spread = max((abs(x - common) for x in every), default=None) if common is not None else None
    sep = min_separation(tracks)
    times = [t for t in flight_times_s.values() if t is not None]
    return FleetFigures(tuple(per), None if sep is None else sep[0], None if sep is None else sep[1],
                        None if sep is None else sep[2], common, spread,
                        max(times) if len(times) == len(flights) and times else None,
                        max((f.disarm_s for f in flights.values()), default=0.0))
