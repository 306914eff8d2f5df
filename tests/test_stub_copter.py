"""The stub's ardupilot profile flies like ArduCopter: against the legs ArduCopter SITL flew, against the
planner's own model of it (written independently), and it streams positions only when asked."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from statistics import median

import numpy as np
import pytest
from _stub_gcs import Gcs

from sitl_stub import FleetConfig, StubFleet
from sitl_stub.copter import CopterFlight
from sitl_stub.flight import NavStep
from sitl_stub.px4_motion import Px4Flight

LEGS_CSV = Path(__file__).parent / "data" / "arducopter-paper5-legs-flown.csv"  # ../shared/ardupilot's table
CLASSES = ((0.0, 1.0), (1.0, 2.0), (2.0, 5.0), (5.0, 10.0), (10.0, math.inf))


def _fly(steps: list[NavStep], dt: float = 0.05) -> dict[int, float]:
    """Fly steps from the ground; the time each step's seq was reported reached (s)."""
    f = CopterFlight((0.0, 0.0, 0.0))
    f.armed = True
    f.start(steps)
    t, reached = 0.0, {}
    while f.phase != "ground" and t < 3000.0:
        for kind, seq in f.step(dt):
            if kind == "reached":
                reached[seq] = t + dt
        t += dt
    assert f.completed, f.phase
    return reached


def test_stub_flies_arducopters_measured_legs_within_20_percent_per_length_class() -> None:
    """paper5-legs-flown.csv: every leg ArduCopter SITL flew in the paper-5 run of the old missions (length, dz,
    commanded speed, hold, turn at its end, flown time between MISSION_ITEM_REACHED). Each vehicle's legs are
    rebuilt as a path (lengths and turns) and flown by the stub; per length class the median flown time must be
    within 20 % of ArduCopter's. The legs that start after a hold are left out: the table does not say whether
    their flown time includes the hold (ArduPilot reports a hold's waypoint when the hold ends)."""
    rows = list(csv.DictReader(LEGS_CSV.open()))
    by_vehicle: dict[int, list[dict]] = {}
    for r in rows:
        by_vehicle.setdefault(int(r["vehicle"]), []).append(r)
    flown: list[tuple[float, float, float]] = []  # (length, ArduCopter s, stub s)
    for legs in by_vehicle.values():
        pos, heading = np.array([0.0, 0.0, 20.0]), 0.0
        steps = [NavStep(0, "takeoff", (0.0, 0.0, 20.0)), NavStep(1, "waypoint", tuple(pos),
                                                                   hold_s=float(legs[0]["hold_at_from_s"]))]
        ends: list[int] = []
        for leg in legs:
            steps.append(NavStep(len(steps), "speed", speed_mps=float(leg["commanded_mps"])))
            h, dz = float(leg["leg_h_m"]), float(leg["dz_m"])
            pos = pos + np.array([h * math.cos(heading), h * math.sin(heading), dz])
            ends.append(len(steps))
            steps.append(NavStep(len(steps), "waypoint", tuple(pos)))
            heading += math.radians(float(leg["turn_at_to_deg"] or 0.0))
        steps.append(NavStep(len(steps), "land", None))
        reached = _fly(steps)
        prev = reached[1]
        for leg, seq in zip(legs, ends, strict=True):
            if float(leg["hold_at_from_s"]) == 0.0:
                flown.append((float(leg["leg_3d_m"]), float(leg["flown_s"]), reached[seq] - prev))
            prev = reached[seq]
    for lo, hi in CLASSES:
        cls = [(a, s) for length, a, s in flown if lo <= length < hi]
        assert cls, (lo, hi)
        real, stub = median(a for a, _ in cls), median(s for _, s in cls)
        assert abs(stub / real - 1.0) <= 0.20, f"legs {lo}-{hi} m: ArduCopter {real:.2f} s, stub {stub:.2f} s"
    total_real, total_stub = sum(a for _, a, _ in flown), sum(s for _, _, s in flown)
    assert abs(total_stub / total_real - 1.0) < 0.05  # 200 short legs: ~2 s each whatever the speed


@pytest.fixture(scope="module")
def paper5_plan():  # type: ignore[no-untyped-def]
    from gcs_planner.planning.service import plan_scenario
    from gcs_planner.world.scenario import load_scenario

    return plan_scenario(load_scenario(Path(__file__).parents[1] / "missions" / "paper-5.toml"), "trsco",
                         firmware="ardupilot")


def _agree(plan, flight_class: type[CopterFlight], reach_tol_s: float, land_tol_s: float) -> None:  # type: ignore[no-untyped-def]
    from gcs_planner.flight.fit import modelled_flights

    for drone, model in zip(plan.drones, modelled_flights(plan), strict=True):
        f = plan.flight.of(drone.id)
        pad = (drone.pad_m[0], drone.pad_m[1])
        steps = [NavStep(0, "takeoff", (pad[0], pad[1], f.takeoff_alt_m)), NavStep(1, "speed", speed_mps=f.cruise_mps)]
        for w, hold in zip(f.waypoints_m, f.holds_s, strict=True):
            steps.append(NavStep(len(steps), "waypoint", tuple(w), hold_s=hold))
        steps.append(NavStep(len(steps), "land", (pad[0], pad[1], 0.0)))
        ctl = flight_class((pad[0], pad[1], 0.0))
        ctl.armed = True
        ctl.start(steps)
        t, reached, landed = 0.0, {}, None
        while ctl.phase != "ground" and t < 1000.0:
            for kind, seq in ctl.step(0.02):
                if kind == "reached":
                    reached[seq] = t + 0.02
                elif kind == "landed":
                    landed = t + 0.02
            t += 0.02
        for k in range(len(f.waypoints_m)):
            stub_s = reached[2 + k]
            model_s = model.depart_s[k]  # a hold's waypoint is reported when the hold ends, as ArduPilot does
            assert stub_s == pytest.approx(model_s, abs=reach_tol_s), (drone.id, k)
        assert landed == pytest.approx(model.disarm_s, abs=land_tol_s)


def test_stub_and_planner_model_agree_on_the_fitted_missions(paper5_plan) -> None:  # type: ignore[no-untyped-def]
    """Two independent imitations of ArduCopter's navigator (the stub's tabulated, numerically integrated
    profiles stepped in time; the planner's closed-form ones) reach every waypoint of the fitted paper-5
    missions within 0.25 s of one another and land within 0.3 s."""
    _agree(paper5_plan, CopterFlight, 0.25, 0.3)


def test_stub_px4_profile_and_planner_px4_model_agree() -> None:
    """The px4 profile flies as PX4 SITL was measured to (sitl_stub.px4_motion), and so does the planner's PX4
    model (gcs_planner.flight.params.PX4): on paper-5's PX4 missions the two reach every waypoint within 0.35 s
    of one another and land within 0.4 s (the two-speed take-off and the stretched legs included)."""
    from gcs_planner.planning.service import plan_scenario
    from gcs_planner.world.scenario import load_scenario

    plan = plan_scenario(load_scenario(Path(__file__).parents[1] / "missions" / "paper-5.toml"), "trsco",
                         firmware="px4")
    assert plan.flight is not None and plan.flight.firmware == "px4" and plan.flight.verified
    _agree(plan, Px4Flight, 0.35, 0.4)


def test_stub_px4_leaves_a_close_held_waypoint_when_its_hold_runs_out() -> None:
    """A waypoint 1.2 m after the one before, held 1 s: PX4's hold timer runs from the moment it is current (the
    vehicle is inside NAV_ACC_RAD at once), so the px4 profile leaves on its way, as the planner's PX4 model
    does; held 4 s it stops, and leaves 4 s after the waypoint became current. Both within 0.35 s of the model."""
    from gcs_planner.flight.params import PX4
    from gcs_planner.flight.wpnav import MissionPath, ModelledFlight

    wps = [(0.0, 0.0, 21.0), (20.0, 0.0, 21.0), (21.2, 0.0, 21.0), (21.2, 20.0, 21.0), (21.2, 20.0, 20.0)]
    for hold in (1.0, 4.0):
        holds = [2.0, 0.0, hold, 0.0, 0.0]
        model = ModelledFlight(MissionPath((0.0, 0.0), 20.0, tuple(wps), tuple(holds), 5.0), PX4)
        steps = [NavStep(0, "takeoff", (0.0, 0.0, 20.0)), NavStep(1, "speed", speed_mps=5.0)]
        steps += [NavStep(2 + k, "waypoint", w, hold_s=h) for k, (w, h) in enumerate(zip(wps, holds, strict=True))]
        steps.append(NavStep(len(steps), "land", (0.0, 0.0, 0.0)))
        ctl = Px4Flight((0.0, 0.0, 0.0))
        ctl.armed = True
        ctl.start(steps)
        t, reached = 0.0, {}
        while ctl.phase != "ground" and t < 600.0:
            for kind, seq in ctl.step(0.02):
                if kind == "reached":
                    reached[seq] = t + 0.02
            t += 0.02
        assert ctl.completed
        for k in range(1, len(wps)):
            assert reached[2 + k] == pytest.approx(model.depart_s[k], abs=0.35), (hold, k)


def test_ardupilot_streams_positions_only_when_asked_px4_unasked() -> None:
    with StubFleet(FleetConfig(vehicles=1, profile="ardupilot", no_space_s=0.0, speedup=10.0)) as ap, \
            StubFleet(FleetConfig(vehicles=1, profile="px4", speedup=10.0, sysid_base=7)) as px, Gcs() as gcs:
        gcs.hello(ap.addresses[0], ap.sysids[0])
        gcs.hello(px.addresses[0], px.sysids[0])
        gcs.drain(1.5)
        got = {m.get_srcSystem() for m in gcs.log if m.get_type() == "GLOBAL_POSITION_INT"}
        assert ap.sysids[0] not in got and px.sysids[0] in got  # ArduPilot: MAVn_POSITION = 0
        ack = gcs.command(ap.addresses[0], ap.sysids[0], 511, 33.0, 100_000.0)  # every 0.1 s of its clock
        assert ack is not None and ack.result == 0
        gcs.log.clear()
        gcs.drain(1.0)
        stamps = [m.time_boot_ms for m in gcs.log
                  if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == ap.sysids[0]]
        assert len(stamps) >= 20  # 10 Hz of simulated time at 10x, loosely (the stub ticks every 20 ms)
        gaps = np.diff(stamps)
        assert np.median(gaps) == pytest.approx(200.0, abs=100.0)  # one per 20 ms tick on the ground = 0.2 s
        ack = gcs.command(ap.addresses[0], ap.sysids[0], 511, 33.0, -1.0)  # stop it
        assert ack is not None and ack.result == 0
        gcs.drain(0.3)
        gcs.log.clear()
        gcs.drain(0.6)
        assert not [m for m in gcs.log if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == ap.sysids[0]]
        assert gcs.command(ap.addresses[0], ap.sysids[0], 511, 999.0, 100_000.0).result == 3  # not a message it has
