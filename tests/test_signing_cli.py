"""MAVLink 2 signing end to end: a stub fleet started with a signing key, the real `gcs-planner upload` CLI.

With `--signing-key-file` the upload succeeds; without it, or with another key, it fails with a clear error that
names signing as a likely cause; an attacker replaying the recorded signed traffic, or sending unsigned or
wrongly signed commands, changes nothing on the vehicle, and every such packet is counted in the stub report.
"""

from __future__ import annotations

import json
import os
import socket
import time
from pathlib import Path

from _e2e_plans import strip_plan
from _reliability_net import UdpProxy

from gcs_planner.cli.main import main
from gcs_planner.mission.export import export_plan_dir
from gcs_planner.planning.trajectories import write_plan

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(32 * [0x5A])


def _plan_dir(tmp_path: Path) -> Path:
    d = tmp_path / "plan"
    plan = strip_plan(2)
    d.mkdir(exist_ok=True)
    write_plan(d / "trajectories.json", plan)
    export_plan_dir(plan, d, "ardupilot")
    return d


def _key_file(tmp_path: Path, key: bytes, name: str) -> Path:
    p = tmp_path / name
    p.write_text(key.hex() + "\n")
    return p


def _upload(d: Path, vehicles: list[tuple[str, int]], *extra: str) -> tuple[int, dict | None, str]:
    args = ["upload", str(d), "--json", "--timeout-ms", "400", "--feasibility-wait-ms", "0", *extra]
    for k, (h, p) in enumerate(vehicles):
        args += ["--vehicle", f"{k}=udpout:{h}:{p}"]
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(args)
    text = out.getvalue()
    return code, (json.loads(text) if text.strip().startswith("{") else None), err.getvalue()


def _counters(report: dict, k: int) -> dict:
    return report["vehicles"][k]["counters"]


def test_cli_signed_upload_succeeds_unsigned_and_wrong_key_fail_clearly(tmp_path: Path) -> None:
    from sitl_stub import FleetConfig, StubFleet

    d = _plan_dir(tmp_path)
    good, bad = _key_file(tmp_path, KEY, "good.key"), _key_file(tmp_path, OTHER_KEY, "bad.key")
    cfg = FleetConfig(vehicles=2, homes_file=str(d / "fleet.json"), signing_key=KEY, no_space_s=0.3)
    with StubFleet(cfg) as stub:
        code_none, res_none, _ = _upload(d, stub.addresses)
        code_bad, res_bad, _ = _upload(d, stub.addresses, "--signing-key-file", str(bad))
        before = stub.report()
        code_ok, res_ok, _ = _upload(d, stub.addresses, "--signing-key-file", str(good))
        report = stub.report()
    for code, res in ((code_none, res_none), (code_bad, res_bad)):
        assert code == 1 and res is not None and res["all_accepted"] is False
        for v in res["vehicles"]:
            assert v["result"] == "TIMEOUT"
            assert "HEARTBEAT" in v["reason"] and "signing" in v["reason"], v["reason"]
    # nothing from the unsigned or wrongly signed client got through; all of it was counted
    for k in range(2):
        c = _counters(before, k)
        assert c["unsigned_rejected"] > 0 and c["bad_signature"] > 0
        assert before["vehicles"][k]["transfers"] == []
        assert len(before["vehicles"][k]["mission"]) == 1  # ardupilot: home only
    assert code_ok == 0 and res_ok is not None and res_ok["all_accepted"] is True, res_ok
    for k in range(2):
        ups = [t for t in report["vehicles"][k]["transfers"] if t["direction"] == "upload"]
        assert ups and all(t["result"] == "ACCEPTED" for t in ups)
        assert len(report["vehicles"][k]["mission"]) > 3


def test_replayed_signed_traffic_and_forged_commands_change_nothing(tmp_path: Path) -> None:
    """Record the signed client's datagrams through a relay, upload, then replay all of them (same stream,
    old timestamps) straight at the vehicle, plus unsigned and wrong-key MISSION_CLEAR_ALL / arm commands."""
    from sitl_stub import FleetConfig, StubFleet

    d = _plan_dir(tmp_path)
    good = _key_file(tmp_path, KEY, "good.key")
    cfg = FleetConfig(vehicles=1, homes_file=str(d / "fleet.json"), signing_key=KEY, no_space_s=0.3)
    with StubFleet(cfg) as stub, UdpProxy(stub.addresses[0]) as relay:
        code, res, _ = _upload(d, [relay.address], "--signing-key-file", str(good))
        assert code == 0 and res is not None and res["all_accepted"], res
        recorded = list(relay.recorded)
        # the client returns once it has sent its last download ACK: let the vehicle take it before the snapshot
        assert stub.wait_until(lambda r: all(t["result"] != "PENDING" for t in r["vehicles"][0]["transfers"]), 3.0)
        after_upload = stub.report()["vehicles"][0]
        c0 = after_upload["counters"]
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for data in recorded:
                attacker.sendto(data, stub.addresses[0])
            sysid = stub.sysids[0]
            for key in (None, OTHER_KEY):
                mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
                if key is not None:
                    mav.signing.secret_key = key
                    mav.signing.sign_outgoing = True
                    mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
                for msg in (mav.mission_clear_all_encode(sysid, 1, 255),
                            mav.command_long_encode(sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                            mav.mission_count_encode(sysid, 1, 0, 0)):
                    attacker.sendto(msg.pack(mav), stub.addresses[0])
            assert stub.wait_until(lambda r: r["vehicles"][0]["counters"]["replayed"] >= len(recorded) - 5, 3.0)
            time.sleep(0.2)
            v = stub.report()["vehicles"][0]
        finally:
            attacker.close()
    assert len(recorded) > 20
    c = v["counters"]
    assert c["replayed"] - c0["replayed"] >= len(recorded) - 5  # (a few may still have been in flight)
    assert c["unsigned_rejected"] - c0["unsigned_rejected"] >= 3
    assert c["bad_signature"] - c0["bad_signature"] >= 3
    assert v["mission"] == after_upload["mission"] and v["fence"] == after_upload["fence"]
    assert v["transfers"] == after_upload["transfers"]  # no new upload, clear or download started
    assert v["flight"]["armed"] is False


def test_signing_key_file_forms(tmp_path: Path) -> None:
    """An empty key file is bad input (exit 2, one line, nothing sent); 64 hex characters are the key; a
    passphrase is hashed (MAVProxy convention)."""
    from gcs_planner.link.connection import read_signing_key

    d = _plan_dir(tmp_path)
    f = tmp_path / "k"
    f.write_text("")
    code, _, err = _upload(d, [("127.0.0.1", 9)], "--signing-key-file", str(f))
    assert code == 2 and "signing key file" in err and "empty" in err and err.count("\n") == 1
    assert read_signing_key(_key_file(tmp_path, KEY, "hex.key")) == KEY
    f.write_text("a passphrase")
    assert len(read_signing_key(f)) == 32 and read_signing_key(f) != KEY
