"""Every wait is bounded (review finding 5): non-finite or absurd timeouts and retries are refused before
anything is read or sent, and the session's waits refuse a non-finite bound instead of hanging."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import pytest

from gcs_planner.cli.main import main
from gcs_planner.cli.upload_cmd import add_arguments, options_from_args
from gcs_planner.errors import FileFormatError, LinkError
from gcs_planner.link.connection import MavLink
from gcs_planner.link.driver import VehicleSession
from gcs_planner.service.results import UploadOptions


@pytest.mark.parametrize("extra", [["--timeout-ms", "inf"], ["--timeout-ms", "nan"], ["--timeout-ms", "1e12"],
                                   ["--flight-timeout-s", "nan"], ["--flight-timeout-s", "inf"],
                                   ["--flight-timeout-s", "0"], ["--retries", "1000000"],
                                   ["--feasibility-wait-ms", "nan"], ["--feasibility-wait-ms", "inf"],
                                   ["--stall-s", "nan"], ["--stall-s", "inf"], ["--stall-s", "0"],
                                   ["--stall-s", "1e6"]])
def test_unbounded_cli_knobs_are_refused(tmp_path: Path, extra: list[str]) -> None:
    p = argparse.ArgumentParser()
    add_arguments(p)
    with pytest.raises(FileFormatError, match="must be"):
        options_from_args(p.parse_args([str(tmp_path), "--fleet-base-port", "14550", *extra]))


def test_upload_cli_with_infinite_timeout_exits_2_at_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    t0 = time.monotonic()
    code = main(["upload", str(tmp_path), "--fleet-base-port", "9", "--timeout-ms", "inf", "--fly"])
    assert code == 2 and time.monotonic() - t0 < 5.0
    assert "--timeout-ms" in capsys.readouterr().err


@pytest.mark.parametrize("field", ["timeout_s", "heartbeat_timeout_s", "capability_timeout_s", "no_space_wait_s",
                                   "feasibility_wait_s", "stall_s"])
def test_upload_options_refuse_non_finite_waits(field: str) -> None:
    for bad in (math.inf, math.nan, -1.0):
        with pytest.raises(FileFormatError, match=field):
            UploadOptions(**{field: bad})


def test_session_waits_refuse_non_finite_timeouts() -> None:
    with MavLink("udpout:127.0.0.1:9") as link:
        sess = VehicleSession(link.channel(1))
        for fn in (lambda t: sess.wait_for(lambda: False, t), lambda t: sess.wait_heartbeat(t),
                   lambda t: sess.confirm_disarmed(t), lambda t: sess.request_capabilities(t)):
            for bad in (math.nan, math.inf):
                t0 = time.monotonic()
                with pytest.raises(LinkError, match="finite"):
                    fn(bad)
                assert time.monotonic() - t0 < 1.0
