"""The service's ASGI app (Starlette): the JSON API, the live stream and the console's files.

API (JSON; errors are {"error", "message"} with the status that fits):

    POST /api/plans?method=trsco&firmware=ardupilot&wait=1   scenario (TOML or JSON) -> the plan (201 planned,
                                                             200 from the store, 202 still planning)
    GET  /api/plans, /api/plans/{id}                         stored plans / one plan's summary (or its job)
    GET  /api/plans/{id}/files/{name}                        trajectories.json, fleet.json, plan.png, ...
    GET  /api/plans/{id}/verify, /api/plans/{id}/check       the verifier again / the pre-upload checks
    POST /api/plans/{id}/fly       {"speedup": 20}           fly it on a simulated fleet (202: a run)
    POST /api/plans/{id}/upload    {"vehicles": {"0": "udpout:H:P"}, "fly": false}   upload to vehicles (a run)
    GET  /api/runs, /api/runs/{id}, /api/runs/{id}/events    runs / one run / its live state (server-sent events)

Why it is safe by default: `Guard` sits in front of every request. On a loopback address (the default) the Host
header must name loopback (a DNS-rebinding page cannot reach it) and a state-changing request must come from the
console's own origin; with a token (required off loopback) every request must carry it (Authorization: Bearer, or
the cookie the console's login sets). Bodies are size-limited, ids and file names are checked before they touch
a path, and only plans that verified (again, from their files) are uploaded or flown.
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import json
import re
import time
from collections import OrderedDict
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from http import HTTPStatus
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers
from starlette.exceptions import HTTPException
from starlette.middleware import Middleware
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from gcs_planner.errors import LinkError, PlannerError, PlanningError
from gcs_planner.server.planning_jobs import Planner
from gcs_planner.server.runs import DEFAULT_SPEEDUP, KIND_FLY, KIND_UPLOAD, MAX_SPEEDUP, Runner, json_safe
from gcs_planner.server.scenario_input import decode_document, media_type, validate
from gcs_planner.server.store import BadId, NotFound, PlanStore, check_plan_id, check_run_id

CONSOLE_DIR = Path(__file__).resolve().parent / "console"
COOKIE = "gcs_planner_token"
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1", "[::1]")
DEFAULT_MAX_BODY = 1 << 20  # bytes: a scenario is ~1 kB
MIN_TOKEN_CHARS = 16
BODY_CACHE_SIZE = 4096  # scenario bodies remembered -> plan id
EVENT_POLL_S = 0.1  # how often a stream looks for a new state
KEEPALIVE_S = 10.0
_EXAMPLE_RE = re.compile(r"[A-Za-z0-9_-]{1,64}\.toml")
_SAFE_METHODS = ("GET", "HEAD", "OPTIONS")
_MEDIA = {".json": "application/json", ".png": "image/png", ".plan": "application/json",
          ".waypoints": "text/plain; charset=utf-8", ".geojson": "application/geo+json",
          ".kml": "application/vnd.google-earth.kml+xml"}
_SECURITY_HEADERS = [
    (b"content-security-policy", b"default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'; "
                                 b"connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'self'"),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
    (b"x-frame-options", b"DENY"),
]


@dataclass(frozen=True)
class ServerConfig:
    """How the service runs. `token`: required on every request when set (the CLI insists on one off loopback);
    `loopback_only`: bound to a loopback address, so the Host header must name loopback; sizes in bytes, waits in
    seconds; `examples_dir`: scenario files the console offers (missions/ of the repository when found)."""

    store_dir: Path
    token: str | None = None
    loopback_only: bool = True
    max_body_bytes: int = DEFAULT_MAX_BODY
    plan_workers: int = 1
    run_workers: int = 2
    plan_wait_s: float = 120.0
    examples_dir: Path | None = None
    warm: bool = True  # start the planning worker at start-up (not on the first plan)

    def __post_init__(self) -> None:
        if self.token is not None and len(self.token) < MIN_TOKEN_CHARS:
            raise ValueError(f"the token must have at least {MIN_TOKEN_CHARS} characters")
        if not self.loopback_only and self.token is None:
            raise ValueError("serving off loopback needs a token (--token-file)")


class Service:
    """What the handlers share: the config, the store, the planner pool and the runs."""

    def __init__(self, config: ServerConfig) -> None:
        self.config = config
        self.store = PlanStore(config.store_dir)
        self.planner = Planner(self.store, config.plan_workers)
        self.runner = Runner(self.store, config.run_workers)
        self.started_s = time.time()
        # warm answers: a body seen before (same bytes, media type, method, firmware) names its plan without being
        # parsed again, and a stored plan's answer is serialised once (plans never change once stored). Both are
        # touched on the event loop's thread only.
        self._bodies: OrderedDict[str, str] = OrderedDict()
        self._answers: dict[str, bytes] = {}

    def known_body(self, key: str) -> str | None:
        pid = self._bodies.get(key)
        if pid is not None:
            self._bodies.move_to_end(key)
        return pid

    def remember_body(self, key: str, plan_id: str) -> None:
        self._bodies[key] = plan_id
        while len(self._bodies) > BODY_CACHE_SIZE:
            self._bodies.popitem(last=False)

    def stored_answer(self, plan_id: str) -> Response:
        """The 200 answer for a stored plan (cached: true)."""
        data = self._answers.get(plan_id)
        if data is None:
            data = json.dumps(_plan_view(self.store.plan_info(plan_id), cached=True), separators=(",", ":")).encode()
            self._answers[plan_id] = data
        return Response(data, media_type="application/json")

    def close(self) -> None:
        self.runner.close()
        self.planner.close()


# -- the guard in front of every request -------------------------------------------------------------------------
class Guard:
    """Host, origin, token and body-size checks before the app sees a request; security headers on every answer."""

    def __init__(self, app: ASGIApp, config: ServerConfig) -> None:
        self.app = app
        self.config = config
        self._token = None if config.token is None else config.token.encode("utf-8")
        self._cookie = None if config.token is None else session_cookie(config.token).encode("ascii")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_secured(message: Message) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), *_SECURITY_HEADERS]}
            await send(message)

        headers = Headers(scope=scope)
        refusal = self._refusal(scope, headers)
        if refusal is not None:
            await refusal(scope, receive, send_secured)
            return
        await self.app(scope, receive, send_secured)

    def _refusal(self, scope: Scope, headers: Headers) -> Response | None:
        host = headers.get("host", "")
        if self.config.loopback_only and _hostname(host) not in LOOPBACK_NAMES:
            return _error(400, f"Host {host[:80]!r} is not this service's address (it serves loopback only)")
        method, path = scope["method"], scope["path"]
        length = headers.get("content-length")
        if length is not None and not length.strip().isdigit():
            return _error(400, f"Content-Length {length[:20]!r} is not a number of bytes")
        if length is not None and int(length) > self.config.max_body_bytes:
            return _error(413, f"request body of {length[:20]} bytes is over the limit of "
                               f"{self.config.max_body_bytes} bytes")
        origin = headers.get("origin")
        if method not in _SAFE_METHODS and origin is not None and origin != "null":
            if urlsplit(origin).netloc.lower() != host.lower():
                return _error(403, f"cross-origin {method} refused (Origin {origin[:80]!r} is not this service)")
        if self._token is not None and path != "/login" and not self._authorized(headers):
            if method == "GET" and "text/html" in headers.get("accept", ""):
                return HTMLResponse(_LOGIN_PAGE.format(note=""), status_code=401)
            return _error(401, "missing or wrong token: send Authorization: Bearer <token>",
                          {"WWW-Authenticate": 'Bearer realm="gcs-planner"'})
        return None

    def _authorized(self, headers: Headers) -> bool:
        assert self._token is not None
        auth = headers.get("authorization", "")
        if auth[:7].lower() == "bearer " and hmac.compare_digest(auth[7:].strip().encode("utf-8"), self._token):
            return True
        for part in headers.get("cookie", "").split(";"):
            name, _, value = part.strip().partition("=")
            if name == COOKIE and self._cookie is not None and hmac.compare_digest(value.encode("utf-8"),
                                                                                     self._cookie):
                return True
        return False


_LOGIN_PAGE = """<!doctype html><html lang="en"><head><meta charset="utf-8"><title>gcs-planner: sign in</title>
<link rel="icon" href="data:,"></head><body><h1>gcs-planner</h1><p>This service needs its token.{note}</p>
<form method="post" action="/login"><label>token <input type="password" name="token" autofocus></label>
<button type="submit">sign in</button></form></body></html>"""


def session_cookie(token: str) -> str:
    """The console's cookie value: derived from the token (HMAC-SHA256), so the browser never stores the token."""
    return hmac.new(token.encode("utf-8"), b"gcs-planner console session", hashlib.sha256).hexdigest()


def _hostname(host: str) -> str:
    """'127.0.0.1:8000' -> '127.0.0.1', '[::1]:8000' -> '[::1]'."""
    host = host.strip().lower()
    if host.startswith("["):
        return host.split("]", 1)[0] + "]"
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def _error(status: int, message: str, headers: dict[str, str] | None = None, **extra: Any) -> JSONResponse:
    return JSONResponse({"error": HTTPStatus(status).phrase, "message": message, **extra}, status_code=status,
                        headers=headers)


# -- helpers ---------------------------------------------------------------------------------------------------
def _svc(request: Request) -> Service:
    return request.app.state.service  # type: ignore[no-any-return]


async def _body(request: Request) -> bytes:
    """The body, read up to the limit (a chunked body has no Content-Length for the guard to see)."""
    limit = _svc(request).config.max_body_bytes
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise HTTPException(413, f"request body is over the limit of {limit} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


async def _json_body(request: Request, allowed: tuple[str, ...]) -> dict[str, Any]:
    raw = await _body(request)
    if not raw.strip():
        return {}
    try:
        data = json.loads(raw.decode("utf-8"))
    except (ValueError, RecursionError) as exc:
        raise HTTPException(400, f"the request body is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise HTTPException(400, "the request body must be a JSON object")
    for key in data:
        if key not in allowed:
            raise HTTPException(400, f"unknown key {str(key)[:40]!r} (known: {', '.join(allowed)})")
    return data


def _flag(value: str | None) -> bool:
    return (value or "").lower() in ("1", "true", "yes")


def _number(data: dict[str, Any], key: str, default: float, lo: float, hi: float) -> float:
    v = data.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not (lo < v <= hi):
        raise HTTPException(400, f"{key} must be a number in ({lo:g}, {hi:g}], got {v!r}")
    return float(v)


def _plan_view(info: dict[str, Any], **extra: Any) -> dict[str, Any]:
    pid = info["id"]
    return {**info, "status": "ready", **extra,
            "links": {"self": f"/api/plans/{pid}", "files": {n: f"/api/plans/{pid}/files/{n}" for n in info["files"]},
                      "verify": f"/api/plans/{pid}/verify", "check": f"/api/plans/{pid}/check",
                      "fly": f"/api/plans/{pid}/fly", "upload": f"/api/plans/{pid}/upload",
                      "console": f"/#/plans/{pid}"}}


def _flyable(info: dict[str, Any]) -> None:
    """409 unless the plan verified (trajectories and modelled flight) and became missions."""
    if info.get("verified") is not True:
        raise HTTPException(409, f"plan {info['id']} did not pass the independent verifier: it is never uploaded or "
                                 f"flown (GET /api/plans/{info['id']}/verify)")
    if info.get("flight_verified") is False:
        raise HTTPException(409, f"plan {info['id']}: its missions, flown as the firmware flies them (modelled), "
                                 f"break the rules: it is never uploaded or flown")
    if info.get("export_error"):
        raise HTTPException(409, f"plan {info['id']} has no missions: {info['export_error']}")


# -- console ---------------------------------------------------------------------------------------------------
async def console(request: Request) -> Response:
    return FileResponse(CONSOLE_DIR / "index.html", media_type="text/html", headers={"Cache-Control": "no-store"})


async def login(request: Request) -> Response:
    """The console's sign-in: the token from a form (or JSON) becomes an HttpOnly, SameSite=Strict cookie."""
    svc = _svc(request)
    raw = await _body(request)
    token = ""
    if "json" in request.headers.get("content-type", ""):
        try:
            token = str(json.loads(raw.decode("utf-8")).get("token", ""))
        except (ValueError, AttributeError, RecursionError):
            token = ""
    else:
        token = (parse_qs(raw.decode("utf-8", "replace")).get("token") or [""])[0]
    expected = svc.config.token
    if expected is None:
        return RedirectResponse("/", status_code=303)
    if not hmac.compare_digest(token.encode("utf-8"), expected.encode("utf-8")):
        return HTMLResponse(_LOGIN_PAGE.format(note=" That token is wrong."), status_code=401)
    resp = RedirectResponse("/", status_code=303)
    resp.set_cookie(COOKIE, session_cookie(expected), httponly=True, samesite="strict", path="/",
                    secure=request.url.scheme == "https")
    return resp


# -- plans -----------------------------------------------------------------------------------------------------
async def health(request: Request) -> Response:
    svc = _svc(request)
    return JSONResponse({"ok": True, "plans": len(svc.store.plans()), "uptime_s": round(time.time() - svc.started_s, 1),
                         "auth": svc.config.token is not None, "max_body_bytes": svc.config.max_body_bytes})


async def post_plan(request: Request) -> Response:
    svc = _svc(request)
    body = await _body(request)
    q = request.query_params
    content_type = request.headers.get("content-type")
    method, firmware = q.get("method", "trsco"), q.get("firmware", "ardupilot")
    key = hashlib.sha256(b"\0".join(x.encode() for x in (media_type(content_type), method, firmware)) + b"\0" + body
                         ).hexdigest()
    known = svc.known_body(key)
    if known is not None and svc.store.has_plan(known):  # these bytes were validated before: the same plan
        return svc.stored_answer(known)
    try:
        document = decode_document(body, content_type)
    except ValueError as exc:  # neither TOML nor JSON (a bad TOML or JSON body is a ScenarioError: 400)
        raise HTTPException(415, str(exc)) from None
    posted = validate(document, method, firmware)
    svc.remember_body(key, posted.plan_id)
    if svc.store.has_plan(posted.plan_id):
        return svc.stored_answer(posted.plan_id)
    try:
        job = svc.planner.submit(posted)
    except RuntimeError as exc:
        raise HTTPException(503, str(exc)) from None
    if job is None:  # stored meanwhile
        return svc.stored_answer(posted.plan_id)
    if _flag(q.get("wait")) and not job.settled.done():
        try:
            await asyncio.wait_for(asyncio.shield(asyncio.wrap_future(job.settled)), svc.config.plan_wait_s)
        except TimeoutError:
            pass
    return _job_answer(svc, job.plan_id)


def _job_answer(svc: Service, plan_id: str) -> Response:
    if svc.store.has_plan(plan_id):
        return JSONResponse(_plan_view(svc.store.plan_info(plan_id), cached=False), status_code=201)
    job = svc.planner.job(plan_id)
    if job is None:
        raise HTTPException(500, f"plan {plan_id}: the planning job vanished")
    view = job.to_json()
    if job.status == "failed":
        status = 422 if job.error in ("PlanningError", "SolverError", "EncodingError") else (
            400 if job.error == "ScenarioError" else 500)
        return _error(status, job.message, error_kind=job.error, id=plan_id)
    return JSONResponse({**view, "links": {"self": f"/api/plans/{plan_id}"}}, status_code=202)


async def list_plans(request: Request) -> Response:
    return JSONResponse({"plans": [_plan_view(i) for i in _svc(request).store.plans()]})


async def get_plan(request: Request) -> Response:
    svc = _svc(request)
    plan_id = check_plan_id(request.path_params["plan_id"])
    if svc.store.has_plan(plan_id):
        return JSONResponse(_plan_view(svc.store.plan_info(plan_id)))
    job = svc.planner.job(plan_id)
    if job is None:
        raise NotFound(f"no plan {plan_id} in the store")
    return JSONResponse(job.to_json())


async def get_file(request: Request) -> Response:
    path = _svc(request).store.plan_file(request.path_params["plan_id"], request.path_params["name"])
    media = _MEDIA.get(path.suffix, "application/octet-stream")
    return FileResponse(path, media_type=media)


def _verify(plan_dir: Path) -> dict[str, Any]:
    from gcs_planner.planning.trajectories import read_plan
    from gcs_planner.planning.verify import verify_plan

    t0 = time.perf_counter()
    plan = read_plan(plan_dir / "trajectories.json")
    report = verify_plan(plan)
    flown = None
    if plan.flight is not None:
        from gcs_planner.flight.fit import check_flight

        flown = check_flight(plan)

    def short(r: Any) -> dict[str, Any]:
        out = r.to_json()
        out["violation_count"] = len(out["violations"])
        out["violations"] = out["violations"][:50]
        return out

    return {"ok": report.ok and (flown is None or flown.ok),
            "stored_verified": None if plan.metrics is None else plan.metrics.verified,
            "trajectories": short(report), "flight": None if flown is None else short(flown),
            "verify_s": round(time.perf_counter() - t0, 4)}


async def verify(request: Request) -> Response:
    plan_dir = _svc(request).store.plan_dir(request.path_params["plan_id"])
    return JSONResponse(json_safe(await run_in_threadpool(_verify, plan_dir)))


async def check(request: Request) -> Response:
    from gcs_planner.errors import FileFormatError
    from gcs_planner.mission.checks import check_dir

    plan_dir = _svc(request).store.plan_dir(request.path_params["plan_id"])
    try:
        report = await run_in_threadpool(check_dir, plan_dir)
    except FileFormatError as exc:
        raise HTTPException(409, f"the plan cannot be checked: {exc}") from None
    return JSONResponse(json_safe(report.to_json()))


# -- runs ------------------------------------------------------------------------------------------------------
def _run_answer(run: Any) -> JSONResponse:
    return JSONResponse({**json_safe(run.record(trails=False)),
                         "links": {"self": f"/api/runs/{run.id}", "events": f"/api/runs/{run.id}/events",
                                   "console": f"/#/runs/{run.id}"}}, status_code=202)


async def post_fly(request: Request) -> Response:
    svc = _svc(request)
    info = svc.store.plan_info(request.path_params["plan_id"])
    data = await _json_body(request, ("speedup",))
    speedup = _number(data, "speedup", DEFAULT_SPEEDUP, 0.0, MAX_SPEEDUP)
    _flyable(info)
    return _run_answer(svc.runner.start(info["id"], KIND_FLY, {"speedup": speedup, "sim": "stub"}))


async def post_upload(request: Request) -> Response:
    from gcs_planner.link.connection import parse_connection
    from gcs_planner.service.results import MAX_FLIGHT_S, MAX_WAIT_S

    svc = _svc(request)
    info = svc.store.plan_info(request.path_params["plan_id"])
    data = await _json_body(request, ("vehicles", "fly", "mission_only", "stall_s", "flight_timeout_s"))
    vehicles = data.get("vehicles")
    if not isinstance(vehicles, dict) or not vehicles:
        raise HTTPException(400, 'vehicles must name at least one vehicle: {"<id>": "udpout:HOST:PORT", ...}')
    known = {str(v) for v in info.get("vehicles", [])}
    for vid, conn in vehicles.items():
        if vid not in known:
            raise HTTPException(400, f"vehicles: the plan has no vehicle {str(vid)[:20]!r} (vehicles: "
                                     f"{', '.join(sorted(known, key=int))})")
        if not isinstance(conn, str):
            raise HTTPException(400, f"vehicles.{vid} must be a connection string, got {conn!r}")
        try:
            parse_connection(conn)
        except LinkError as exc:
            raise HTTPException(400, f"vehicles.{vid}: {exc}") from None
    for key in ("fly", "mission_only"):
        if not isinstance(data.get(key, False), bool):
            raise HTTPException(400, f"{key} must be true or false")
    params: dict[str, Any] = {"vehicles": {str(k): v for k, v in vehicles.items()}, "fly": data.get("fly", False),
                              "mission_only": data.get("mission_only", False)}
    if "stall_s" in data:
        params["stall_s"] = _number(data, "stall_s", 10.0, 0.0, MAX_WAIT_S)
    if data.get("flight_timeout_s") is not None:
        params["flight_timeout_s"] = _number(data, "flight_timeout_s", 600.0, 0.0, MAX_FLIGHT_S)
    _flyable(info)
    return _run_answer(svc.runner.start(info["id"], KIND_UPLOAD, params))


async def list_runs(request: Request) -> Response:
    svc = _svc(request)
    out = []
    for rec in svc.store.runs():
        run = svc.runner.get(rec["id"])
        out.append(json_safe(run.record(trails=False)) if run is not None else
                   {k: v for k, v in rec.items() if k not in ("trails", "result")})
    return JSONResponse({"runs": out})


async def get_run(request: Request) -> Response:
    svc = _svc(request)
    run_id = check_run_id(request.path_params["run_id"])
    run = svc.runner.get(run_id)
    if run is not None:
        return JSONResponse(json_safe(run.record()))
    return JSONResponse(svc.store.run_record(run_id))


def _sse(event: str, data: Any, event_id: int | None = None) -> str:
    head = f"event: {event}\n" + (f"id: {event_id}\n" if event_id is not None else "")
    return head + "data: " + json.dumps(json_safe(data), separators=(",", ":")) + "\n\n"


async def run_events(request: Request) -> Response:
    """Server-sent events: `state` (the run's phase and the fleet's live state) at every change, `done` at the
    end (then the stream closes: a console that reconnects gets `done` at once)."""
    svc = _svc(request)
    run_id = check_run_id(request.path_params["run_id"])
    run = svc.runner.get(run_id)
    stored = None if run is not None else svc.store.run_record(run_id)

    async def stream() -> AsyncIterator[str]:
        yield "retry: 3000\n\n"
        if run is None:
            yield _sse("done", {k: v for k, v in (stored or {}).items() if k != "trails"})
            return
        last, quiet_since = -1, time.monotonic()
        while True:
            stamp = run.stamp()
            if run.finished:  # its final state is in `done`
                yield _sse("done", run.record(trails=False), stamp)
                return
            if stamp != last:
                last, quiet_since = stamp, time.monotonic()
                rec = run.record(trails=False)
                yield _sse("state", {k: rec.get(k) for k in ("id", "status", "phase", "error", "kind", "live")}, stamp)
            if time.monotonic() - quiet_since > KEEPALIVE_S:
                quiet_since = time.monotonic()
                yield ": keep-alive\n\n"
            await asyncio.sleep(EVENT_POLL_S)

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})


# -- examples --------------------------------------------------------------------------------------------------
def _examples_dir(svc: Service) -> Path | None:
    d = svc.config.examples_dir
    if d is None:
        from gcs_planner.service.fly import default_scenario_path

        d = default_scenario_path().resolve().parent
    return d if d.is_dir() else None


async def examples(request: Request) -> Response:
    d = _examples_dir(_svc(request))
    names = [] if d is None else sorted(p.name for p in d.glob("*.toml") if _EXAMPLE_RE.fullmatch(p.name))
    return JSONResponse({"examples": names})


async def example(request: Request) -> Response:
    name = request.path_params["name"]
    d = _examples_dir(_svc(request))
    if not _EXAMPLE_RE.fullmatch(name) or d is None or not (d / name).is_file():
        raise NotFound(f"no example scenario {name[:60]!r}")
    return FileResponse(d / name, media_type="application/toml")


# -- errors ----------------------------------------------------------------------------------------------------
async def _on_http(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, HTTPException)
    return _error(exc.status_code, str(exc.detail), dict(exc.headers) if exc.headers else None)


async def _on_planner(request: Request, exc: Exception) -> Response:
    status = 422 if isinstance(exc, PlanningError) else 400
    return _error(status, str(exc), error_kind=type(exc).__name__)


async def _on_bad_id(request: Request, exc: Exception) -> Response:
    return _error(400, str(exc))


async def _on_not_found(request: Request, exc: Exception) -> Response:
    return _error(404, str(exc))


async def _on_crash(request: Request, exc: Exception) -> Response:
    return _error(500, f"internal error: {type(exc).__name__}")


def create_app(config: ServerConfig) -> Starlette:
    """The ASGI app over a store at config.store_dir (made if missing; its plans and runs are loaded now)."""
    service = Service(config)

    @asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        if config.warm:
            service.planner.warm()
        try:
            yield
        finally:
            service.close()

    routes = [
        Route("/", console, methods=["GET"]),
        Route("/login", login, methods=["POST"]),
        Mount("/console", app=StaticFiles(directory=CONSOLE_DIR), name="console"),
        Route("/api/health", health, methods=["GET"]),
        Route("/api/examples", examples, methods=["GET"]),
        Route("/api/examples/{name}", example, methods=["GET"]),
        Route("/api/plans", list_plans, methods=["GET"]),
        Route("/api/plans", post_plan, methods=["POST"]),
        Route("/api/plans/{plan_id}", get_plan, methods=["GET"]),
        Route("/api/plans/{plan_id}/files/{name}", get_file, methods=["GET"]),
        Route("/api/plans/{plan_id}/verify", verify, methods=["GET"]),
        Route("/api/plans/{plan_id}/check", check, methods=["GET"]),
        Route("/api/plans/{plan_id}/fly", post_fly, methods=["POST"]),
        Route("/api/plans/{plan_id}/upload", post_upload, methods=["POST"]),
        Route("/api/runs", list_runs, methods=["GET"]),
        Route("/api/runs/{run_id}", get_run, methods=["GET"]),
        Route("/api/runs/{run_id}/events", run_events, methods=["GET"]),
    ]
    handlers = {HTTPException: _on_http, PlannerError: _on_planner, BadId: _on_bad_id, NotFound: _on_not_found,
                Exception: _on_crash}
    app = Starlette(routes=routes, middleware=[Middleware(Guard, config=config)],
                    exception_handlers=handlers, lifespan=lifespan)  # type: ignore[arg-type]
    app.state.service = service
    return app
