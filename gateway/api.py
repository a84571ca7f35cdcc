"""The operator's REST API, live telemetry WebSocket, metrics and dashboard (FastAPI).

Built by :func:`create_app` (no import-time globals); the state and commands
live in :class:`gateway.service.GatewayService`, this module only does HTTP.
OpenAPI at ``/openapi.json``, interactive docs at ``/docs``.

Authentication (``docs/operator.md``):

* every mutating endpoint, ``GET /api/audit`` and ``/ws/telemetry`` need a
  bearer token; the others (status, scenarios, events, metrics, healthz,
  the dashboard page) are read-only and open, on a loopback bind by default;
* the **operator token** may do everything; the optional **abort token** may
  only abort (and watch): a low-privilege credential for a stop station, so
  that an abort is never blocked by who holds the full token;
* tokens are compared with :func:`secrets.compare_digest` (both candidates,
  every time); no token ever reaches a log, a URL or the audit file;
* 401: no token, not a bearer token, or an unknown one (``WWW-Authenticate:
  Bearer``); 403: a valid token without the right (the abort token on arm);
  429: too many failed attempts from one client (valid tokens are never
  rate-limited, so a flood of bad tokens cannot lock out an abort).

Status codes of commands: 200 done; 409 a precondition is unmet (``reasons``
names each); 404 unknown scenario; 422 invalid input; 503 an abort that
could not be published (the bus is down: use the hardware stop).
"""

import asyncio
import contextlib
import json
import logging
import math
import os
import pathlib
import secrets
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

from fastapi import Depends, FastAPI, Path, Query, Request, Security, WebSocket, WebSocketDisconnect
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.security import HTTPBearer
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field

from gateway.config import ApiSection, CellConfig
from gateway.service import (
    AuditEntry,
    CommandResult,
    EventOut,
    FlightResultOut,
    GatewayService,
    StatusOut,
    UnknownScenario,
)
from hilmsg.command import SEED_MAX
from hilmsg.errors import ConfigError, NotReady

log = logging.getLogger(__name__)

STATIC_DIR = pathlib.Path(__file__).parent / "static"
WS_AUTH_TIMEOUT_S = 5.0
WS_CLOSE_UNAUTHENTICATED = 4401
WS_CLOSE_FORBIDDEN = 4403

Role = Literal["operator", "abort"]


# --- credentials -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Credentials:
    """The bearer tokens of a running gateway (never printed by ``repr``)."""

    token: str = field(repr=False)
    source: str = "given"
    abort_token: str | None = field(default=None, repr=False)
    abort_source: str | None = None

    def __post_init__(self) -> None:
        if len(self.token) < 8:
            raise ConfigError("api token: use at least 8 characters")
        if self.abort_token is not None:
            if len(self.abort_token) < 8:
                raise ConfigError("api abort token: use at least 8 characters")
            if secrets.compare_digest(self.abort_token.encode(), self.token.encode()):
                raise ConfigError("api abort token must differ from the operator token")


def resolve_credentials(api: ApiSection, environ: Mapping[str, str] = os.environ) -> Credentials:
    """Tokens from the cell's ``[api]`` section: token / token_file / $token_env, and the abort
    token from ``$abort_token_env``. A token generated for this run must be shown to the
    operator by the caller (``credentials.token``), once, never logged."""
    token, source = api.resolve_token()
    abort = environ.get(api.abort_token_env) if api.abort_token_env else None
    return Credentials(
        token=token,
        source=source,
        abort_token=abort or None,
        abort_source=f"${api.abort_token_env}" if abort else None,
    )


@dataclass(frozen=True)
class Principal:
    role: Role
    who: str  # for the audit: "<name> (<role> token, <client>)"


class _FailureLimiter:
    """Failed authentications per client in a sliding window (valid tokens bypass it)."""

    def __init__(self, limit: int, window_s: float, clock: Callable[[], float]) -> None:
        self.limit = limit
        self.window_s = window_s
        self._clock = clock
        self._fails: dict[str, deque[float]] = {}
        self.total = 0

    def blocked(self, client: str) -> bool:
        q = self._fails.get(client)
        if not q:
            return False
        now = self._clock()
        while q and now - q[0] > self.window_s:
            q.popleft()
        return len(q) >= self.limit

    def fail(self, client: str) -> None:
        self.total += 1
        q = self._fails.setdefault(client, deque())
        q.append(self._clock())
        while len(q) > self.limit:
            q.popleft()
        if len(self._fails) > 10_000:  # bounded memory under a spray of addresses
            self._fails.clear()


class ApiError(Exception):
    def __init__(self, status: int, detail: str, headers: dict[str, str] | None = None) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.headers = headers or {}


# --- request / response models -----------------------------------------------------------------


class ErrorOut(BaseModel):
    detail: str = Field(description="what went wrong, for a person")
    reasons: list[str] | None = Field(None, description="each unmet precondition (409)")


class SelectRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9._-]+$")
    overrides: dict[str, Any] = Field(
        default_factory=dict, description='field → value, e.g. {"duration_s": 25}'
    )
    seed: int = Field(
        0,
        ge=0,
        le=SEED_MAX,
        description="the realisation: sea, dispersions, the loop's sensor noise (as "
        "`hilgw montecarlo --seed`); 0 is the scenario's nominal run",
    )


class AbortRequest(BaseModel):
    reason: str = Field("", max_length=200)


class ScenarioOut(BaseModel):
    name: str
    description: str


class ScenarioDetail(BaseModel):
    name: str
    details: dict[str, Any]


class Health(BaseModel):
    ok: bool
    cell: str


_ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorOut, "description": "the body cannot be parsed (not UTF-8 JSON)"},
    401: {"model": ErrorOut, "description": "no token, or not a valid one"},
    422: {"model": ErrorOut, "description": "invalid input"},
    429: {"model": ErrorOut, "description": "too many failed authentications"},
}
_FORBIDDEN: dict[int | str, dict[str, Any]] = {
    403: {"model": ErrorOut, "description": "the abort token may only abort"}
}
_CONFLICT: dict[int | str, dict[str, Any]] = {
    409: {"model": ErrorOut, "description": "a precondition is unmet; `reasons` names each"}
}


# --- metrics -----------------------------------------------------------------------------------


class _Metrics:
    """Prometheus text from the service's status at scrape time (own registry, no server)."""

    def __init__(self, service: GatewayService, app_state: Any, recorder: Any) -> None:
        from prometheus_client import CollectorRegistry

        self.registry = CollectorRegistry(auto_describe=False)
        self._service = service
        self._state = app_state
        self._recorder = recorder
        self.registry.register(self)

    def describe(self) -> list[Any]:
        return []

    def collect(self) -> Iterator[Any]:
        from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily

        st = self._service.status()

        def gauge(name: str, doc: str, value: float) -> Any:
            return GaugeMetricFamily(name, doc, value=value)

        yield gauge("hilgw_armed", "1 while the loop reports armed", float(st.armed))
        yield gauge("hilgw_ready", "1 when arming would be accepted", float(st.ready))
        yield gauge("hilgw_unmet_preconditions", "unmet arming preconditions", len(st.unmet))
        yield gauge("hilgw_abort_latched", "1 while an abort is latched", float(st.abort.latched))
        phase = GaugeMetricFamily("hilgw_phase", "1 for the current phase", labels=["phase"])
        phase.add_metric([st.phase], 1.0)
        yield phase
        alive = GaugeMetricFamily(
            "hilgw_process_alive", "liveliness token present", labels=["process"]
        )
        for p in st.processes:
            alive.add_metric([p.name], float(bool(p.alive)))
        yield alive
        codes = {"OK": 0, "DEGRADED": 1, "FAULT": 2, "OFFLINE": 3, "UNKNOWN": 4}
        health = GaugeMetricFamily(
            "hilgw_device_health",
            "0 OK, 1 DEGRADED, 2 FAULT, 3 OFFLINE, 4 UNKNOWN (stale or never)",
            labels=["device"],
        )
        for d in st.devices:
            health.add_metric([d.device], float(codes.get(d.state, 4)))
        yield health
        if st.loop is not None:
            lp = st.loop
            yield CounterMetricFamily("hilgw_loop_cycles", "loop cycles", value=lp.cycles)
            yield CounterMetricFamily(
                "hilgw_loop_missed_deadlines", "missed deadlines", value=lp.missed_deadlines
            )
            yield gauge(
                "hilgw_loop_lateness_p99_seconds", "p99 lateness", lp.lateness_us_p99 * 1e-6
            )
            yield gauge("hilgw_loop_compute_p99_seconds", "p99 compute", lp.compute_us_p99 * 1e-6)
            yield gauge("hilgw_loop_status_age_seconds", "age of the LoopStatus", lp.age_s)
        yield CounterMetricFamily(
            "hilgw_commands_sent", "MissionCommands published", value=st.commands_sent
        )
        yield CounterMetricFamily(
            "hilgw_auth_failures", "failed authentications", value=self._state.limiter.total
        )
        rec = self._recorder
        if rec is not None:
            s = rec.stats()
            yield CounterMetricFamily("hilgw_recorder_messages", "recorded", value=s.messages)
            yield CounterMetricFamily(
                "hilgw_recorder_dropped", "dropped (queue full)", value=s.dropped
            )
            yield gauge("hilgw_recorder_queue_depth", "queued for writing", s.queue_depth)
            yield gauge("hilgw_recording", "1 while recording", float(s.recording is not None))


# --- the app -----------------------------------------------------------------------------------


def _friendly(errors: list[Any]) -> str:
    parts = []
    for err in errors[:5]:
        loc = ".".join(str(x) for x in err.get("loc", ()) if x != "body") or "request"
        parts.append(f"{loc}: {err.get('msg', 'invalid')}")
    return "invalid input: " + "; ".join(parts)


def create_app(
    service: GatewayService,
    config: CellConfig | ApiSection | None = None,
    *,
    credentials: Credentials | None = None,
    recorder: Any = None,
    static_dir: pathlib.Path | None = STATIC_DIR,
    telemetry_period_s: float = 0.05,
    auth_failure_limit: int = 20,
    auth_failure_window_s: float = 60.0,
    clock: Callable[[], float] = time.monotonic,
) -> FastAPI:
    """The gateway's FastAPI app over ``service``.

    ``credentials`` default to :func:`resolve_credentials` of ``config``'s
    ``[api]`` section (a generated token is then in ``app.state.credentials``
    for the caller to show). ``recorder`` (a :class:`gateway.recorder.Recorder`)
    only feeds the metrics. ``static_dir`` holds the dashboard (None: no page).
    """
    api = config.api if isinstance(config, CellConfig) else (config or ApiSection())
    creds = credentials if credentials is not None else resolve_credentials(api)
    token_b = creds.token.encode()
    abort_b = creds.abort_token.encode() if creds.abort_token else None

    app = FastAPI(
        title="hil-gateway",
        version="1",
        description="Operator API of a HIL cell: status, scenarios, arm, abort, reset, "
        "telemetry. Mutating endpoints need `Authorization: Bearer <token>`.",
    )
    app.state.service = service
    app.state.credentials = creds
    limiter = _FailureLimiter(auth_failure_limit, auth_failure_window_s, clock)
    app.state.limiter = limiter
    metrics = _Metrics(service, app.state, recorder)
    bearer = HTTPBearer(auto_error=False, description="the operator token or the abort token")

    def _client(request: Request | WebSocket) -> str:
        return request.client.host if request.client else "unknown"

    def _check_token(given: str, client: str, name: str) -> Principal | None:
        g = given.encode()
        # Both comparisons, always: the time taken says nothing about which token it was.
        full = secrets.compare_digest(g, token_b)
        abort = secrets.compare_digest(g, abort_b) if abort_b is not None else False
        if full:
            return Principal("operator", f"{name or 'operator'} (operator token, {client})")
        if abort:
            return Principal("abort", f"{name or 'abort station'} (abort token, {client})")
        return None

    def _authenticate(request: Request, action: str) -> Principal:
        client = _client(request)
        header = request.headers.get("authorization", "")
        scheme, _, value = header.partition(" ")
        name = request.headers.get("x-operator", "")[:40]
        if not header:
            why = "missing bearer token"
        elif scheme.lower() != "bearer" or not value.strip():
            why = "expected 'Authorization: Bearer <token>'"
        else:
            p = _check_token(value.strip(), client, name)
            if p is not None:
                return p
            why = "invalid token"
        if limiter.blocked(client):
            raise ApiError(429, "too many failed authentications; wait", {"Retry-After": "60"})
        limiter.fail(client)
        log.warning("auth failure from %s on %s: %s", client, action, why)
        service.note_denied(f"unauthenticated ({client})", action, why)
        raise ApiError(401, why, {"WWW-Authenticate": "Bearer"})

    Bearer = Annotated[Any, Security(bearer)]

    def operator(request: Request, _c: Bearer) -> Principal:
        p = _authenticate(request, f"{request.method} {request.url.path}")
        if p.role != "operator":
            service.note_denied(p.who, f"{request.method} {request.url.path}", "abort token")
            raise ApiError(403, "this token may only abort; use the operator token")
        return p

    def any_token(request: Request, _c: Bearer) -> Principal:
        return _authenticate(request, f"{request.method} {request.url.path}")

    Operator = Annotated[Principal, Depends(operator)]
    AnyToken = Annotated[Principal, Depends(any_token)]

    # --- error mapping -----------------------------------------------------------------

    @app.exception_handler(ApiError)
    async def _api_error(_r: Request, exc: ApiError) -> JSONResponse:
        body = ErrorOut(detail=exc.detail).model_dump(exclude_none=True)
        return JSONResponse(body, status_code=exc.status, headers=exc.headers or None)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_r: Request, exc: RequestValidationError) -> JSONResponse:
        errors = list(exc.errors())
        body = {"detail": _friendly(errors), "errors": jsonable_encoder(errors)}
        return JSONResponse(body, status_code=422)

    @app.exception_handler(NotReady)
    async def _not_ready(_r: Request, exc: NotReady) -> JSONResponse:
        return JSONResponse(ErrorOut(detail=str(exc), reasons=exc.reasons).model_dump(), 409)

    @app.exception_handler(UnknownScenario)
    async def _unknown(_r: Request, exc: UnknownScenario) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(ConfigError)
    async def _config(_r: Request, exc: ConfigError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=422)

    # --- read-only ---------------------------------------------------------------------

    @app.get("/healthz", response_model=Health, tags=["meta"])
    def healthz() -> Health:
        """Liveness of the HTTP service itself."""
        return Health(ok=True, cell=service.keys.cell)

    @app.get("/api/status", response_model=StatusOut, tags=["status"])
    def status() -> StatusOut:
        """Phase, armed, each process and device, loop statistics, unmet preconditions."""
        return service.status()

    @app.get("/api/scenarios", response_model=list[ScenarioOut], tags=["scenarios"])
    def scenarios() -> list[ScenarioOut]:
        return [ScenarioOut(name=s.name, description=s.description) for s in service.scenarios()]

    @app.get(
        "/api/scenarios/{name}",
        response_model=ScenarioDetail,
        tags=["scenarios"],
        responses={404: {"model": ErrorOut}, 422: {"model": ErrorOut}},
    )
    def scenario(name: Annotated[str, Path(min_length=1, max_length=100)]) -> ScenarioDetail:
        return ScenarioDetail(name=name, details=service.scenario(name))

    @app.get(
        "/api/events",
        response_model=list[EventOut],
        tags=["status"],
        responses={422: {"model": ErrorOut}},
    )
    def events(
        since: Annotated[int, Query(ge=-1, le=2**62, description="events after this seq")] = -1,
        limit: Annotated[int, Query(ge=1, le=1000)] = 200,
    ) -> list[EventOut]:
        """Recent mission events (phase transitions with their reason)."""
        return service.events(since, limit)

    @app.get(
        "/api/results",
        response_model=list[FlightResultOut],
        tags=["status"],
        responses={422: {"model": ErrorOut}},
    )
    def results(
        since: Annotated[int, Query(ge=-1, le=2**62, description="results after this seq")] = -1,
        limit: Annotated[int, Query(ge=1, le=100)] = 20,
    ) -> list[FlightResultOut]:
        """The flights on the head's sensors that ended (completed or aborted), newest last,
        each in a simulated run's terms: touchdown error and speeds judged by the scenario's
        criteria, phases, the mission's counters, the estimators' errors (``hilgw montecarlo``'s
        rows; ``hilgw campaign`` reads them)."""
        return service.results(since, limit)

    @app.get("/api/audit", response_model=list[AuditEntry], tags=["status"], responses=_ERRORS)
    def audit(_p: AnyToken, limit: Annotated[int, Query(ge=1, le=5000)] = 200) -> list[AuditEntry]:
        """Who selected, armed, aborted or reset, when, and the result (newest last)."""
        return service.audit(limit)

    @app.get("/metrics", tags=["meta"], response_class=Response)
    def prometheus() -> Response:
        """Prometheus text exposition (scrape this; no separate metrics server is opened)."""
        from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

        return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    # --- commands ----------------------------------------------------------------------

    @app.post(
        "/api/scenario",
        response_model=CommandResult,
        tags=["commands"],
        responses={**_ERRORS, **_FORBIDDEN, **_CONFLICT, 404: {"model": ErrorOut}},
    )
    def select(body: SelectRequest, p: Operator) -> CommandResult:
        """Select a scenario with overrides (only while disarmed); the loop acknowledges it."""
        return service.select_scenario(body.name, body.overrides, p.who, body.seed)

    @app.post(
        "/api/arm",
        response_model=CommandResult,
        tags=["commands"],
        responses={**_ERRORS, **_FORBIDDEN, **_CONFLICT},
    )
    def arm(p: Operator) -> CommandResult:
        """Arm the selected scenario: 409 lists every unmet precondition."""
        return service.arm(p.who)

    @app.post(
        "/api/abort",
        response_model=CommandResult,
        tags=["commands"],
        responses={**_ERRORS, 503: {"model": ErrorOut, "description": "bus down"}},
        openapi_extra={
            "requestBody": {
                "required": False,
                "content": {"application/json": {"schema": AbortRequest.model_json_schema()}},
            }
        },
    )
    async def abort(request: Request, p: AnyToken) -> Any:
        """Abort: always accepted (operator or abort token), idempotent.

        The body is optional and read leniently: a malformed body never delays an abort.
        """
        reason = ""
        with contextlib.suppress(Exception):
            raw = await request.body()
            if raw:
                data = json.loads(raw)
                if isinstance(data, dict) and isinstance(data.get("reason"), str):
                    reason = data["reason"][:200]
        result = await asyncio.to_thread(service.abort, p.who, reason)
        if result.error:
            return JSONResponse({"detail": f"abort latched but not published: {result.error}"}, 503)
        return result

    @app.post(
        "/api/reset",
        response_model=CommandResult,
        tags=["commands"],
        responses={**_ERRORS, **_FORBIDDEN, **_CONFLICT},
    )
    def reset(p: Operator) -> CommandResult:
        """Back to IDLE, clearing an abort; refused while the vehicle flies (abort first)."""
        return service.reset(p.who)

    # --- telemetry ---------------------------------------------------------------------

    @app.websocket("/ws/telemetry")
    async def telemetry(ws: WebSocket) -> None:
        """Decimated loop state as JSON: ``{"type": "telemetry", "samples": [...]}``.

        Authenticate with ``Authorization: Bearer`` on the upgrade, or (browsers)
        send ``{"token": "..."}`` as the first message within 5 s.
        """
        client = _client(ws)
        header = ws.headers.get("authorization", "")
        principal: Principal | None = None
        if header:
            scheme, _, value = header.partition(" ")
            if scheme.lower() == "bearer":
                principal = _check_token(value.strip(), client, "")
            if principal is None:
                limiter.fail(client)
                log.warning("auth failure from %s on the telemetry socket", client)
                service.note_denied(f"unauthenticated ({client})", "WS /ws/telemetry", "bad token")
                await ws.close(code=WS_CLOSE_UNAUTHENTICATED, reason="invalid token")
                return
        await ws.accept()
        if principal is None:
            try:
                first = await asyncio.wait_for(ws.receive_text(), WS_AUTH_TIMEOUT_S)
                given = json.loads(first).get("token", "")
                if isinstance(given, str) and not limiter.blocked(client):
                    principal = _check_token(given, client, "")
            except (TimeoutError, ValueError, AttributeError, WebSocketDisconnect):
                principal = None
            except Exception:
                principal = None
            if principal is None:
                limiter.fail(client)
                log.warning("auth failure from %s on the telemetry socket", client)
                service.note_denied(
                    f"unauthenticated ({client})", "WS /ws/telemetry", "invalid or missing token"
                )
                with contextlib.suppress(Exception):
                    await ws.send_json({"type": "error", "detail": "invalid or missing token"})
                    await ws.close(code=WS_CLOSE_UNAUTHENTICATED, reason="invalid token")
                return
        await ws.send_json({"type": "hello", "role": principal.role, "cell": service.keys.cell})
        closed = asyncio.Event()

        async def watch() -> None:  # the client's close (or the server's shutdown) ends the loop
            try:
                while (await ws.receive())["type"] != "websocket.disconnect":
                    pass
            except Exception:
                pass
            finally:
                closed.set()

        watcher = asyncio.create_task(watch())
        index = 0
        try:
            while not closed.is_set():
                samples = service.telemetry_since(index)
                if samples:
                    index = int(samples[-1]["index"])
                    await ws.send_text(
                        json.dumps({"type": "telemetry", "samples": _finite(samples)})
                    )
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(closed.wait(), telemetry_period_s)
        except (WebSocketDisconnect, RuntimeError, OSError):
            return
        finally:
            watcher.cancel()

    # --- dashboard ---------------------------------------------------------------------

    if static_dir is not None and static_dir.is_dir():
        index_html = static_dir / "index.html"
        app.mount("/static", StaticFiles(directory=static_dir), name="static")

        @app.get("/", include_in_schema=False)
        def dashboard() -> FileResponse:
            return FileResponse(
                index_html,
                headers={
                    "Content-Security-Policy": "default-src 'self'; connect-src 'self' ws: wss:; "
                    "img-src 'self' data:; frame-ancestors 'none'",
                    "Cache-Control": "no-store",
                },
            )

    return app


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value
