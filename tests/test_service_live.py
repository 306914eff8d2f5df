"""The live fleet state the service streams (gcs_planner.server.live), from sessions we drive by hand.

Pure parts first (where a point is on the modelled schedule, the fence), then a FleetWatch over fake sessions:
each alarm the console shows (refusal, late, off track, outside the fence, separation near and below the limit)
is raised by the situation it names and by nothing else.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pytest
from _e2e_plans import strip_plan

from gcs_planner.flight.fit import fit_flight
from gcs_planner.flight.schedule import Schedule, place_on_schedule, schedules
from gcs_planner.geo import enu_to_geodetic
from gcs_planner.mission.encode import pad_home
from gcs_planner.planning.trajectories import Plan
from gcs_planner.server.live import FleetWatch, fence_problem
from gcs_planner.service.results import VehicleTarget


def test_place_on_a_straight_schedule() -> None:
    t = np.arange(0.0, 101.0)
    sched = Schedule(t, np.column_stack([t, np.zeros_like(t), np.full_like(t, 20.0)]), 100.0, True)
    late, off = place_on_schedule(sched, 12.0, np.array([10.0, 0.0, 20.0]))
    assert late == pytest.approx(2.0) and off == pytest.approx(0.0)
    late, off = place_on_schedule(sched, 40.0, np.array([45.0, 1.5, 20.0]))
    assert late == pytest.approx(-5.0) and off == pytest.approx(1.5)
    untimed = replace(sched, timed=False)  # px4: the trajectory's clock is not the vehicle's
    assert place_on_schedule(untimed, 12.0, np.array([10.0, 0.0, 20.0]))[0] is None


def test_fence_of_the_plan() -> None:
    plan = strip_plan(2)
    (x0, y0), (x1, y1) = plan.area_m
    zone = ((20.0, 20.0), (30.0, 20.0), (30.0, 30.0), (20.0, 30.0))
    plan = replace(plan, no_fly_zones=(zone,))
    assert fence_problem(plan, np.array([x0 + 1.0, y0 + 1.0, 25.0])) == ""
    assert "outside the operating area" in fence_problem(plan, np.array([x1 + 1.0, y0 + 1.0, 25.0]))
    assert "ceiling" in fence_problem(plan, np.array([x0 + 1.0, y0 + 1.0, plan.limits.altitude_max_m + 1.5]))
    assert fence_problem(plan, np.array([x0 + 1.0, y0 + 1.0, plan.limits.altitude_max_m + 0.5])) == ""
    assert "no-fly zone 0" in fence_problem(plan, np.array([25.0, 25.0, 25.0]))


@dataclass
class _Msg:
    kind: str
    fields: dict[str, Any]

    def get_type(self) -> str:
        return self.kind

    def __getattr__(self, name: str) -> Any:
        try:
            return self.fields[name]
        except KeyError:
            raise AttributeError(name) from None


@dataclass
class _Session:
    """What FleetWatch reads of a VehicleSession."""

    heartbeat: Any = None
    armed: bool = False
    firmware: str = "ardupilot"
    mission_current: Any = None
    position: Any = None
    reached: list[int] = field(default_factory=list)
    landed_state: int | None = None
    statustexts: list[str] = field(default_factory=list)
    vehicle_clock: tuple[float, float] | None = None
    observers: list[Any] = field(default_factory=list)

    def put(self, plan: Plan, x: float, y: float, z: float, vehicle_s: float) -> None:
        lat, lon, _ = enu_to_geodetic(plan.origin, x, y, 0.0)
        self.position = _Msg("GLOBAL_POSITION_INT", {"lat": round(lat * 1e7), "lon": round(lon * 1e7),
                                                     "relative_alt": round(z * 1000), "time_boot_ms":
                                                     round(vehicle_s * 1000)})
        self.vehicle_clock = (time.monotonic(), vehicle_s)

    def start(self, vehicle_s: float) -> None:
        self.vehicle_clock = (time.monotonic(), vehicle_s)
        for fn in list(self.observers):
            fn(self, _Msg("COMMAND_ACK", {"command": 300, "result": 0}))
            fn(self, _Msg("GLOBAL_POSITION_INT", {"time_boot_ms": round(vehicle_s * 1000)}))


@pytest.fixture(scope="module")
def plan() -> Plan:
    p = strip_plan(2)
    return replace(p, flight=fit_flight(p))


def _watch(plan: Plan) -> tuple[FleetWatch, Any, dict[int, _Session]]:
    targets = [VehicleTarget(d.id, f"udpout:127.0.0.1:{1000 + d.id}", d.id + 1, pad_home(plan, d))
               for d in plan.drones]
    sessions = {d.id: _Session() for d in plan.drones}

    class Backend:
        pass

    backend = Backend()
    backend.sessions = sessions  # type: ignore[attr-defined]
    watch = FleetWatch(plan, targets, {}, "ardupilot")
    return watch, backend, sessions


def _flying(plan: Plan, sessions: dict[int, _Session], watch: FleetWatch, backend: Any) -> None:
    for vid, s in sessions.items():
        watch.on_upload(vid, "ACCEPTED")
        s.heartbeat, s.armed = object(), True
        s.mission_current = _Msg("MISSION_CURRENT", {"seq": 3})
    watch.sample(backend)  # attaches the observers
    for s in sessions.values():
        s.start(100.0)


def _at(plan: Plan, vid: int, t: float) -> np.ndarray:
    sched = schedules(plan)[vid]
    return np.array([np.interp(t, sched.times_s, sched.points_m[:, k]) for k in range(3)])


def test_on_schedule_no_alarm_then_each_alarm_for_its_cause(plan: Plan) -> None:
    watch, backend, sessions = _watch(plan)
    states = watch.snapshot()["vehicles"]
    assert [v["phase"] for v in states] == ["connecting", "connecting"]
    _flying(plan, sessions, watch, backend)
    for vid, s in sessions.items():  # both where the model has them 30 s into the mission
        s.put(plan, *_at(plan, vid, 30.0), vehicle_s=130.0)
    watch.sample(backend)
    snap = watch.snapshot()
    for v in snap["vehicles"]:
        assert v["phase"] == "flying" and v["fence"] == "inside" and v["alarms"] == []
        assert v["lateness_s"] == pytest.approx(0.0, abs=0.3) and v["deviation_m"] < 0.1
        assert v["elapsed_s"] == pytest.approx(30.0)
    assert snap["alarms"] == [] and snap["separation"]["state"] == "ok"
    assert snap["separation"]["now_m"] > plan.limits.separation_m

    # vehicle 0 where the model had it 6 s earlier: late
    sessions[0].put(plan, *_at(plan, 0, 24.0), vehicle_s=130.0)
    watch.sample(backend)
    v0 = watch.snapshot()["vehicles"][0]
    assert v0["lateness_s"] == pytest.approx(6.0, abs=0.5) and any("late" in a for a in v0["alarms"])

    # vehicle 0 four metres beside its track (deviation_m 3 m): off track
    p = _at(plan, 0, 30.0)
    sessions[0].put(plan, p[0] + 4.0, p[1], p[2], vehicle_s=130.0)
    watch.sample(backend)
    v0 = watch.snapshot()["vehicles"][0]
    assert v0["deviation_m"] > 3.0 and any("off track" in a for a in v0["alarms"])

    # vehicle 1 close to vehicle 0: near the limit, then below it
    p0 = _at(plan, 0, 30.0)
    sessions[0].put(plan, *p0, vehicle_s=130.0)
    for gap, word in ((5.6, "near the limit"), (4.5, "BELOW the limit")):
        sessions[1].put(plan, p0[0] + gap, p0[1], p0[2], vehicle_s=130.0)
        watch.sample(backend)
        snap = watch.snapshot()
        assert snap["separation"]["now_m"] == pytest.approx(gap, abs=0.05)
        assert snap["separation"]["state"] == ("near" if gap > 5 else "below")
        assert any(word in a for a in snap["alarms"]), snap["alarms"]
    assert snap["separation"]["seen_m"] == pytest.approx(4.5, abs=0.05)

    # outside the fence
    (x1, y1) = plan.area_m[1]
    sessions[1].put(plan, x1 + 2.0, y1 - 1.0, 25.0, vehicle_s=130.0)
    watch.sample(backend)
    v1 = watch.snapshot()["vehicles"][1]
    assert v1["fence"].startswith("outside") and any(a.startswith("fence:") for a in v1["alarms"])


def test_a_refusal_is_an_alarm(plan: Plan) -> None:
    watch, backend, sessions = _watch(plan)
    watch.on_upload(0, "started")
    watch.on_upload(1, "started")
    watch.sample(backend)
    assert [v["phase"] for v in watch.snapshot()["vehicles"]] == ["uploading", "uploading"]
    watch.on_upload(0, "ACCEPTED")
    watch.on_upload(1, "NO_FENCE_SUPPORT")
    watch.sample(backend)
    v0, v1 = watch.snapshot()["vehicles"]
    assert v0["phase"] == "accepted" and v0["alarms"] == []
    assert v1["phase"] == "refused" and v1["alarms"] == ["refused: NO_FENCE_SUPPORT"]
    assert watch.snapshot()["alarms"] == ["vehicle 1: refused: NO_FENCE_SUPPORT"]
