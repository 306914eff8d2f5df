"""Plan a scenario end to end: world -> allocation -> method -> independent verifier -> metrics.

``solve_time_s`` covers building the world, the allocation (preset generation and timing are part of the
planning time) and the method; verification and metrics are not included.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from gcs_planner.errors import PlanningError
from gcs_planner.flight.params import MOTION
from gcs_planner.planning.method import MethodResult, Progress
from gcs_planner.planning.methods import run_method
from gcs_planner.planning.metrics import compute_metrics
from gcs_planner.planning.trajectories import Plan
from gcs_planner.planning.verify import VerifyReport, verify_plan
from gcs_planner.world.allocation import Allocation, allocate
from gcs_planner.world.scenario import Scenario
from gcs_planner.world.world import World, build_world

FITTED_FIRMWARE = tuple(MOTION)  # firmware whose motion is modelled


@dataclass(frozen=True, eq=False)
class PlanOutcome:
    """A verified-or-not plan with what produced it (for the CLI and benchmarks)."""

    plan: Plan
    report: VerifyReport
    world: World
    allocation: Allocation
    result: MethodResult
    verify_s: float  # how long the verifier took (not part of metrics.solve_time_s)


def plan_scenario_full(scenario: Scenario, method: str = "trsco", progress: Progress | None = None,
                       firmware: str | None = None) -> PlanOutcome:
    """Plan, verify and measure; PlanningError if the method returns no trajectories (with its reason).

    firmware "ardupilot" or "px4": a verified plan is also fitted to that autopilot's motion (gcs_planner.flight.fit:
    the missions it is flown as and its modelled flight, verified on its own; `plan.flight`, time in
    metrics.extra["flight_fit_s"]). None: no fitted flight (the missions follow the trajectories)."""
    t0 = time.perf_counter()
    world = build_world(scenario)
    allocation = allocate(world)
    t_alloc = time.perf_counter()
    result = run_method(method, world, allocation, progress)
    t_end = time.perf_counter()
    if result.allocation is not None:  # the method traded shares between drones: its trajectories fly that one
        allocation = result.allocation
    if not result.drones:
        reason = result.reason or result.status
        raise PlanningError(f"method {method!r} found no plan for {scenario.name!r}: {result.status}: {reason}",
                            reason)
    if len(result.drones) != scenario.fleet.drones:
        raise PlanningError(
            f"method {method!r} returned {len(result.drones)} trajectories for {scenario.fleet.drones} drones "
            f"({result.status}: {result.reason or 'no reason given'})")
    plan = Plan(
        scenario=scenario.name,
        method=method,
        origin=scenario.origin,
        cell_m=world.city.cell_m,
        heights_m=world.city.heights_m,
        limits=scenario.limits,
        speed_mps=scenario.fleet.speed_mps,
        area_m=scenario.area_m,
        no_fly_zones=scenario.no_fly_zones,
        drones=tuple(sorted(result.drones, key=lambda d: d.id)),
        footprints=scenario.city.footprints or (),
    )
    checked = time.perf_counter()
    report = verify_plan(plan)
    verify_s = time.perf_counter() - checked
    extra = {
        "status": result.status,
        "reason": result.reason,
        "iteration_times_s": list(result.iteration_times_s),
        "allocation_time_s": t_alloc - t0,
        "violations": len(report.violations),
    }
    metrics = compute_metrics(plan, report, fov_deg=scenario.fov_deg, solve_time_s=t_end - t0,
                              iterations=result.iterations, extra=extra)
    plan = plan.with_metrics(metrics)
    if firmware in FITTED_FIRMWARE and report.ok:
        from dataclasses import replace

        from gcs_planner.flight.fit import fit_flight

        fitted = time.perf_counter()
        flight = fit_flight(plan, firmware=firmware)
        extra["flight_fit_s"] = time.perf_counter() - fitted
        extra["flight_verified"] = flight.verified
        plan = replace(plan, flight=flight)
    return PlanOutcome(plan, report, world, allocation, result, verify_s)


def plan_scenario(scenario: Scenario, method: str = "trsco", progress: Progress | None = None,
                  firmware: str | None = None) -> Plan:
    """The plan with metrics; ``plan.metrics.verified`` is the independent verifier's verdict on the
    trajectories, ``plan.flight.verified`` (firmware "ardupilot" or "px4") its verdict on the modelled flight."""
    return plan_scenario_full(scenario, method, progress, firmware).plan
