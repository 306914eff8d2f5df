"""The .plan files pass MAVSDK's own QGroundControl importer (mavsdk 4.1.0) with the same items, fence and rally.

No network: MAVSDK gets a 'raw://' connection and one HEARTBEAT passed in as bytes, which gives it the System
its MissionRaw plugin needs. The heartbeat's autopilot decides MAVSDK's import (ArduPilot: home item first).
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported

import pytest  # noqa: E402
from interop_helpers import offline_mission_raw  # noqa: E402

from gcs_planner.mission.encode import encode_vehicle, mission_for_firmware, pad_home  # noqa: E402
from gcs_planner.mission.export import export_plan_dir  # noqa: E402
from gcs_planner.mission.items import items_equal  # noqa: E402
from gcs_planner.mission.qgc_plan import plan_to_text  # noqa: E402
from gcs_planner.mission.samples import sample_plan  # noqa: E402
from gcs_planner.service.mavsdk_backend import from_mavsdk_item  # noqa: E402

mavsdk = pytest.importorskip("mavsdk")

AUTOPILOT = {"ardupilot": 3, "px4": 12}


def assert_same(imported, expected, what: str) -> None:
    got = [from_mavsdk_item(i) for i in imported]
    assert len(got) == len(expected), f"{what}: MAVSDK imported {len(got)} items, we wrote {len(expected)}"
    for a, b in zip(got, expected, strict=True):
        assert items_equal(a, b, xy_tol=1), f"{what} seq {b.seq}: MAVSDK {a} != ours {b}"  # 1e-7 deg


@pytest.mark.timeout(60)
@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_mavsdk_imports_our_plan_files(firmware, tmp_path):
    zone = ((30.0, 30.0), (40.0, 30.0), (40.0, 42.0), (30.0, 38.0))
    plan = sample_plan(3, no_fly_zones=(zone,))
    export_plan_dir(plan, tmp_path, firmware=firmware)
    with offline_mission_raw(AUTOPILOT[firmware]) as raw:
        for d in plan.drones:
            vm = encode_vehicle(plan, d)
            home = pad_home(plan, d)
            text = (tmp_path / f"vehicle-{d.id}.plan").read_text()
            assert text == plan_to_text(vm, home, firmware, cruise_speed_mps=plan.speed_mps,
                                        hover_speed_mps=plan.speed_mps, scenario=plan.scenario)
            data = raw.import_qgroundcontrol_mission_from_string(text)
            # MAVSDK prepends home for ArduPilot exactly as our profile does
            assert_same(data.mission_items, mission_for_firmware(vm, firmware, home), f"vehicle {d.id} mission")
            assert_same(data.geofence_items, vm.fence, f"vehicle {d.id} fence")
            assert_same(data.rally_items, vm.rally, f"vehicle {d.id} rally")
            assert len(vm.fence) == 8


@pytest.mark.timeout(60)
def test_mavsdk_refuses_a_broken_plan():
    from mavsdk.plugins.mission_raw import MissionRawError

    with offline_mission_raw(AUTOPILOT["px4"]) as raw, pytest.raises(MissionRawError):
        raw.import_qgroundcontrol_mission_from_string("{not a plan")
