"""The planner service's JSON API over real HTTP on 127.0.0.1 (a free port), with its store on disk.

Plans: made from a TOML or JSON scenario (the CLI's validation and messages), stored, served, answered from the
store when posted again, kept across a restart. Refusals: bad input 400 naming the key, unknown ids 404, path
tricks 400/404, oversized bodies 413, a missing token 401, cross-origin or foreign-Host requests refused; none of
them changes the store. Runs: only verified plans are flown; a flight on the stub streams each vehicle's state.
"""

from __future__ import annotations

import http.client
import json
import time
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest
from _service_helpers import SMALL_TOML, TOML, events, post_plan, snapshot

from gcs_planner.cli.main import main
from gcs_planner.errors import ScenarioError
from gcs_planner.planning.trajectories import read_plan
from gcs_planner.server.app import ServerConfig
from gcs_planner.server.serving import ServerThread, serve

TOKEN = "s3cret-token-for-the-tests-0123456789"


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("store")


@pytest.fixture(scope="module")
def server(store: Path) -> Iterator[str]:
    with ServerThread(ServerConfig(store_dir=store)) as url:
        yield url


@pytest.fixture(scope="module")
def client(server: str) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server, timeout=120.0) as c:
        yield c


@pytest.fixture(scope="module")
def small_plan(client: httpx.Client) -> dict:
    r = post_plan(client)
    assert r.status_code in (200, 201), r.text
    return r.json()


def _raw_get(url: str, path: str, headers: dict[str, str] | None = None) -> tuple[int, bytes]:
    """A request with the path exactly as given (httpx would normalise '..' away)."""
    u = urlsplit(url)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=30)
    try:
        conn.request("GET", path, headers=headers or {})
        resp = conn.getresponse()
        return resp.status, resp.read()
    finally:
        conn.close()


# -- plans ---------------------------------------------------------------------------------------------------
def test_a_plan_is_made_stored_and_its_files_served(client: httpx.Client, small_plan: dict, store: Path) -> None:
    pid = small_plan["id"]
    assert small_plan["status"] == "ready" and small_plan["verified"] is True and small_plan["flyable"] is True
    assert small_plan["flight_verified"] is True and small_plan["scenario"] == "small-2"
    for name in ("trajectories.json", "fleet.json", "plan.png", "vehicle-0.plan", "vehicle-1.waypoints",
                 "scenario.json"):
        assert name in small_plan["files"]
    plan_dir = store / "plans" / pid
    assert (plan_dir / "plan-info.json").is_file()
    traj = client.get(f"/api/plans/{pid}/files/trajectories.json")
    assert traj.status_code == 200 and traj.headers["content-type"].startswith("application/json")
    assert traj.content == (plan_dir / "trajectories.json").read_bytes()
    plan = read_plan(plan_dir / "trajectories.json")
    assert len(plan.drones) == 2 and plan.metrics is not None and plan.metrics.verified is True
    png = client.get(f"/api/plans/{pid}/files/plan.png")
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"
    qgc = client.get(f"/api/plans/{pid}/files/vehicle-0.plan").json()
    assert qgc["fileType"] == "Plan"
    wpl = client.get(f"/api/plans/{pid}/files/vehicle-1.waypoints")
    assert wpl.text.startswith("QGC WPL 110")
    fleet = client.get(f"/api/plans/{pid}/files/fleet.json").json()
    assert [v["id"] for v in fleet["vehicles"]] == [0, 1]
    listed = client.get("/api/plans").json()["plans"]
    assert pid in [p["id"] for p in listed]
    got = client.get(f"/api/plans/{pid}").json()
    assert got["id"] == pid and got["status"] == "ready"


def test_the_same_scenario_is_answered_from_the_store(client: httpx.Client, small_plan: dict) -> None:
    t0 = time.perf_counter()
    again = post_plan(client)
    assert again.status_code == 200 and again.json()["cached"] is True and again.json()["id"] == small_plan["id"]
    assert time.perf_counter() - t0 < 5.0
    # the same document as JSON (and TOML laid out differently) is the same plan
    import tomllib

    doc = tomllib.loads(SMALL_TOML)
    as_json = client.post("/api/plans", json=doc)
    assert as_json.status_code == 200 and as_json.json()["id"] == small_plan["id"]
    reordered = '# a comment\nname   =   "small-2"\n\n' + SMALL_TOML.split("\n", 1)[1]
    assert post_plan(client, reordered).json()["id"] == small_plan["id"]
    # another method or firmware is another plan id
    assert post_plan(client, firmware="px4").json()["id"] != small_plan["id"]


def test_posting_without_wait_answers_202_and_the_plan_is_pollable(client: httpx.Client) -> None:
    body = SMALL_TOML.replace("seed = 2", "seed = 5")
    r = client.post("/api/plans", content=body, headers=TOML)
    assert r.status_code in (200, 201, 202), r.text
    pid = r.json()["id"]
    deadline = time.monotonic() + 120
    while True:
        info = client.get(f"/api/plans/{pid}").json()
        if info["status"] in ("ready", "failed") or time.monotonic() > deadline:
            break
        assert info["status"] in ("queued", "planning")
        time.sleep(0.2)
    assert info["status"] == "ready", info


BAD = [
    ("name = \n", "not valid TOML"),
    (SMALL_TOML.replace("drones = 2\n", ""), "missing key fleet.drones"),
    (SMALL_TOML.replace("drones = 2", "drones = 2.5"), "fleet.drones must be an integer"),
    (SMALL_TOML.replace("speed_mps = 5.0", "speed_mps = 5.0\nspeed = 1"), "unknown key fleet.speed"),
    (SMALL_TOML.replace("altitude_min_m = 20.0", "altitude_min_m = 60.0"), "limits.altitude_min_m"),
    (SMALL_TOML.replace("[origin]", "[origin]\n").replace("lat = 52.52", "lat = 152.52"), "origin.lat"),
    (SMALL_TOML.replace("seed = 2", "seed = 2\nheights_csv = \"/etc/passwd\""), "city.heights_csv"),
    (SMALL_TOML.replace("drones = 2", "drones = 500"), "fleet.drones"),
]


@pytest.mark.parametrize(("body", "names"), BAD)
def test_bad_scenarios_answer_400_naming_the_problem_as_the_cli_does(client: httpx.Client, tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str],
                                                                      body: str, names: str) -> None:
    r = post_plan(client, body)
    assert r.status_code == 400, r.text
    answer = r.json()
    assert answer["error_kind"] == "ScenarioError" and names in answer["message"], answer
    if "heights_csv" in body or "500" in body:
        return  # the service's own refusals (a file on the server, bounds); the CLI plans those
    # the CLI says the same about the same file (it adds the file's name in front)
    f = tmp_path / "bad.toml"
    f.write_text(body)
    assert main(["plan", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    message = answer["message"].replace("scenario: the request body is not valid TOML", "")
    assert message.split(": ", 1)[-1] in err, (answer["message"], err)


def test_other_bad_inputs(client: httpx.Client) -> None:
    r = client.post("/api/plans", content=SMALL_TOML, headers={"content-type": "image/png"})
    assert r.status_code == 415 and "application/toml" in r.json()["message"]
    r = client.post("/api/plans", content=b"[1, 2]", headers={"content-type": "application/json"})
    assert r.status_code == 400 and "object" in r.json()["message"]
    r = client.post("/api/plans", content=b"{", headers={"content-type": "application/json"})
    assert r.status_code == 400 and "not valid JSON" in r.json()["message"]
    r = client.post("/api/plans", content=b"\xff\xfe", headers=TOML)
    assert r.status_code == 400 and "UTF-8" in r.json()["message"]
    r = post_plan(client, method="nope")
    assert r.status_code == 400 and "method 'nope'" in r.json()["message"]
    r = post_plan(client, firmware="betaflight")
    assert r.status_code == 400 and "firmware" in r.json()["message"]
    r = post_plan(client, SMALL_TOML.replace("[city]", "[map]\nbuildings = \"/etc/passwd\"\n[city]"))
    assert r.status_code == 400 and "[map]" in r.json()["message"]
    assert client.delete("/api/plans").status_code == 405


def test_a_scenario_the_planner_cannot_plan_answers_422(client: httpx.Client) -> None:
    body = (SMALL_TOML.replace("height_min_m = 10.0", "height_min_m = 60.0")
            .replace("height_max_m = 30.0", "height_max_m = 70.0").replace("density = 0.15", "density = 0.9"))
    r = post_plan(client, body)
    assert r.status_code == 422, r.text
    assert r.json()["error_kind"] == "PlanningError" and "no flyable preset" in r.json()["message"]
    again = post_plan(client, body)  # remembered: not planned again
    assert again.status_code == 422 and again.json()["message"] == r.json()["message"]


# -- ids and paths -------------------------------------------------------------------------------------------
def test_unknown_plan_and_run_ids_are_404(client: httpx.Client, small_plan: dict) -> None:
    unknown = "0" * 20
    for path in (f"/api/plans/{unknown}", f"/api/plans/{unknown}/files/fleet.json", f"/api/plans/{unknown}/verify",
                 f"/api/runs/{'0' * 16}", f"/api/runs/{'0' * 16}/events"):
        r = client.get(path)
        assert r.status_code == 404, (path, r.text)
        assert r.json()["error"] == "Not Found"
    assert client.post(f"/api/plans/{unknown}/fly", json={}).status_code == 404
    pid = small_plan["id"]
    for name in ("report.json", "missing.plan", "vehicle-9.plan", ".plan-info.json", "plan-info.json.tmp"):
        assert client.get(f"/api/plans/{pid}/files/{name}").status_code == 404, name


@pytest.mark.parametrize("path", [
    "/api/plans/../../../../etc/passwd",
    "/api/plans/..%2F..%2F..%2Fetc%2Fpasswd",
    "/api/plans/%2e%2e/files/fleet.json",
    "/api/plans/ABCDEF0123456789ABCD",
    "/api/plans/0000000000000000000",
    "/api/plans/{pid}/files/..%2Ffleet.json",
    "/api/plans/{pid}/files/%2e%2e%2f%2e%2e%2fplan-info.json",
    "/api/plans/{pid}/files/../../../etc/passwd",
    "/api/plans/{pid}/files/%2Fetc%2Fpasswd",
    "/api/plans/{pid}/files/scenario.json%00.png",
    "/api/runs/..%2F..%2Fplans",
    "/console/../app.py",
    "/console/..%2Fapp.py",
    "/api/examples/..%2F..%2Fpyproject.toml",
])
def test_path_tricks_never_leave_the_store(server: str, small_plan: dict, path: str) -> None:
    status, body = _raw_get(server, path.format(pid=small_plan["id"]))
    assert status in (400, 404), (path, status, body[:200])
    assert b"root:" not in body and b"[project]" not in body and b"import" not in body


def test_examples_are_offered(client: httpx.Client) -> None:
    names = client.get("/api/examples").json()["examples"]
    assert "paper-5.toml" in names
    r = client.get("/api/examples/paper-5.toml")
    assert r.status_code == 200 and 'name = "paper-5"' in r.text


# -- verify, check ------------------------------------------------------------------------------------------
def test_verify_and_check_from_the_files(client: httpx.Client, small_plan: dict) -> None:
    pid = small_plan["id"]
    v = client.get(f"/api/plans/{pid}/verify").json()
    assert v["ok"] is True and v["stored_verified"] is True and v["trajectories"]["violations"] == []
    assert v["flight"] is not None and v["flight"]["ok"] is True
    c = client.get(f"/api/plans/{pid}/check").json()
    assert c["ok"] is True and len(c["vehicles"]) == 2


# -- limits and guards ---------------------------------------------------------------------------------------
def test_oversized_bodies_are_413_and_the_store_is_untouched(tmp_path: Path) -> None:
    store = tmp_path / "store"
    with ServerThread(ServerConfig(store_dir=store, max_body_bytes=4096, warm=False)) as url, \
            httpx.Client(base_url=url, timeout=30) as c:
        before = snapshot(store)
        big = SMALL_TOML + "#" + "x" * 8000 + "\n"
        r = c.post("/api/plans", content=big, headers=TOML)
        assert r.status_code == 413 and "4096" in r.json()["message"]

        def chunks() -> Iterator[bytes]:  # no Content-Length: the limit is counted while reading
            for _ in range(8):
                yield b"#" + b"y" * 1000 + b"\n"

        r = c.post("/api/plans", content=chunks(), headers=TOML)
        assert r.status_code == 413
        r = c.post(f"/api/plans/{'0' * 20}/fly", content=b"{" + b" " * 6000 + b"}",
                   headers={"content-type": "application/json"})
        assert r.status_code == 413
        assert snapshot(store) == before


def test_bad_requests_leave_the_store_intact(client: httpx.Client, server: str, store: Path,
                                             small_plan: dict) -> None:
    before = snapshot(store / "plans")
    pid = small_plan["id"]
    for body, _ in BAD:
        post_plan(client, body)
    client.post("/api/plans", content=b"\x00" * 100, headers=TOML)
    client.post(f"/api/plans/{pid}/upload", json={"vehicles": {"7": "udpout:127.0.0.1:9"}})
    client.post(f"/api/plans/{pid}/upload", json={"vehicles": {"0": "tcp:example.org:80"}})
    client.post(f"/api/plans/{pid}/fly", json={"speedup": -1})
    client.post(f"/api/plans/{pid}/fly", json={"speedup": 20, "sim": "arducopter"})
    for path in ("/api/plans/../x", f"/api/plans/{pid}/files/..%2F..%2Fx", "/api/plans/%00"):
        _raw_get(server, path)
    assert snapshot(store / "plans") == before
    assert list((store / "staging").iterdir()) == []


def test_upload_and_fly_requests_are_validated(client: httpx.Client, small_plan: dict) -> None:
    pid = small_plan["id"]
    cases = [
        ({"vehicles": {}}, "at least one vehicle"),
        ({"vehicles": {"7": "udpout:127.0.0.1:14550"}}, "no vehicle '7'"),
        ({"vehicles": {"0": "tcp:example.org:80"}}, "udpout:HOST:PORT"),
        ({"vehicles": {"0": 5}}, "connection string"),
        ({"vehicles": {"0": "udpout:127.0.0.1:14550"}, "fly": "yes"}, "fly must be true or false"),
        ({"vehicles": {"0": "udpout:127.0.0.1:14550"}, "colour": 1}, "unknown key 'colour'"),
        ({"vehicles": {"0": "udpout:127.0.0.1:14550"}, "stall_s": 1e9}, "stall_s"),
    ]
    for body, words in cases:
        r = client.post(f"/api/plans/{pid}/upload", json=body)
        assert r.status_code == 400 and words in r.json()["message"], (body, r.text)
    for body, words in (({"speedup": 0}, "speedup"), ({"speedup": 1e6}, "speedup"), ({"speedup": "fast"}, "speedup"),
                        ({"sim": "arducopter"}, "unknown key 'sim'")):
        r = client.post(f"/api/plans/{pid}/fly", json=body)
        assert r.status_code == 400 and words in r.json()["message"], (body, r.text)


def test_a_token_is_required_on_every_request_off_loopback(tmp_path: Path) -> None:
    # served as off loopback (no Host check, a token), reached here through 127.0.0.1 with a foreign Host
    cfg = ServerConfig(store_dir=tmp_path / "store", token=TOKEN, loopback_only=False, warm=False)
    with ServerThread(cfg) as url, httpx.Client(base_url=url, timeout=30, headers={"host": "10.1.2.3:8765"}) as c:
        for method, path in (("GET", "/api/plans"), ("GET", "/api/health"), ("POST", "/api/plans"),
                             ("GET", "/console/console.js"), ("GET", f"/api/plans/{'0' * 20}")):
            r = c.request(method, path, content=SMALL_TOML if method == "POST" else None)
            assert r.status_code == 401, (path, r.status_code)
            assert r.headers["www-authenticate"].startswith("Bearer")
        assert c.get("/api/plans", headers={"authorization": "Bearer wrong-token-wrong-token"}).status_code == 401
        assert c.get("/api/plans", headers={"authorization": f"Basic {TOKEN}"}).status_code == 401
        ok = c.get("/api/plans", headers={"authorization": f"Bearer {TOKEN}"})
        assert ok.status_code == 200 and ok.json() == {"plans": []}
        page = c.get("/", headers={"accept": "text/html"})
        assert page.status_code == 401 and "<form" in page.text and TOKEN not in page.text
        bad = c.post("/login", data={"token": "nope"})
        assert bad.status_code == 401
        login = c.post("/login", data={"token": TOKEN})
        assert login.status_code == 303
        cookie = login.headers["set-cookie"]
        assert "HttpOnly" in cookie and "SameSite=strict" in cookie.replace("Strict", "strict")
        cookie_value = login.cookies.get("gcs_planner_token")
        assert cookie_value and TOKEN not in cookie_value  # a value derived from the token, not the token
        assert c.get("/api/plans", headers={"cookie": f"gcs_planner_token={cookie_value}"}).status_code == 200
        assert c.get("/api/plans", headers={"cookie": "gcs_planner_token=forged-forged-forged"}).status_code == 401
    with pytest.raises(ValueError, match="token"):
        ServerConfig(store_dir=tmp_path / "s2", loopback_only=False)


def test_serving_off_loopback_without_a_token_is_refused_before_binding(tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ScenarioError, match="--token-file"):
        serve(ServerConfig(store_dir=tmp_path / "s", warm=False), "0.0.0.0", 0)
    assert main(["serve", "--host", "0.0.0.0", "--port", "0", "--store", str(tmp_path / "s")]) == 2
    assert "--token-file" in capsys.readouterr().err
    short = tmp_path / "token"
    short.write_text("abc\n")
    assert main(["serve", "--port", "0", "--store", str(tmp_path / "s"), "--token-file", str(short)]) == 2
    assert "at least 16" in capsys.readouterr().err


def test_foreign_host_and_cross_origin_requests_are_refused_on_loopback(client: httpx.Client,
                                                                         small_plan: dict) -> None:
    r = client.get("/api/plans", headers={"host": "rebind.example:8765"})
    assert r.status_code == 400 and "loopback" in r.json()["message"]
    pid = small_plan["id"]
    r = client.post(f"/api/plans/{pid}/fly", json={"speedup": 20}, headers={"origin": "http://evil.example"})
    assert r.status_code == 403
    r = client.post("/api/plans", content=SMALL_TOML, headers={**TOML, "origin": "http://evil.example"})
    assert r.status_code == 403
    same = str(client.base_url).rstrip("/")
    r = client.post("/api/plans", params={"wait": "1"}, content=SMALL_TOML, headers={**TOML, "origin": same})
    assert r.status_code == 200
    assert r.headers["x-content-type-options"] == "nosniff"
    assert "default-src 'self'" in r.headers["content-security-policy"]


# -- restart -------------------------------------------------------------------------------------------------
def test_a_restart_keeps_every_plan(tmp_path: Path) -> None:
    store = tmp_path / "store"
    with ServerThread(ServerConfig(store_dir=store)) as url, httpx.Client(base_url=url, timeout=120) as c:
        first = post_plan(c)
        assert first.status_code == 201
        pid = first.json()["id"]
        traj = c.get(f"/api/plans/{pid}/files/trajectories.json").content
    (store / "plans" / "not-a-plan").mkdir()
    (store / "staging" / f"{'1' * 20}-dead").mkdir()  # a plan being made when the service died
    with ServerThread(ServerConfig(store_dir=store, warm=False)) as url, httpx.Client(base_url=url, timeout=30) as c:
        assert [p["id"] for p in c.get("/api/plans").json()["plans"]] == [pid]
        assert c.get(f"/api/plans/{pid}").json()["status"] == "ready"
        assert c.get(f"/api/plans/{pid}/files/trajectories.json").content == traj
        again = post_plan(c)
        assert again.status_code == 200 and again.json()["cached"] is True and again.json()["id"] == pid
    assert list((store / "staging").iterdir()) == []
    assert (store / "plans" / "not-a-plan").is_dir()  # not ours to remove


# -- runs ----------------------------------------------------------------------------------------------------
def test_only_verified_plans_are_flown(tmp_path: Path) -> None:
    store = tmp_path / "store"
    with ServerThread(ServerConfig(store_dir=store)) as url, httpx.Client(base_url=url, timeout=120) as c:
        pid = post_plan(c).json()["id"]
    plan_dir = store / "plans" / pid
    # (a) the stored summary says unverified: refused at the door
    info_path = plan_dir / "plan-info.json"
    info = json.loads(info_path.read_text())
    info_path.write_text(json.dumps({**info, "verified": False, "flyable": False}))
    with ServerThread(ServerConfig(store_dir=store, warm=False)) as url, httpx.Client(base_url=url, timeout=30) as c:
        r = c.post(f"/api/plans/{pid}/fly", json={"speedup": 20})
        assert r.status_code == 409 and "independent verifier" in r.json()["message"]
        r = c.post(f"/api/plans/{pid}/upload", json={"vehicles": {"0": "udpout:127.0.0.1:9"}})
        assert r.status_code == 409
    # (b) the summary is fine but trajectories.json was edited (a drone through a building): the run verifies
    # the files again and sends nothing
    info_path.write_text(json.dumps(info))
    traj_path = plan_dir / "trajectories.json"
    traj = json.loads(traj_path.read_text())
    wps = traj["drones"][0]["waypoints_m"]
    h = traj["city"]["heights_m"]
    cell = traj["city"]["cell_m"]
    i, j = max(((i, j) for i in range(len(h)) for j in range(len(h))), key=lambda ij: h[ij[0]][ij[1]])
    wps[len(wps) // 2] = [(i + 0.5) * cell, (j + 0.5) * cell, 21.0]
    traj_path.write_text(json.dumps(traj))
    with ServerThread(ServerConfig(store_dir=store, warm=False)) as url, httpx.Client(base_url=url, timeout=60) as c:
        r = c.post(f"/api/plans/{pid}/fly", json={"speedup": 20})
        assert r.status_code == 202
        done = [d for kind, d in events(c, r.json()["links"]["events"]) if kind == "done"]
        assert done and done[0]["status"] == "failed"
        assert "PlanningError" in done[0]["error"] and "nothing was sent" in done[0]["error"]


def test_a_flight_on_the_stub_streams_live_vehicle_state(client: httpx.Client, small_plan: dict,
                                                         store: Path) -> None:
    pid = small_plan["id"]
    r = client.post(f"/api/plans/{pid}/fly", json={"speedup": 20})
    assert r.status_code == 202, r.text
    run = r.json()
    assert run["kind"] == "fly" and run["plan_id"] == pid and run["status"] in ("queued", "running")
    states, done = [], None
    for kind, data in events(client, run["links"]["events"]):
        if kind == "state":
            states.append(data)
        elif kind == "done":
            done = data
    assert done is not None and done["status"] == "done", done
    assert done["result"]["ok"] is True and done["result"]["fleet"]["all_completed"] is True
    phases = {d["phase"] for d in states}
    assert {"uploading", "flying"} <= phases
    flying = [d["live"] for d in states if d.get("live") and len(d["live"]["vehicles"]) == 2
              and all(v["phase"] == "flying" for v in d["live"]["vehicles"])]
    assert len(flying) >= 3, phases  # several samples while every vehicle flies
    for live in flying:
        assert live["separation"]["required_m"] == 5.0 and live["separation"]["now_m"] is not None, live
        for v in live["vehicles"]:
            assert v["upload"] == "ACCEPTED" and v["armed"] is True and v["fence"] == "inside"
            assert len(v["local_m"]) == 3 and v["lat"] != 0 and v["alt_m"] >= 0
            assert v["lateness_s"] is not None and abs(v["lateness_s"]) < 3.0
            assert v["deviation_m"] is not None and v["deviation_m"] < 3.0
            assert v["mission"]["seq"] is not None and v["mission"]["last"] is not None
            assert not v["alarms"], v["alarms"]
    assert max(v["alt_m"] for live in flying for v in live["vehicles"]) > 20.0  # up in the altitude band
    # the vehicles moved: positions differ between the first and last flying samples
    first, last = flying[0]["vehicles"], flying[-1]["vehicles"]
    assert any(a["local_m"] != b["local_m"] for a, b in zip(first, last, strict=True))
    assert all(v["phase"] == "completed" for v in done["live"]["vehicles"])
    assert done["live"]["separation"]["seen_m"] >= 5.0
    # the record is on disk, with each vehicle's trail
    rec = client.get(f"/api/runs/{run['id']}").json()
    assert rec["status"] == "done" and all(len(t) > 10 for t in rec["trails"].values())
    saved = json.loads((store / "runs" / run["id"] / "run.json").read_text())
    assert saved["status"] == "done" and saved["result"]["ok"] is True
    assert run["id"] in [x["id"] for x in client.get("/api/runs").json()["runs"]]
    # a finished run's stream says done at once
    again = list(events(client, run["links"]["events"]))
    assert [k for k, _ in again] == ["done"]


def test_upload_to_named_vehicles(client: httpx.Client, small_plan: dict, store: Path) -> None:
    from gcs_planner.service.stub_process import StubProcess

    pid = small_plan["id"]
    fleet = store / "plans" / pid / "fleet.json"
    with StubProcess(vehicles=2, base_port=0, profile="ardupilot", homes_file=str(fleet)) as stub:
        vehicles = {str(k): f"udpout:{h}:{p}" for k, (h, p) in enumerate(stub.addresses)}
        r = client.post(f"/api/plans/{pid}/upload", json={"vehicles": vehicles})
        assert r.status_code == 202, r.text
        done = [d for kind, d in events(client, r.json()["links"]["events"]) if kind == "done"][0]
    assert done["status"] == "done" and done["result"]["ok"] is True, done
    assert [v["result"] for v in done["result"]["fleet"]["vehicles"]] == ["ACCEPTED", "ACCEPTED"]
    assert done["result"]["fleet"]["flown"] is False
