"""The paper's three methods on a tiny synthetic world: shapes, honesty of status, the update rule, w_delta."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from paper_fixtures import LIMITS, reference, tiny_city, tiny_inputs

from gcs_planner.planning.method import IterationInfo
from gcs_planner.planning.paper import (
    ENHANCED,
    ENHANCED_PROSE,
    ORIGINAL,
    SCS,
    PaperInputs,
    run_paper_method,
    update_radius,
)
from gcs_planner.planning.paper.model import HeightMap
from gcs_planner.planning.paper.subproblem import Layout, build_subproblem, separation_pairs

METHODS = [ENHANCED, ORIGINAL, SCS]


@pytest.mark.parametrize("settings", METHODS, ids=lambda s: s.name)
def test_each_method_returns_pad_to_pad_trajectories(settings):
    inputs = tiny_inputs(3)
    seen: list[IterationInfo] = []
    result = run_paper_method(inputs, settings, progress=seen.append)
    assert result.status in {"converged", "max_iterations", "infeasible", "solver_failed"}
    assert result.status == "converged", result.reason
    assert len(result.drones) == 3
    assert result.iterations == len(result.iteration_times_s) == len(seen) >= 1
    assert all(t > 0 for t in result.iteration_times_s)
    for ref, d in zip(inputs.references, result.drones, strict=True):
        assert d.id == ref.id and d.pad_m == ref.pad_m
        assert len(d.waypoints_m) == len(ref.waypoints_m)
        assert d.presets_m == ref.presets_m
        assert d.waypoints_m[0] == (*ref.pad_m, 0.0) and d.waypoints_m[-1] == (*ref.pad_m, 0.0)
        # the climb top and the descent start stay above the pad (pad waypoints are fixed)
        assert d.waypoints_m[1] == ref.waypoints_m[1] and d.waypoints_m[-2] == ref.waypoints_m[-2]
        w = np.asarray(d.waypoints_m)
        t = np.asarray(d.times_s)
        assert t[0] == 0.0 and np.all(np.diff(t) >= 0)
        seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
        dt = np.diff(t)
        assert np.all(seg <= inputs.speed_mps * dt)
        assert np.all(np.where(dt > 0, seg / np.where(dt > 0, dt, 1.0), 0.0) <= inputs.speed_mps)
        assert math.isclose(t[-1], seg.sum() / inputs.speed_mps, rel_tol=1e-9)
        for p, pre in zip(w[2:-2], d.presets_m[2:-2], strict=True):
            assert LIMITS.altitude_min_m - 1e-3 <= p[2] <= LIMITS.altitude_max_m + 1e-3
            assert abs(p[0] - pre[0]) <= LIMITS.deviation_m + 1e-3 and abs(p[1] - pre[1]) <= LIMITS.deviation_m + 1e-3
            assert -1e-3 <= p[0] <= 11 + 1e-3 and -1e-3 <= p[1] <= 11 + 1e-3  # paper box 0..S-1
    assert result.extra["violation_m"][-1] <= settings.eps_m


def test_update_rule_follows_the_equations_not_the_prose():
    s = ENHANCED
    assert update_radius(4.0, s.eps_m * 2, s) == pytest.approx(4.0 * s.c2)  # violated -> grow
    assert update_radius(4.0, s.eps_m, s) == pytest.approx(4.0 * s.c1)      # l <= eps -> shrink
    assert update_radius(4.0, 0.0, s) == pytest.approx(4.0 * s.c1)
    assert s.c2 > 1 > s.c1 > 0
    assert update_radius(4.0, 10.0, ORIGINAL) == 4.0 and update_radius(4.0, 0.0, ORIGINAL) == 4.0
    assert update_radius(4.0, 10.0, SCS) == 4.0
    # the prose variant (comparison only) is the mirror image
    assert update_radius(4.0, s.eps_m * 2, ENHANCED_PROSE) == pytest.approx(4.0 * s.c1)
    assert update_radius(4.0, 0.0, ENHANCED_PROSE) == pytest.approx(4.0 * s.c2)


def test_enhanced_run_applies_the_update_rule_each_iteration():
    # The middle preset sits 1.5 cells west of the 30 m tower, where the central-difference gradient is 0: the
    # straightening step moves it onto the tower below its roof + d_safe, so l(X) > eps and the radius must grow.
    refs = (reference(0, (15.0, 3.0), [(10.5, 0.5, 22.0), (5.5, 3.0, 22.0), (10.5, 5.5, 22.0)], cruise_m=22.0),)
    inputs = dataclasses.replace(tiny_inputs(1), references=refs)
    settings = dataclasses.replace(ENHANCED, max_iterations=8)
    result = run_paper_method(inputs, settings)
    radii, viol = result.extra["radius_m"], result.extra["violation_m"]
    assert radii[0] == settings.radius0_m
    assert viol[0] > settings.eps_m and any(v <= settings.eps_m for v in viol), viol  # both branches exercised
    for q in range(len(radii) - 1):
        assert radii[q + 1] == pytest.approx(update_radius(radii[q], viol[q], settings))
    assert result.status == "max_iterations"  # it oscillates on the piecewise-constant height map, as measured
    assert "last violation" in result.reason and "radius" in result.reason


def test_w_delta_changes_nothing():
    inputs = tiny_inputs(3)
    a = run_paper_method(inputs, dataclasses.replace(ENHANCED, w_delta=0.0))
    b = run_paper_method(inputs, dataclasses.replace(ENHANCED, w_delta=100.0))
    assert a.iterations == b.iterations
    for da, db in zip(a.drones, b.drones, strict=True):
        np.testing.assert_allclose(da.as_array(), db.as_array(), rtol=0, atol=1e-9)


def test_infeasible_subproblem_is_reported_not_raised():
    # A preset straight over a 48 m building: z >= 48 + 5 > 50 at every point of its deviation box.
    h = tiny_city()
    h[3:10, 3:10] = 48.0
    refs = (reference(0, (-4.0, 2.0), [(6.0, 6.0, 40.0)]),)
    inputs = dataclasses.replace(tiny_inputs(1), heights_m=h, references=refs)
    for settings in METHODS:
        result = run_paper_method(inputs, settings)
        assert result.status == "infeasible", (settings.name, result.status, result.reason)
        assert result.iterations == 1 and "subproblem 1" in result.reason
        assert "cause: drone 0 waypoint 2: the linearised roof row (roof 48.0 m" in result.reason
        top = "50.00" if settings.trust_region == "none" else "45.00"  # band, or reference 40 m + radius 5 m
        assert f"needs z >= 53.00 m but its bounds (band, trust region) allow z <= {top} m" in result.reason
        assert result.drones[0].waypoints_m == refs[0].waypoints_m  # the last iterate (the reference)


def test_separation_is_restored_by_the_linearised_half_space():
    refs = (reference(0, (-4.0, 2.0), [(4.0, 4.0, 30.0), (5.0, 1.0, 30.0)]),
            reference(1, (-4.0, 9.0), [(4.0, 6.0, 30.0), (5.0, 10.0, 30.0)]))
    inputs = dataclasses.replace(tiny_inputs(2), references=refs)
    for settings in (ORIGINAL, ENHANCED):
        result = run_paper_method(inputs, settings)
        assert result.status == "converged", result.reason
        w0, w1 = result.drones[0].as_array(), result.drones[1].as_array()
        assert np.linalg.norm(w0[2] - w1[2]) >= LIMITS.separation_m - 1e-4


def test_height_map_gradient_is_central_difference_on_cells():
    h = np.zeros((6, 6))
    h[3, 1] = 20.0   # one tower at x in [3, 4), y in [1, 2)
    hm = HeightMap.from_heights(h, 2.0)  # 2 m cells: the tower covers x 6..8, y 2..4
    assert hm.height(np.array([7.0]), np.array([3.0]))[0] == 20.0
    assert hm.height(np.array([3.0]), np.array([7.0]))[0] == 0.0   # the transposed point is a street
    assert hm.height(np.array([-5.0]), np.array([3.0]))[0] == 0.0  # outside the city
    gx, gy = hm.gradient(np.array([5.0, 9.0, 7.0, 7.0]), np.array([3.0, 3.0, 3.0, 5.0]))
    np.testing.assert_allclose(gx, [20.0 / 4.0, -20.0 / 4.0, 0.0, 0.0])  # west and east neighbours see the wall
    np.testing.assert_allclose(gy, [0.0, 0.0, 0.0, -20.0 / 4.0])          # north neighbour
    near = hm.near_building(np.array([7.0, 7.0, 11.0]), np.array([3.0, 9.0, 3.0]), 3.5)
    assert near.tolist() == [True, False, True]


def test_subproblem_solution_satisfies_the_taylor_roof_constraint_and_trust_region():
    inputs = tiny_inputs(2)
    layout = Layout.from_inputs(inputs)
    hm = HeightMap.from_heights(inputs.heights_m, inputs.cell_m)
    pairs = separation_pairs(layout)
    ref = np.concatenate([r.as_array() for r in inputs.references])
    problem, x, size = build_subproblem(inputs, layout, hm, pairs, ref, 2.0, ORIGINAL)
    problem.solve(solver="CLARABEL")
    assert problem.status == "optimal"
    new = x.value
    free = ~layout.fixed
    h = hm.height(ref[free, 0], ref[free, 1])
    gx, gy = hm.gradient(ref[free, 0], ref[free, 1])
    lin = h + gx * (new[free, 0] - ref[free, 0]) + gy * (new[free, 1] - ref[free, 1]) + LIMITS.clearance_m
    assert np.all(new[free, 2] >= lin - 1e-6)
    assert np.all(np.linalg.norm(new[free] - ref[free], axis=1) <= 2.0 + 1e-6)
    assert size.roof == int(free.sum())


def test_filtering_drops_far_constraints_only_in_enhanced():
    inputs = tiny_inputs(3)
    enhanced = run_paper_method(inputs, ENHANCED)
    original = run_paper_method(inputs, ORIGINAL)
    assert enhanced.extra["roof_constraints"][0] < original.extra["roof_constraints"][0]
    assert enhanced.extra["separation_constraints"][0] < original.extra["separation_constraints"][0]
    assert len(set(original.extra["roof_constraints"])) == 1  # no filtering: every free waypoint, every time


def test_paper_inputs_refuse_an_empty_fleet():
    from gcs_planner.errors import PlanningError

    with pytest.raises(PlanningError, match="no drones"):
        PaperInputs(heights_m=tiny_city(), cell_m=1.0, limits=LIMITS, area_m=((-1.0, -1.0), (13.0, 13.0)),
                    speed_mps=5.0, references=())


def test_times_never_exceed_speed_even_on_near_duplicate_waypoints():
    from gcs_planner.planning.paper.loop import _trajectories

    inputs = tiny_inputs(1)
    layout = Layout.from_inputs(inputs)
    x = inputs.references[0].as_array().copy()
    x[3] = x[2] + np.array([3e-8, -2e-8, 1e-8])  # a solver's near-duplicate waypoint, late in the flight
    x[4] = x[3] + np.array([1e-9, 0.0, 0.0])
    (d,) = _trajectories(inputs, layout, x)
    w, t = d.as_array(), np.asarray(d.times_s)
    seg, dt = np.linalg.norm(np.diff(w, axis=0), axis=1), np.diff(t)
    assert np.all(dt[seg > 0] > 0)
    assert np.all(seg[seg > 0] / dt[seg > 0] <= inputs.speed_mps)


def test_soft_term_is_in_the_objective_but_only_as_a_constant():
    inputs = tiny_inputs(2)
    layout = Layout.from_inputs(inputs)
    hm = HeightMap.from_heights(inputs.heights_m, inputs.cell_m)
    pairs = separation_pairs(layout)
    ref = np.concatenate([r.as_array() for r in inputs.references])
    values, solutions = [], []
    for w in (0.0, 100.0):
        problem, x, _ = build_subproblem(inputs, layout, hm, pairs, ref, 3.0, dataclasses.replace(ENHANCED, w_delta=w))
        problem.solve(solver="CLARABEL")
        values.append(problem.value)
        solutions.append(x.value)
    assert values[1] - values[0] == pytest.approx(100.0 * 3.0 ** ENHANCED.p, rel=1e-6)
    np.testing.assert_allclose(solutions[0], solutions[1], rtol=0, atol=1e-9)


def test_method_settings_are_the_documented_ones():
    assert (ENHANCED.trust_region, ENHANCED.filtering, ENHANCED.solver, ENHANCED.soft_term) == \
        ("adaptive", True, "CLARABEL", True)
    assert (ORIGINAL.trust_region, ORIGINAL.filtering, ORIGINAL.solver) == ("static", False, "CLARABEL")
    assert (SCS.trust_region, SCS.filtering, SCS.solver) == ("none", False, "SCS")
    result = run_paper_method(tiny_inputs(1), SCS)
    assert result.extra["solver"] == "SCS" and all(math.isnan(r) for r in result.extra["radius_m"])
    assert result.extra["settings"]["rule"] == "equations"


def test_infeasible_separation_is_diagnosed():
    # Same waypoint index 2 m apart, trust radius 0.5 m: the half-space needs 3 m more than both can move.
    refs = (reference(0, (-4.0, 2.0), [(4.0, 4.0, 30.0), (5.0, 1.0, 30.0)]),
            reference(1, (-4.0, 9.0), [(4.0, 6.0, 30.0), (5.0, 10.0, 30.0)]))
    inputs = dataclasses.replace(tiny_inputs(2), references=refs)
    result = run_paper_method(inputs, dataclasses.replace(ENHANCED, radius0_m=0.5))
    assert result.status == "infeasible"
    assert "cause: drone 0 waypoint 2 and drone 1 waypoint 2: the linearised separation row" in result.reason
    assert "at most 3.00 m" in result.reason
