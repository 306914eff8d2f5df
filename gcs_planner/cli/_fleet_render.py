"""Shared rendering of per-vehicle upload / flight results for the `upload` and `fly` commands."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from gcs_planner.service.results import FleetResult, VehicleResult


def _where(v: VehicleResult) -> str:
    if v.mission_type is None:
        return ""
    out = v.mission_type.lower()
    if v.seq is not None:
        out += f" seq {v.seq}"
    if v.item:
        out += f" ({v.item.split(' ', 2)[-1]})"
    return out


def _flight(v: VehicleResult) -> str:
    if v.flight is None:
        return "-"
    if v.flight.completed:
        return "completed"
    return v.flight.reason or ("started" if v.flight.started else "not started")


def _fence(v: VehicleResult) -> str:
    if v.fence is None:
        return "-"
    on = "on" if v.fence.get("enabled") else "OFF"
    alt = v.fence.get("FENCE_ALT_MAX")
    return on if alt is None else f"{on}, ceiling {alt:g} m"


def render_table(result: FleetResult, title: str) -> None:
    """A per-vehicle table (rich on a terminal, plain lines otherwise) plus a one-line fleet summary."""
    rows = [(str(v.vehicle_id), "-" if v.sysid is None else str(v.sysid), v.firmware or "?",
             v.result, _where(v), v.reason if not v.accepted else "", f"{v.items_sent}", f"{v.elapsed_s:.2f}",
             _fence(v), _flight(v)) for v in result.vehicles]
    heads = ("vehicle", "sysid", "firmware", "result", "where", "reason", "items", "time s", "fence", "flight")
    if sys.stdout.isatty():
        from rich.console import Console
        from rich.table import Table

        table = Table(title=title)
        for h in heads:
            table.add_column(h, overflow="fold")
        for r, v in zip(rows, result.vehicles, strict=True):
            style = "green" if v.accepted and (v.flight is None or v.flight.completed) else "red"
            table.add_row(*r, style=style)
        Console().print(table)
    else:
        print(title)
        for r in rows:
            line = f"  vehicle {r[0]} (sysid {r[1]}, {r[2]}): {r[3]}"
            if r[4]:
                line += f" at {r[4]}"
            if r[5]:
                line += f": {r[5]}"
            line += f" [{r[6]} items, {r[7]} s]"
            if r[8] != "-":
                line += f", fence {r[8]}"
            if r[9] != "-":
                line += f", flight: {r[9]}"
            print(line)
    n_ok = sum(v.accepted for v in result.vehicles)
    summary = f"{n_ok}/{len(result.vehicles)} accepted"
    if result.flown:
        n_done = sum(v.completed for v in result.vehicles)
        summary += f"; {n_done}/{len(result.vehicles)} completed"
        if result.min_separation_m is not None:
            summary += f"; min separation {result.min_separation_m:.2f} m"
    if result.note:
        summary += f"; {result.note}"
    print(f"{summary}; {result.elapsed_s:.2f} s in all")


def render_figures(result: FleetResult) -> None:
    """What the vehicles' own positions showed (FleetResult.figures): the fleet's schedule and each vehicle's
    lateness, spread, track deviation and landing."""
    fig = result.figures or {}
    if fig.get("common_lateness_s") is None:
        return
    ratio = fig.get("flight_time_ratio")
    flown = fig.get("flight_time_s")
    print(f"schedule: common lateness {fig['common_lateness_s']:+.2f} s, largest spread from it "
          f"{fig['max_spread_s']:.2f} s; flight time {'n/a' if flown is None else f'{flown:.1f} s'} of "
          f"{fig['planned_s']:.1f} s modelled{'' if ratio is None else f' ({ratio:.3f} x)'}")
    for v in fig.get("vehicles", []):
        late = "n/a" if v["lateness_mean_s"] is None else f"{v['lateness_mean_s']:+.2f} s"
        print(f"  vehicle {v['vehicle_id']}: lateness {late} (spread {v['spread_s']} s), track within "
              f"{v['deviation_max_m']} m of its model, landed {v['landing_offset_m']} m from its pad, "
              f"{v['samples']} positions")


@contextmanager
def progress_bar(total: int | None, label: str, enabled: bool) -> Iterator[Callable[[int, str], None]]:
    """A rich progress bar advanced once per finished vehicle (total None: not known yet); a no-op when not
    enabled (not a TTY, or --json)."""
    if not enabled or not sys.stdout.isatty():
        yield lambda vehicle_id, state: None
        return
    from rich.progress import Progress

    with Progress(transient=True) as bar:
        task = bar.add_task(label, total=total)

        def step(vehicle_id: int, state: str) -> None:
            if state != "started":
                bar.advance(task)

        yield step
