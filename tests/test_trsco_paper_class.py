"""trsco end to end on a paper-class city: verified, coverage kept, path near the reference, method registered."""

from __future__ import annotations

import numpy as np

from gcs_planner.planning.bench import paper_scenario
from gcs_planner.planning.service import plan_scenario_full


def test_paper_class_plan_is_verified_and_keeps_coverage() -> None:
    scen = paper_scenario(5, 1)
    out = plan_scenario_full(scen, "trsco")
    ref = plan_scenario_full(scen, "reference")
    m, mr = out.plan.metrics, ref.plan.metrics
    assert m is not None and mr is not None
    assert m.verified, out.report.violations[:3]
    assert out.result.status in ("converged", "max_iterations", "radius_collapsed")
    assert m.coverage_fraction >= mr.coverage_fraction - 0.02
    assert m.path_length_m <= 1.25 * mr.path_length_m
    assert out.result.iterations >= 1 and len(out.result.iteration_times_s) == out.result.iterations


def test_a_drone_far_over_its_reference_trades_shares_and_the_plan_flies_the_traded_allocation() -> None:
    import math

    from gcs_planner.planning.trsco import TrscoSettings, plan
    from gcs_planner.world.allocation import allocate, reference_length_m
    from gcs_planner.world.world import build_world

    scen = paper_scenario(5, 16)  # the matching sends one drone across the city: 1.63 x its reference
    world = build_world(scen)
    given = allocate(world)

    def worst(result, alloc) -> float:  # type: ignore[no-untyped-def]
        flown = {d.id: sum(math.dist(p, q) for p, q in zip(d.waypoints_m, d.waypoints_m[1:], strict=False))
                 for d in result.drones}
        return max(flown[t.id] / reference_length_m(t) for t in alloc.tasks)

    kept = plan(world, given, settings=TrscoSettings(swap_over=None))
    assert kept.allocation is None and worst(kept, given) > 1.5
    traded = plan(world, given)
    assert traded.allocation is not None
    moved = [t.id for t, g in zip(traded.allocation.tasks, given.tasks, strict=True) if t.share_cells != g.share_cells]
    assert len(moved) >= 2
    assert worst(traded, traded.allocation) < worst(kept, given) - 0.3
    # every drone keeps its pad; its trajectory flies the presets of the share it now has
    for t, d in zip(traded.allocation.tasks, sorted(traded.drones, key=lambda d: d.id), strict=True):
        assert d.pad_m == t.pad_m == given.tasks[t.id].pad_m
        marks = [m for m in d.presets_m if m is not None]
        assert len(marks) == len(t.presets_m)
        assert all(math.dist(m, p[:2]) < 1e-6 for m, p in zip(marks, t.presets_m, strict=True))
    out = plan_scenario_full(scen, "trsco")  # the service reports the traded allocation and the plan verifies
    assert out.allocation.tasks == traded.allocation.tasks
    assert out.plan.metrics is not None and out.plan.metrics.verified


def test_the_trades_tried_per_plan_are_bounded(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import gcs_planner.planning.trsco as trsco
    from gcs_planner.world.allocation import allocate
    from gcs_planner.world.world import build_world

    world = build_world(paper_scenario(5, 16))
    given = allocate(world)
    calls: list[tuple[int, int]] = []
    real = trsco.swap_shares

    def counted(w, a, i, j):  # type: ignore[no-untyped-def]
        calls.append((i, j))
        return real(w, a, i, j)

    monkeypatch.setattr(trsco, "swap_shares", counted)
    assert trsco.plan(world, given, settings=trsco.TrscoSettings(swap_attempts=0)).allocation is None
    assert calls == []
    trsco.plan(world, given, settings=trsco.TrscoSettings(swap_attempts=1))
    assert len(calls) == 1
    calls.clear()
    trsco.plan(world, given)
    assert 1 <= len(calls) <= trsco.TrscoSettings().swap_attempts


def test_planned_legs_keep_to_the_vehicles_vertical_rates() -> None:
    from gcs_planner.planning.trsco import TrscoSettings

    rates = TrscoSettings()
    out = plan_scenario_full(paper_scenario(5, 3), "trsco")
    steep = 0
    for d in out.plan.drones:
        w, t = np.array(d.waypoints_m), np.array(d.times_s)
        rise, dt = np.diff(w[:, 2])[1:-1], np.diff(t)[1:-1]  # the take-off and landing columns excepted
        steep += int(np.sum(np.abs(rise) > 2.0))
        assert np.all(rise <= rates.climb_mps * dt + 1e-6)
        assert np.all(-rise <= rates.descent_mps * dt + 1e-6)
    assert steep > 0  # the plan does climb and descend on its legs (the rates are not tested on level legs only)
