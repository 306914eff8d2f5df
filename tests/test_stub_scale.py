"""50 stub vehicles in one process: heartbeating and flying within one core (prints the measured figures)."""

from __future__ import annotations

import time

import pytest
from _stub_gcs import Gcs, e7, simple_mission, wp

from sitl_stub import FleetConfig, StubFleet

pytestmark = pytest.mark.timeout(90)
HOME = (0, 16, 0.0, 0.0, 0.0, 0.0, e7(-35.0), e7(149.0), 0.0)
N = 50


def test_fifty_vehicles_heartbeat_and_fly_within_one_core() -> None:
    with StubFleet(FleetConfig(vehicles=N, no_space_s=0.0, speedup=100.0)) as fleet, Gcs() as gcs:
        for k in range(N):
            assert gcs.hello(fleet.addresses[k], fleet.sysids[k]) is not None
        c0, t0 = time.process_time(), time.monotonic()
        gcs.drain(2.0)
        idle = (time.process_time() - c0) / (time.monotonic() - t0)
        beats = {m.get_srcSystem() for m in gcs.log if m.get_type() == "HEARTBEAT"}
        assert beats == set(fleet.sysids)
        for k in range(N):  # vehicle k flies 20 m north of its own pad (pads are 10 m apart, going east)
            east = 10.0 * k
            items = [HOME, simple_mission(0, land=False)[0], simple_mission(0, land=False)[1],
                     wp(20, east, 10), wp(40, east, 10), wp(0, east, 0, command=21)]
            items[1] = (6, 22, 0, 0, 0, 0, *wp(0, east, 0)[6:8], 10.0)
            ack, _ = gcs.upload(fleet.addresses[k], fleet.sysids[k], items)
            assert ack is not None and ack.type == 0
        for k in range(N):
            assert gcs.command(fleet.addresses[k], fleet.sysids[k], 400, 1.0).result == 0
            assert gcs.command(fleet.addresses[k], fleet.sysids[k], 300).result == 0
        c0, t0 = time.process_time(), time.monotonic()
        assert fleet.wait_until(lambda r: all(v["flight"]["completed"] for v in r["vehicles"]), 60.0)
        flying = (time.process_time() - c0) / (time.monotonic() - t0)
        rep = fleet.report()["fleet"]
        print(f"\n{N} vehicles: idle CPU {idle:.0%} of a core, flying at speedup 100 CPU {flying:.0%}, "
              f"min separation {rep['min_separation_m']} m over {rep['separation_samples']} samples")
        assert idle < 0.5 and flying < 1.0
        # wp() places waypoints by a flat-earth approximation that drifts ~0.1 % of the distance east (0.5 m at
        # vehicle 49, 490 m out), and the copter flies exactly there
        assert 9.0 < rep["min_separation_m"] <= 10.05
        # each flight lasts ~26 simulated s (4 s climb, 80 m of legs at 5 m/s, 10 m down at 1.5 m/s) and the
        # distance is sampled every <= 0.1 simulated s while anyone is airborne
        assert rep["separation_samples"] >= 220
