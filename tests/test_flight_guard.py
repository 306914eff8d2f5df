"""The in-flight track guard (flight.guard, service.flight): a vehicle that strays from its modelled track is
landed where it is and the others fly on. Unit checks, and a loopback stub fleet with one vehicle drifting off
(the stub's drift_mps override: a flyaway), every wait bounded."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from _e2e_plans import LIMITS, strip_plan

from gcs_planner.flight.guard import GUARD_MIN_M, TrackGuard, distance_to_track_m, guard_limit_m
from gcs_planner.service.fly import fly
from gcs_planner.service.results import UploadOptions

FAST = UploadOptions(timeout_s=0.5, retries=3, feasibility_wait_s=1.0, heartbeat_timeout_s=2.0,
                     capability_timeout_s=1.0, no_space_wait_s=2.0)
TRACK = np.array([(0.0, 0.0, 0.0), (0.0, 0.0, 20.0), (0.0, 30.0, 20.0), (10.0, 30.0, 20.0)])


def test_distance_is_to_the_track_wherever_along_it() -> None:
    assert distance_to_track_m(TRACK, np.array([0.0, 15.0, 23.0])) == pytest.approx(3.0)
    assert distance_to_track_m(TRACK, np.array([14.0, 30.0, 20.0])) == pytest.approx(4.0)  # past its end
    assert distance_to_track_m(TRACK[:1], np.array([0.0, 0.0, 2.0])) == pytest.approx(2.0)
    assert guard_limit_m(LIMITS) == 5.0 and guard_limit_m(replace(LIMITS, clearance_m=1.0)) == GUARD_MIN_M


def test_guard_trips_once_and_only_on_a_sustained_excursion() -> None:
    g = TrackGuard(TRACK, limit_m=5.0, for_s=1.0)
    assert g.observe(0.0, np.array([0.0, 0.0, 0.0])) is None
    assert g.observe(10.0, np.array([0.0, 25.0, 20.0])) is None  # anywhere on the track, at any time: fine
    assert g.observe(11.0, np.array([8.0, 15.0, 20.0])) is None  # 8 m off, once
    assert g.observe(11.2, np.array([0.5, 16.0, 20.0])) is None  # back: the excursion is forgotten
    assert g.observe(12.0, np.array([7.0, 15.0, 20.0])) is None
    assert g.observe(12.6, np.array([7.5, 15.0, 20.0])) is None  # 0.6 s off: not yet
    why = g.observe(13.1, np.array([9.0, 15.0, 20.0]))
    assert why is not None and "9.0 m from its modelled track" in why and "1.1 s" in why and "limit 5 m" in why
    assert g.tripped and g.worst_m == pytest.approx(9.0)
    assert g.observe(14.0, np.array([20.0, 15.0, 20.0])) is None  # said once
    with pytest.raises(ValueError):
        TrackGuard(np.zeros((0, 3)), 5.0)


def test_a_vehicle_that_drifts_off_its_track_is_landed_and_the_others_fly_on(tmp_path: Path) -> None:
    stub = {"no_space_s": 0.3, "overrides": {1: {"drift_mps": 3.0}}}
    rep = fly(plan=strip_plan(3), out_dir=tmp_path, speedup=20.0, options=FAST, stub=stub, flight_timeout_s=60.0)
    fleet = rep.fleet
    assert fleet.all_accepted and not fleet.all_completed and not rep.ok
    by_id = {v.vehicle_id: v.flight for v in fleet.vehicles}
    stray = by_id[1]
    assert stray is not None and stray.started and not stray.completed
    assert "left its track" in stray.reason and "LAND sent" in stray.reason and "landed and disarmed" in stray.reason
    off = float(stray.reason.split("left its track: ")[1].split(" m ")[0])
    assert 5.0 < off < 10.0  # the limit + a second of 3 m/s held + a position or two: not kilometres later
    assert all(by_id[k] is not None and by_id[k].completed for k in (0, 2))
    stub_vehicles = {sv["index"]: sv for sv in rep.stub_report["vehicles"]}
    assert not stub_vehicles[1]["flight"]["armed"] and stub_vehicles[1]["flight"]["rtl_reason"] == "land command"
    assert stub_vehicles[0]["flight"]["completed"] and not stub_vehicles[1]["flight"]["completed"]
