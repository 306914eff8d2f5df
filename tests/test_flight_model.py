"""The modelled motion of a mission (gcs_planner.flight): S-curve legs, blended corners, the calibration against
ArduCopter SITL, the fit of a plan to it, and the figures of a flown track against the model (all pure)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs_planner.flight.fit import check_flight, modelled_flights
from gcs_planner.flight.observed import Track, compare, min_separation
from gcs_planner.flight.params import ARDUCOPTER, from_vehicle_params, motion_differences
from gcs_planner.flight.path import thin_path
from gcs_planner.flight.scurve import leg_profile
from gcs_planner.flight.wpnav import MissionPath, ModelledFlight, thin
from gcs_planner.planning.trajectories import plan_from_json

DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize("length", [0.3, 1.5, 7.5, 40.0, 200.0])
def test_leg_profile_goes_rest_to_rest_within_its_caps(length: float) -> None:
    p = leg_profile(length, 5.0, 2.5, 1.0, 0.15)
    t = np.linspace(0.0, p.duration_s, 4001)
    s, v, a = p.at(t)
    assert s[0] == 0.0 and s[-1] == pytest.approx(length, abs=1e-9)
    assert abs(v[-1]) < 1e-9 and abs(a[-1]) < 1e-9 and np.all(np.diff(s) >= -1e-12)
    assert v.max() <= 5.0 + 1e-9 and np.abs(a).max() <= 2.5 + 1e-9
    assert np.allclose(np.gradient(s, t), v, atol=1e-3 * max(1.0, v.max()))
    if length < 20.0:  # too short to reach 5 m/s: speeds up over half of it, slows down over the other half
        assert p.cruise_mps < 5.0 and p.cruise_s == pytest.approx(0.0, abs=1e-9)
        assert float(p.at(p.duration_s / 2)[0]) == pytest.approx(length / 2, rel=1e-6)
    else:
        assert p.cruise_mps == 5.0


def test_a_long_leg_costs_its_speed_up_and_slow_down() -> None:
    """0 -> 5 m/s at jerk 1 m/s^3 (accel cap 2.5 m/s^2 not reached: A = 2.16) takes 4.62 s over 11.56 m."""
    p = leg_profile(40.0, 5.0, 2.5, 1.0, 0.15)
    assert p.accel_end_s == pytest.approx(4.625, abs=0.01)
    assert p.duration_s == pytest.approx(40.0 / 5.0 + 4.625, abs=0.01)


def _path(wps: list[tuple[float, float, float]], holds: list[float] | None = None, takeoff: float = 20.0,
          speed: float = 5.0) -> MissionPath:
    return MissionPath((0.0, 0.0), takeoff, tuple(wps), tuple(holds or [0.0] * len(wps)), speed)


def test_collinear_waypoints_are_flown_through_at_speed() -> None:
    """Three 30 m legs on one line: the navigator overlaps each slow-down with the next speed-up, so the vehicle
    keeps (nearly: the blend starts blend_delay_s late) its speed through the waypoints instead of stopping at
    each (a stop would cost 4.6 s each)."""
    wps = [(0.0, 0.0, 21.0), (30.0, 0.0, 21.0), (60.0, 0.0, 21.0), (90.0, 0.0, 21.0), (90.0, 0.0, 21.0)]
    fl = ModelledFlight(_path(wps, [2.0, 0, 0, 0, 0]), ARDUCOPTER)
    t = np.arange(fl.depart_s[0] + 6.0, fl.reach_s[3] - 6.0, 0.05)
    pts = fl.positions(t)
    speed = np.linalg.norm(np.diff(pts, axis=0), axis=1) / 0.05
    assert speed.min() > 4.5 and speed.max() <= 5.0 + 1e-6
    assert fl.reach_s[3] - fl.depart_s[0] == pytest.approx(90.0 / 5.0 + 4.625 + 2 * ARDUCOPTER.blend_delay_s, abs=0.5)


def test_a_sharp_corner_is_cut_within_the_waypoint_radius() -> None:
    wps = [(0.0, 0.0, 21.0), (40.0, 0.0, 21.0), (40.0, 40.0, 21.0), (40.0, 40.0, 21.0)]
    fl = ModelledFlight(_path(wps, [1.0, 0, 0, 0]), ARDUCOPTER)
    t = np.arange(fl.depart_s[0], fl.reach_s[2], 0.02)
    pts = fl.positions(t)
    corner = np.array([40.0, 0.0, 21.0])
    closest = float(np.linalg.norm(pts - corner, axis=1).min())
    assert 0.3 < closest < ARDUCOPTER.radius_m  # cut, but not by more than WPNAV_RADIUS
    mid = fl.positions([fl.reach_s[1]])[0]
    assert np.linalg.norm(mid - corner) < ARDUCOPTER.radius_m  # reached at the middle of the turn
    assert np.all(pts[:, 0] <= 40.0 + 1e-6) and np.all(pts[:, 1] >= -1e-6)  # inside the corner


def test_take_off_and_landing_follow_the_parameters() -> None:
    p = ARDUCOPTER
    fl = ModelledFlight(_path([(0.0, 0.0, 21.0), (0.0, 0.0, 30.0)], [1.0, 0.0], takeoff=20.0), p)
    early = fl.positions([0.0, p.takeoff_delay_s - 0.01])
    assert np.allclose(early[:, 2], 0.0)
    climb = leg_profile(20.0, p.speed_up_mps, p.accel_z_mps2, p.jerk_z_mps3, p.rise_s)
    assert fl.takeoff_done_s == pytest.approx(p.takeoff_delay_s + climb.duration_s + p.takeoff_settle_s)
    high = 30.0 - p.land_alt_low_m
    expected = high / p.speed_down_mps + p.land_alt_low_m / p.land_speed_mps + p.land_extra_s
    assert fl.touchdown_s - fl.land_start_s == pytest.approx(expected)
    assert fl.disarm_s - fl.touchdown_s == pytest.approx(p.disarm_delay_s)
    assert fl.positions([fl.touchdown_s + 0.01])[0][2] == 0.0


def test_model_meets_arducopter_sitl_per_waypoint() -> None:
    """The model against ArduCopter 4.7 SITL's own MISSION_ITEM_REACHED times of two designed missions
    (tests/data/arducopter-mission-reached.json), from the take-off's report: every waypoint within 1.2 s, on
    average within 0.6 s. The worst is the mission whose first leg needs a 90 degree yaw (WP_YAW_BEHAVIOR 2,
    not modelled): the model is 0.8 s early after that leg and stays so."""
    data = json.loads((DATA / "arducopter-mission-reached.json").read_text())
    errors = []
    for m in data["missions"]:
        wps = [tuple(w[:3]) for w in m["waypoints"]]
        fl = ModelledFlight(_path(wps, [w[3] for w in m["waypoints"]], m["takeoff_alt_m"], m["cruise_mps"]),
                            ARDUCOPTER)
        errors += [abs(fl.depart_s[k] - fl.takeoff_done_s - measured) for k, measured in enumerate(m["reached_s"])]
    assert max(errors) < 1.2 and sum(errors) / len(errors) < 0.6, errors


def _leaves(times: np.ndarray, pts: np.ndarray, after_s: float, w0: np.ndarray, w1: np.ndarray) -> float:
    """When a track is first 1 m from the sync waypoint w0 after after_s and 1 m closer to the next one w1 (a
    vehicle wandering 1.6 m while it holds, as PX4 SITL's did, has not left)."""
    away = (times > after_s) & (np.linalg.norm(pts - w0, axis=1) > 1.0) & \
        (np.linalg.norm(pts - w1, axis=1) < np.linalg.norm(w1 - w0) - 1.0)
    return float(times[np.flatnonzero(away)[0]])


def _px4_errors() -> tuple[list[float], list[float]]:
    """(sync departure errors, later waypoint pass errors) in s, PX4 SITL minus the PX4 model, over every vehicle
    of every recorded flight (tests/data/px4-sitl-flown.json)."""
    from gcs_planner.flight.observed import _pass_time
    from gcs_planner.flight.params import PX4

    data = json.loads((DATA / "px4-sitl-flown.json").read_text())
    departs, passes = [], []
    for run in data["runs"]:
        for v in run["vehicles"]:
            path = MissionPath(tuple(v["pad_m"]), v["takeoff_alt_m"], tuple(map(tuple, v["waypoints_m"])),
                               tuple(v["holds_s"]), v["cruise_mps"])
            fl = ModelledFlight(path, PX4)
            track = np.asarray(v["track"])
            t, p = track[:, 0], track[:, 1:]
            mt, mp = fl.samples(0.05)
            w0, w1 = np.asarray(path.waypoints_m[0]), np.asarray(path.waypoints_m[1])
            departs.append(_leaves(t, p, 10.0, w0, w1) - _leaves(mt, mp, fl.reach_s[0], w0, w1))
            for k in range(1, len(path.waypoints_m)):
                w = np.asarray(path.waypoints_m[k])
                want = _pass_time(mt, mp, w, fl.reach_s[k], window_s=5.0)
                got = _pass_time(t, p, w, fl.reach_s[k], window_s=15.0)
                assert want is not None and got is not None, (run["run"], v["vehicle"], k)
                passes.append(got[0] - want[0])
    return departs, passes


def test_px4_model_meets_px4_sitl_per_waypoint() -> None:
    """The PX4 model (params.PX4: the wpnav navigator with constants fitted on PX4 SITL) against PX4 SITL's own
    tracks (tests/data/px4-sitl-flown.json: seven flights of paper-5's five vehicles, one port each or the shared
    link, and one of paper-10's ten): every vehicle leaves its sync waypoint within 1.9 s of the model, and passes
    every later waypoint within 5.3 s (rms 1.43 s). Not better: PX4's navigator (corner speeds from the turn's
    angle) is fitted, not modelled, and the same mission flown twice differs by up to ~2 s. That is why PX4
    schedules are fitted to tolerate 8 s of relative timing error (fit.TIMING_TOLERANCE_S) and flights paced."""
    departs, passes = _px4_errors()
    assert len(departs) == 45 and len(passes) > 500
    assert max(abs(e) for e in departs) < 2.0, departs
    assert max(abs(e) for e in passes) < 5.5
    assert math.sqrt(sum(e * e for e in passes) / len(passes)) < 1.5


def test_vehicle_parameters_change_the_model_and_are_compared() -> None:
    slow = from_vehicle_params({"WPNAV_ACCEL": 100.0, "WPNAV_SPEED_UP": 150.0, "WPNAV_ACCEL_C": 0.0})
    assert slow.accel_mps2 == 1.0 and slow.speed_up_mps == 1.5 and slow.corner_accel_mps2 == 2.0
    diffs = motion_differences(ARDUCOPTER, slow)
    assert any(d.startswith("accel_mps2") for d in diffs) and any(d.startswith("speed_up_mps") for d in diffs)
    assert motion_differences(ARDUCOPTER, replace(ARDUCOPTER, takeoff_delay_s=9.0)) == []  # calibration only
    path = _path([(0.0, 0.0, 21.0), (40.0, 0.0, 21.0), (40.0, 0.0, 21.0)], [1.0, 0.0, 0.0])
    assert ModelledFlight(path, slow).disarm_s > ModelledFlight(path, ARDUCOPTER).disarm_s + 2.0


def test_thin_path_keeps_ends_and_forced_points_within_tolerance() -> None:
    x = np.linspace(0.0, 30.0, 31)
    pts = np.column_stack([x, 0.05 * np.sin(x), np.full_like(x, 20.0)])
    keep = thin_path(pts, 0.1, keep=[7])
    assert keep[0] == 0 and keep[-1] == 30 and 7 in keep and len(keep) <= 4
    for a, b in zip(keep, keep[1:], strict=False):
        seg = pts[b] - pts[a]
        for p in pts[a + 1:b]:
            s = np.clip((p - pts[a]) @ seg / (seg @ seg), 0, 1)
            assert np.linalg.norm(pts[a] + s * seg - p) <= 0.1 + 1e-9


def _lerp_error(t: np.ndarray, pts: np.ndarray, keep: np.ndarray) -> float:
    """Largest distance of any sample from the interpolation in time between the kept ones."""
    at = np.stack([np.interp(t, t[keep], pts[keep, k]) for k in range(3)], axis=1)
    return float(np.linalg.norm(at - pts, axis=1).max())


def test_thin_keeps_every_sample_within_tolerance_and_few_of_them() -> None:
    """A hold, a climb, a wiggle and a long cruise: what is dropped stays within tol_m of the interpolation, and
    the stretches that are straight in time (the hold, the cruise) keep only their ends."""
    t = np.linspace(0.0, 60.0, 601)
    pts = np.zeros((len(t), 3))
    pts[:, 2] = np.clip(t, 0.0, 10.0) * 2.0  # climb 2 m/s for 10 s, then level
    wiggle = (t > 20.0) & (t < 30.0)
    pts[wiggle, 1] = 0.5 * np.sin(t[wiggle] * 3.0)
    pts[:, 0] = np.where(t > 30.0, (t - 30.0) * 5.0, 0.0)  # cruise 5 m/s from 30 s
    for tol in (0.005, 0.02, 0.2):
        keep = thin(t, pts, tol)
        assert keep[0] == 0 and keep[-1] == len(t) - 1 and np.all(np.diff(keep) > 0)
        assert _lerp_error(t, pts, keep) <= tol + 1e-12
        assert not np.any((t[keep] > 10.5) & (t[keep] < 19.5))  # the hold: no sample kept inside it
        assert not np.any((t[keep] > 30.5) & (t[keep] < 59.5))  # nor inside the cruise
    assert len(thin(t, pts, 0.2)) < len(thin(t, pts, 0.005)) < len(t) / 3
    assert list(thin(t[:2], pts[:2], 0.02)) == [0, 1]


@pytest.fixture(scope="module")
def paper5_plan():  # type: ignore[no-untyped-def]
    from gcs_planner.planning.service import plan_scenario
    from gcs_planner.world.scenario import load_scenario

    return plan_scenario(load_scenario(Path(__file__).parents[1] / "missions" / "paper-5.toml"), "trsco",
                         firmware="ardupilot")


def test_fitted_paper5_flight_is_verified_and_leaves_the_sync_together(paper5_plan) -> None:  # type: ignore[no-untyped-def]
    fl = paper5_plan.flight
    assert fl is not None and fl.verified and not fl.violations
    assert fl.min_separation_m >= paper5_plan.limits.separation_m
    assert fl.min_clearance_m >= paper5_plan.limits.clearance_m
    departs = []
    for d, traj in zip(fl.drones, paper5_plan.drones, strict=True):
        assert all(float(h).is_integer() and h >= 0 for h in d.holds_s) and d.holds_s[0] >= 1.0
        assert len(d.waypoints_m) < len(traj.waypoints_m) / 2  # thinned: long legs
        assert d.capture is not None and 0 < d.capture[0] < d.capture[1] < len(d.waypoints_m)
        assert math.hypot(d.waypoints_m[0][0] - traj.pad_m[0], d.waypoints_m[0][1] - traj.pad_m[1]) < 0.05
        assert list(d.reach_s) == sorted(d.reach_s) and d.land_start_s < d.touchdown_s < d.disarm_s
        departs.append(d.reach_s[0] + d.holds_s[0])
    # the fleet leaves its sync waypoints within a few whole seconds of one another (extra waits keep it apart)
    assert max(departs) - min(departs) < 12.0
    assert check_flight(paper5_plan).ok
    # the stored tracks are the ones verified: within 2 cm of the model, and their own separation is the verdict's
    from gcs_planner.planning.timed import interval_distances

    flights = modelled_flights(paper5_plan)
    for d, model in zip(fl.drones, flights, strict=True):
        t, p = np.asarray(d.track_times_s), np.asarray(d.track_m)
        dense_t, dense_p = model.samples(0.1)
        at = np.stack([np.interp(dense_t, t, p[:, k]) for k in range(3)], axis=1)
        assert float(np.linalg.norm(at - dense_p, axis=1).max()) <= 0.02 + 1e-9
    closest = min(float(interval_distances(np.asarray(a.track_times_s), np.asarray(a.track_m),
                                           np.asarray(b.track_times_s), np.asarray(b.track_m))[1].min())
                  for k, a in enumerate(fl.drones) for b in fl.drones[k + 1:])
    assert closest == pytest.approx(fl.min_separation_m, abs=1e-6)
    # the stored file carries it: read back, the missions model and verify the same
    again = plan_from_json(json.loads(json.dumps(paper5_plan.to_json())))
    assert again.flight == paper5_plan.flight or again.flight.to_json() == paper5_plan.flight.to_json()
    assert check_flight(again).ok


def test_a_tampered_stored_flight_fails_its_check(paper5_plan) -> None:  # type: ignore[no-untyped-def]
    """The stored verdict is only a claim: a mission edited into a building is caught when it is modelled again."""
    fl = paper5_plan.flight
    d = fl.drones[0]
    h = np.asarray(paper5_plan.heights_m)
    i, j = np.unravel_index(int(np.argmax(h)), h.shape)  # the tallest building's cell
    inside = ((i + 0.5) * paper5_plan.cell_m, (j + 0.5) * paper5_plan.cell_m, float(h[i, j]) - 1.0)
    wps = (*d.waypoints_m[:2], inside, *d.waypoints_m[2:])
    bad = replace(d, waypoints_m=wps, holds_s=(*d.holds_s[:2], 0.0, *d.holds_s[2:]),
                  reach_s=(*d.reach_s[:2], d.reach_s[2], *d.reach_s[2:]))
    tampered = replace(paper5_plan, flight=replace(fl, drones=(bad, *fl.drones[1:])))
    report = check_flight(tampered)
    assert not report.ok and any(v.drone_id == d.id and v.kind in ("clearance", "band") for v in report.violations)


def test_observed_figures_of_a_late_and_offset_track(paper5_plan) -> None:  # type: ignore[no-untyped-def]
    """A track that flies the model 1.5 s late: every waypoint 1.5 s late, the fleet's common lateness 1.5 s and
    nobody spreading from it, on track; one 0.2 m higher instead: 0.2 m deviation, on time."""
    flights = {d.id: d for d in paper5_plan.flight.drones}
    modelled = {d.id: fl.samples(0.1) for d, fl in zip(paper5_plan.drones, modelled_flights(paper5_plan),
                                                       strict=True)}
    pads = {d.id: d.pad_m for d in paper5_plan.drones}
    late_tracks = {vid: Track(t + 1.5, p) for vid, (t, p) in modelled.items()}
    fig = compare(flights, modelled, late_tracks, pads, {vid: flights[vid].disarm_s + 1.5 for vid in flights})
    for v in fig.vehicles:
        late = [x for x in v.lateness_s if x is not None]
        assert len(late) == len(flights[v.vehicle_id].waypoints_m) - 1
        assert all(x == pytest.approx(1.5, abs=1e-6) for x in late)
        assert v.deviation_max_m < 1e-6 and v.landing_offset_m == pytest.approx(0.0, abs=1e-6)
    assert fig.common_lateness_s == pytest.approx(1.5, abs=1e-6) and fig.max_spread_s < 1e-6
    assert fig.flight_time_s == pytest.approx(paper5_plan.flight.duration_s + 1.5)
    high_tracks = {vid: Track(t, p + np.array([0.0, 0.0, 0.2])) for vid, (t, p) in modelled.items()}
    fig = compare(flights, modelled, high_tracks, pads, {})
    assert all(v.deviation_max_m == pytest.approx(0.2, abs=1e-3) for v in fig.vehicles)
    assert abs(fig.common_lateness_s) < 0.3 and fig.flight_time_s is None  # no disarm times given
    sep = min_separation({k: Track(t, p) for k, (t, p) in modelled.items()})
    assert sep is not None and sep[0] == pytest.approx(paper5_plan.flight.min_separation_m, abs=0.05)


def test_observed_passes_are_looked_for_where_an_early_fleet_is() -> None:
    """A PX4 fleet released early from its sync runs early as a whole. Paper-10's vehicle 5 comes back within
    0.4 m of one of its waypoints ~11 s later: with the whole fleet 6 s early, that later pass is nearer the
    modelled time than the real one, and was taken for it (a 10 s "spread", as on PX4 SITL). Passes are looked
    for around the modelled time shifted by the fleet's common lateness: every vehicle 6 s early, none apart."""
    from gcs_planner.planning.service import plan_scenario
    from gcs_planner.world.scenario import load_scenario

    plan = plan_scenario(load_scenario(Path(__file__).parents[1] / "missions" / "paper-10.toml"), "trsco",
                         firmware="px4")
    assert plan.flight is not None
    flights = {d.id: d for d in plan.flight.drones}
    modelled = {d.id: fl.samples(0.1) for d, fl in zip(plan.drones, modelled_flights(plan), strict=True)}
    pads = {d.id: d.pad_m for d in plan.drones}
    early = {vid: Track(t - 6.0, p) for vid, (t, p) in modelled.items()}
    fig = compare(flights, modelled, early, pads, {})
    assert fig.common_lateness_s == pytest.approx(-6.0, abs=1e-6) and fig.max_spread_s < 1e-6


def test_verify_command_checks_the_flown_missions_too(paper5_plan, tmp_path: Path,  # type: ignore[no-untyped-def]
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from gcs_planner.cli.main import main
    from gcs_planner.planning.trajectories import write_plan

    write_plan(tmp_path / "trajectories.json", paper5_plan)
    assert main(["verify", str(tmp_path)]) == 0
    assert "flown as ardupilot missions" in capsys.readouterr().out
    fl = paper5_plan.flight
    d = fl.drones[1]
    low = tuple((x, y, 5.0) if 0 < k < len(d.waypoints_m) - 1 else (x, y, z)
                for k, (x, y, z) in enumerate(d.waypoints_m))  # below the band, over the rooftops
    write_plan(tmp_path / "trajectories.json",
               replace(paper5_plan, flight=replace(fl, drones=(fl.drones[0], replace(d, waypoints_m=low),
                                                              *fl.drones[2:]))))
    assert main(["verify", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "FAILED" in out and f"drone {d.id}" in out


def test_deviation_with_pruned_segments_is_the_exact_distance(paper5_plan) -> None:  # type: ignore[no-untyped-def]
    """The figures' track-to-model distance prunes segments by a same-time bound: it must equal the distance to
    every segment, for tracks that are late, off to the side and noisy (the bound is then loose)."""
    from gcs_planner.flight.observed import _same_time_distance, distance_to_polyline

    rng = np.random.default_rng(7)
    for fl in modelled_flights(paper5_plan):
        mt, mp = fl.samples(0.1)
        for late_s, off_m in ((0.0, 0.0), (3.0, 0.0), (-2.0, 1.5), (12.0, 4.0)):
            tt = np.sort(rng.uniform(-5.0, mt[-1] + 5.0, 900))
            tp = np.stack([np.interp(tt - late_s, mt, mp[:, k]) for k in range(3)], axis=1)
            tp = tp + np.array([off_m, 0.0, 0.0]) + rng.normal(0.0, 0.2, tp.shape)
            exact = distance_to_polyline(tp, mp)
            pruned = distance_to_polyline(tp, mp, _same_time_distance(tt, tp, mt, mp))
            assert np.array_equal(exact, pruned)


def test_two_speed_climb_is_slow_near_the_ground_then_fast_and_ends_at_rest() -> None:
    from gcs_planner.flight.wpnav import TwoSpeedClimb

    for height in (0.5, 5.0, 11.6, 20.1, 37.8):
        c = TwoSpeedClimb(height, 1.5, 11.6, 2.77, 1.64)
        t = np.linspace(0.0, c.duration_s, 2001)
        s, v, _ = c.at(t)
        assert s[0] == 0.0 and s[-1] == pytest.approx(height, abs=1e-9) and v[-1] == pytest.approx(0.0, abs=1e-9)
        assert np.all(np.diff(s) >= -1e-12) and np.all(v <= 2.77 + 1e-9)
        assert np.all(v[s < 11.0] <= 1.5 + 1e-9)  # MPC_TKO_SPEED near the ground
        assert np.allclose(np.gradient(s, t), v, atol=0.02)
    assert TwoSpeedClimb(37.8, 1.5, 11.6, 2.77, 1.64).at(15.0)[1] > 2.0  # fast once clear of it
    # the take-off of a 20 m climb: slower than a 2.77 m/s climb all the way, faster than 1.5 m/s all the way
    two = TwoSpeedClimb(20.1, 1.5, 11.6, 2.77, 1.64).duration_s
    fast = TwoSpeedClimb(20.1, 2.77, 0.01, 2.77, 1.64).duration_s  # 2.77 m/s all the way
    assert fast < two < TwoSpeedClimb(20.1, 1.5, 30.0, 2.77, 1.64).duration_s
    assert TwoSpeedClimb(20.1, 2.0, 0.01, 3.0, 1.64).at(TwoSpeedClimb(20.1, 2.0, 0.01, 3.0, 1.64).duration_s)[0] \
        == pytest.approx(20.1)  # a slow part shorter than the speed-up to it


def test_timing_shortfall_finds_crossings_a_few_seconds_apart() -> None:
    """Two drones cross the same point 6 s apart at 2 m/s (8.5 m at the closest): safe on time and if either may
    run 2 s early or late (5.7 m), unsafe if 4 s (2.8 m), and with 1 m of room for the tracks already at 2 s."""
    from gcs_planner.flight.fit import _timing_shortfall
    from gcs_planner.planning.service import plan_scenario
    from gcs_planner.world.scenario import load_scenario

    t = np.linspace(0.0, 40.0, 401)
    a = np.stack([t * 2.0 - 40.0, np.zeros_like(t), np.full_like(t, 30.0)], axis=1)  # along x through 0 at 20 s
    b = np.stack([np.zeros_like(t), (t - 6.0) * 2.0 - 40.0, np.full_like(t, 30.0)], axis=1)  # along y at 26 s
    plan = plan_scenario(load_scenario(Path(__file__).parents[1] / "missions" / "paper-5.toml"), "trsco")
    assert plan.limits.separation_m == 5.0
    tracks = [(t, a), (t, b)]
    assert _timing_shortfall(plan, tracks, 0.0) is None and _timing_shortfall(plan, tracks, 2.0) is None
    hit = _timing_shortfall(plan, tracks, 4.0)
    assert hit is not None and hit[:2] == (0, 1) and 15.0 < hit[2] < 30.0
    assert _timing_shortfall(plan, tracks, 1.0, extra_m=1.0) is None  # 7.1 m >= 5 + 1
    assert _timing_shortfall(plan, tracks, 2.0, extra_m=1.0) is not None  # 5.7 m < 5 + 1


@pytest.mark.parametrize("scenario", ["paper-5", "paper-10"])
def test_px4_fit_closest_approach_does_not_hinge_on_timing(scenario: str) -> None:
    """However much one vehicle of a PX4 plan runs up to STEADY_TIMING_S early or late against another, no pair
    comes more than STEADY_LOSS_M closer than the modelled closest approach, the figure a flight is judged against
    (before the fit's steady phase: 10.9 m against 12.9 m modelled on paper-5, 6.1 m against 9.4 m on paper-10),
    and separation_m still holds under the whole TIMING_TOLERANCE_S."""
    from gcs_planner.flight.fit import STEADY_LOSS_M, STEADY_TIMING_S, TIMING_TOLERANCE_S, _timing_shortfall
    from gcs_planner.planning.service import plan_scenario
    from gcs_planner.world.scenario import load_scenario

    plan = plan_scenario(load_scenario(Path(__file__).parents[1] / "missions" / f"{scenario}.toml"), "trsco",
                         firmware="px4")
    fl = plan.flight
    assert fl is not None and fl.verified
    tracks = [(np.asarray(d.track_times_s), np.asarray(d.track_m)) for d in fl.drones]
    loss_room = fl.min_separation_m - STEADY_LOSS_M - plan.limits.separation_m
    assert _timing_shortfall(plan, tracks, STEADY_TIMING_S["px4"], loss_room) is None
    assert _timing_shortfall(plan, tracks, 2 * STEADY_TIMING_S["px4"], loss_room) is not None  # a real bound
    assert _timing_shortfall(plan, tracks, TIMING_TOLERANCE_S["px4"]) is None
    assert STEADY_TIMING_S["ardupilot"] == 0.0  # ArduCopter keeps the model's schedule within ~1.3 s


def test_px4_missions_command_no_waypoint_inside_the_acceptance_radius() -> None:
    """PX4 switches past a waypoint inside NAV_ACC_RAD of the one before at once, into a corner the model does not
    fly (PX4 SITL: 2-3 s off the model after such legs), so a PX4 plan commands only the waypoints the model flies
    legs to; the modelled flight rebuilt from the stored missions is the one verified, and the camera still runs
    over the whole sweep."""
    from gcs_planner.flight.fit import modelled_flights
    from gcs_planner.flight.params import MOTION
    from gcs_planner.planning.service import plan_scenario
    from gcs_planner.world.scenario import load_scenario

    plan = plan_scenario(load_scenario(Path(__file__).parents[1] / "missions" / "paper-10.toml"), "trsco",
                         firmware="px4")
    fl = plan.flight
    assert fl is not None and fl.verified
    radius = MOTION["px4"].accept_radius_m
    assert radius > 0
    for d, mf in zip(fl.drones, modelled_flights(plan), strict=True):
        w = np.asarray(d.waypoints_m)
        gaps = np.linalg.norm(np.diff(w, axis=0), axis=1)
        assert all(g >= radius or d.holds_s[k + 1] > 0 or k + 1 == len(w) - 1 for k, g in enumerate(gaps))
        t = np.asarray(d.track_times_s)
        assert np.abs(mf.positions(t) - np.asarray(d.track_m)).max() < 1e-9
        assert d.capture is not None and 0 < d.capture[0] < d.capture[1] < len(w)
        assert len(d.reach_s) == len(w)


def test_px4_hold_close_after_a_waypoint_runs_from_when_it_is_current() -> None:
    """PX4 times a hold from the moment the vehicle is within NAV_ACC_RAD of the waypoint, and a waypoint 1.2 m
    after the one before is that close as soon as it is the current one: a 1 s hold there is over before the
    vehicle arrives, and it leaves on its way (measured on PX4 SITL: 2.6 s ahead of a model that flew the leg,
    stopped and held, in all eight flights with such a hold). A hold longer than the leg still stops it, for the
    hold less the leg; ArduCopter (no acceptance radius) stops and holds the whole time."""
    from gcs_planner.flight.params import PX4

    wps = [(0.0, 0.0, 21.0), (20.0, 0.0, 21.0), (21.2, 0.0, 21.0), (21.2, 20.0, 21.0), (21.2, 20.0, 21.0)]
    stop_and_hold = replace(PX4, accept_radius_m=0.0)
    short = ModelledFlight(_path(wps, [2.0, 0.0, 1.0, 0.0, 0.0]), PX4)
    full = ModelledFlight(_path(wps, [2.0, 0.0, 1.0, 0.0, 0.0]), stop_and_hold)
    assert short.depart_s[2] < full.depart_s[2] - 1.5
    assert short.depart_s[2] == pytest.approx(short.reach_s[2], abs=1e-9)  # not stopped: left on the way
    t = np.arange(short.reach_s[1], short.reach_s[3], 0.02)
    speed = np.linalg.norm(np.diff(short.positions(t), axis=0), axis=1) / 0.02
    assert speed.min() > 0.1  # it never stood still on the way
    long = ModelledFlight(_path(wps, [2.0, 0.0, 4.0, 0.0, 0.0]), PX4)
    held = long.depart_s[2] - long.reach_s[2]
    assert 0.5 < held < 4.0 - 0.5
    t = np.arange(long.reach_s[2] + 0.05, long.depart_s[2] - 0.05, 0.05)
    assert np.ptp(long.positions(t), axis=0).max() < 1e-6  # stopped there meanwhile
    ap = ModelledFlight(_path(wps, [2.0, 0.0, 4.0, 0.0, 0.0]), ARDUCOPTER)
    assert ap.depart_s[2] - ap.reach_s[2] == pytest.approx(4.0)


def test_px4_stops_get_a_hold_that_outlasts_a_leg_inside_the_acceptance_radius() -> None:
    """A stop the fit makes (a corner that would cut too close) holds STOP_HOLD_S; for PX4, at a waypoint inside
    the acceptance radius of the one before, it also covers that leg, so the vehicle really stops there. In the
    PX4 plans, every such stop stands still for at least a second."""
    from gcs_planner.flight.fit import STOP_HOLD_S, _stop_hold_s
    from gcs_planner.flight.params import MOTION
    from gcs_planner.flight.wpnav import leg_duration_s
    from gcs_planner.planning.service import plan_scenario
    from gcs_planner.world.scenario import load_scenario

    a, b = np.array([0.0, 0.0, 30.0]), np.array([1.2, 0.0, 30.0])
    assert _stop_hold_s(a, b, 5.0, MOTION["ardupilot"]) == STOP_HOLD_S
    assert _stop_hold_s(a, b + 5.0, 5.0, MOTION["px4"]) == STOP_HOLD_S
    px4 = _stop_hold_s(a, b, 5.0, MOTION["px4"])
    assert px4 >= STOP_HOLD_S + leg_duration_s(a, b, 5.0, MOTION["px4"]) and float(px4).is_integer()
    plan = plan_scenario(load_scenario(Path(__file__).parents[1] / "missions" / "paper-5.toml"), "trsco",
                         firmware="px4")
    assert plan.flight is not None and plan.flight.verified
    seen = 0
    for d, mf in zip(plan.flight.drones, modelled_flights(plan), strict=True):
        for k in range(1, len(d.waypoints_m) - 1):
            if d.holds_s[k] > 0 and math.dist(d.waypoints_m[k], d.waypoints_m[k - 1]) < MOTION["px4"].accept_radius_m:
                seen += 1
                assert d.holds_s[k] > STOP_HOLD_S
                assert mf.depart_s[k] - mf.reach_s[k] >= 1.0 - 1e-6
    assert seen >= 1  # paper-5's vehicle 2 has one


def test_px4_fit_tolerates_its_timing_error() -> None:
    """A PX4 plan's schedule keeps the separation however much a vehicle starts up to 8 s early or late against
    another (the fit's TIMING_TOLERANCE_S), and its missions are the fitted ones."""
    from gcs_planner.flight.fit import TIMING_TOLERANCE_S
    from gcs_planner.planning.service import plan_scenario
    from gcs_planner.world.scenario import load_scenario

    plan = plan_scenario(load_scenario(Path(__file__).parents[1] / "missions" / "paper-5.toml"), "trsco",
                         firmware="px4")
    fl = plan.flight
    assert fl is not None and fl.firmware == "px4" and fl.model == "px4-wpnav-scurve" and fl.verified
    assert fl.start_tolerance_s >= TIMING_TOLERANCE_S["px4"] == 8.0
    assert check_flight(plan).ok
    assert fl.min_separation_m >= plan.limits.separation_m + 3.0  # PX4's margin
