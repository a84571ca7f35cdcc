"""REST API over an in-memory cell: auth on every mutating endpoint and the WS, 409 reasons,
abort with either token and idempotent, invalid input → 4xx, metrics, no secrets in logs."""

from __future__ import annotations

import json
import logging

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from gateway.api import Credentials, create_app, resolve_credentials
from gateway.config import ApiSection
from hilmsg.command import CommandKind, parse_select_argument
from hilmsg.errors import ConfigError
from hilmsg.loop import LoopState
from hilmsg.mission import FlightResult
from tests.gateway.fake_cell import Cell, loop_state

TOKEN = "operator-token-0123456789"
ABORT = "abort-only-token-9876543210"
OP = {"Authorization": f"Bearer {TOKEN}"}
AB = {"Authorization": f"Bearer {ABORT}"}

MUTATING = [
    ("post", "/api/scenario", {"name": "paper"}),
    ("post", "/api/arm", None),
    ("post", "/api/reset", None),
    ("post", "/api/abort", {"reason": "x"}),
]


@pytest.fixture
def cell(tmp_path) -> Cell:
    return Cell(tmp_path)


@pytest.fixture
def client(cell: Cell):
    app = create_app(cell.service, credentials=Credentials(TOKEN, "test", ABORT, "test"))
    with TestClient(app, client=("127.0.0.1", 50000)) as c:
        yield c


@pytest.mark.parametrize(("method", "path", "body"), MUTATING)
def test_mutating_endpoints_need_a_token(client, cell: Cell, method, path, body) -> None:
    for headers, why in [
        ({}, "missing bearer token"),
        ({"Authorization": f"Basic {TOKEN}"}, "expected 'Authorization: Bearer <token>'"),
        ({"Authorization": "Bearer wrong-token-123"}, "invalid token"),
        ({"Authorization": f"Bearer {TOKEN}x"}, "invalid token"),
    ]:
        r = getattr(client, method)(path, json=body, headers=headers)
        assert r.status_code == 401, (path, headers, r.text)
        assert r.json()["detail"] == why
        assert r.headers["www-authenticate"] == "Bearer"
    assert cell.loop.commands == []  # nothing reached the bus


@pytest.mark.parametrize(("method", "path", "body"), MUTATING[:3])
def test_abort_token_may_only_abort(client, cell: Cell, method, path, body) -> None:
    r = getattr(client, method)(path, json=body, headers=AB)
    assert r.status_code == 403
    assert "may only abort" in r.json()["detail"]
    assert cell.loop.commands == []


def test_arm_409_names_each_unmet_precondition(client, cell: Cell) -> None:
    r = client.post("/api/arm", headers=OP)
    assert r.status_code == 409
    reasons = r.json()["reasons"]
    assert "process loop is not alive (liveliness token never seen)" in reasons
    assert "device robot has reported no health" in reasons
    assert "no status from the loop yet" in reasons
    status = client.get("/api/status").json()
    assert status["ready"] is False and status["unmet"] == reasons


def test_select_then_arm_with_operator_name(client, cell: Cell) -> None:
    cell.bring_up()
    r = client.post(
        "/api/scenario",
        json={"name": "paper-moving", "overrides": {"duration_s": 30}},
        headers={**OP, "X-Operator": "alice"},
    )
    assert r.status_code == 200, r.text
    assert r.json()["accepted"] is True
    r = client.post("/api/arm", headers={**OP, "X-Operator": "alice"})
    assert r.status_code == 200, r.text
    assert cell.loop.commands[-1].kind == CommandKind.ARM
    assert cell.loop.commands[-1].issued_by == "alice (operator token, 127.0.0.1)"
    audit = client.get("/api/audit", headers=OP).json()
    assert [a["action"] for a in audit] == ["select_scenario", "arm"]
    assert client.get("/api/status").json()["armed"] is True


def test_select_with_a_seed_reaches_the_loop_and_the_status(client, cell: Cell) -> None:
    cell.bring_up()
    r = client.post(
        "/api/scenario",
        json={"name": "paper-moving", "overrides": {"duration_s": 30}, "seed": 17},
        headers=OP,
    )
    assert r.status_code == 200, r.text
    cmd = cell.loop.commands[-1]
    assert cmd.kind == CommandKind.SELECT_SCENARIO
    assert parse_select_argument(cmd.argument) == ({"duration_s": 30}, 17)
    sel = client.get("/api/status").json()["selection"]
    assert sel["seed"] == 17 and sel["overrides"] == {"duration_s": 30}
    audit = client.get("/api/audit", headers=OP).json()
    assert "seed 17" in audit[-1]["detail"]


def test_flight_results_are_served_newest_last_and_after_a_seq(client, cell: Cell) -> None:
    assert client.get("/api/results").json() == []
    pub = cell.loop_bus.publisher(cell.keys.mission_result, FlightResult)
    for seq, seed in ((1, 4), (2, 5)):
        body = {"seed": seed, "success": seed == 5, "touchdown": None, "outcome": "x"}
        pub.put(FlightResult(0, seq, "calm", seed, seed == 5, json.dumps(body)))
    got = client.get("/api/results").json()
    assert [(r["seq"], r["seed"], r["success"]) for r in got] == [(1, 4, False), (2, 5, True)]
    assert got[1]["result"] == {"seed": 5, "success": True, "touchdown": None, "outcome": "x"}
    assert [r["seq"] for r in client.get("/api/results?since=1").json()] == [2]
    assert client.get("/api/results?limit=0").status_code == 422


def test_abort_with_either_token_is_idempotent_even_without_a_loop(client, cell: Cell) -> None:
    r1 = client.post("/api/abort", json={"reason": "red button"}, headers=AB)
    r2 = client.post("/api/abort", headers=OP)
    r3 = client.post("/api/abort", content=b"{not json", headers=AB)  # never blocks an abort
    assert [r.status_code for r in (r1, r2, r3)] == [200, 200, 200]
    assert all(r.json()["accepted"] for r in (r1, r2, r3))
    assert [c.kind for c in cell.loop.commands] == [CommandKind.ABORT]
    assert cell.loop.commands[0].reason == "red button"
    assert cell.loop.commands[0].issued_by == "abort station (abort token, 127.0.0.1)"
    abort = client.get("/api/status").json()["abort"]
    assert abort["latched"] and abort["count"] == 3


def test_reset_clears_abort(client, cell: Cell) -> None:
    cell.ready()
    client.post("/api/abort", headers=OP)
    assert client.post("/api/arm", headers=OP).status_code == 409
    assert client.post("/api/reset", headers=OP).status_code == 200
    assert client.post("/api/arm", headers=OP).status_code == 200


@pytest.mark.parametrize(
    ("body", "status", "fragment"),
    [
        ({"name": "nope"}, 404, "unknown scenario 'nope'"),
        ({"name": "paper", "overrides": {"mass_kg": 2}}, 422, "'mass_kg': no such field"),
        ({"name": "paper", "overrides": {"duration_s": "long"}}, 422, "duration_s: Input should"),
        ({"name": "paper", "overrides": {"start.p_W_m": [1, 2]}}, 422, "start.p_W_m.2: Field"),
        ({"name": "pa per"}, 422, "name: String should match pattern"),
        ({"name": "paper", "extra": 1}, 422, "extra: Extra inputs are not permitted"),
        ({"overrides": {}}, 422, "name: Field required"),
        ({"name": "paper", "seed": -1}, 422, "seed: Input should be greater than or equal to 0"),
        ({"name": "paper", "seed": 2**31}, 422, "seed: Input should be less than or equal to"),
        ({"name": "paper", "seed": 1.5}, 422, "seed: Input should be a valid integer"),
        ({"name": "paper", "overrides": {"seed": 3}}, 422, "'seed': no such field"),
        ([1, 2], 422, "invalid input"),
    ],
)
def test_invalid_input_is_4xx_with_a_clear_message(client, body, status, fragment) -> None:
    r = client.post("/api/scenario", json=body, headers=OP)
    assert r.status_code == status, r.text
    assert fragment in r.json()["detail"]


def test_malformed_json_and_bad_queries_are_422(client) -> None:
    r = client.post(
        "/api/scenario", content=b"{", headers={**OP, "Content-Type": "application/json"}
    )
    assert r.status_code == 422
    assert client.get("/api/events?limit=0").status_code == 422
    assert client.get("/api/events?since=abc").status_code == 422
    assert client.get("/api/scenarios/nope").status_code == 404


def test_read_only_endpoints(client, cell: Cell) -> None:
    assert client.get("/healthz").json() == {"ok": True, "cell": "lab"}
    names = [s["name"] for s in client.get("/api/scenarios").json()]
    assert {"paper", "paper-moving", "calm", "ss4", "deck-5mps"} <= set(names)
    detail = client.get("/api/scenarios/paper").json()
    assert detail["details"]["ideal"]["approach_duration_s"] == 15.0
    assert "deck.velocity_W_mps" in detail["details"]["overridable"]
    assert client.get("/api/audit").status_code == 401
    assert client.get("/api/audit", headers=AB).status_code == 200
    assert client.get("/docs").status_code == 200
    spec = client.get("/openapi.json").json()
    assert "HTTPBearer" in spec["components"]["securitySchemes"]


def test_metrics_are_prometheus_text(client, cell: Cell) -> None:
    cell.ready()
    client.post("/api/abort", headers={"Authorization": "Bearer bad-token-xyz"})
    text = client.get("/metrics").text
    assert "hilgw_ready 1.0" in text
    assert 'hilgw_process_alive{process="loop"} 1.0' in text
    assert 'hilgw_device_health{device="robot"} 0.0' in text
    assert "hilgw_auth_failures_total 1.0" in text
    assert "hilgw_loop_cycles_total" in text


def test_failed_authentications_are_rate_limited_but_valid_tokens_pass(cell: Cell) -> None:
    app = create_app(
        cell.service, credentials=Credentials(TOKEN, "test", ABORT), auth_failure_limit=3
    )
    with TestClient(app) as c:
        codes = [c.post("/api/arm", headers={"Authorization": "Bearer x"}).status_code]
        codes += [c.post("/api/arm", headers={"Authorization": "Bearer x"}).status_code]
        codes += [c.post("/api/arm", headers={"Authorization": "Bearer x"}).status_code]
        codes += [c.post("/api/arm", headers={"Authorization": "Bearer x"}).status_code]
        assert codes == [401, 401, 401, 429]
        assert c.post("/api/abort", headers=AB).status_code == 200  # never locked out


def test_no_token_in_logs(client, cell: Cell, caplog) -> None:
    caplog.set_level(logging.DEBUG)
    client.post("/api/arm", headers={"Authorization": "Bearer guessed-secret-42"})
    client.post("/api/abort", headers=AB)
    client.post("/api/arm", headers=OP)
    text = caplog.text + "\n".join(e.model_dump_json() for e in cell.service.audit())
    for secret in (TOKEN, ABORT, "guessed-secret-42"):
        assert secret not in text
    assert "auth failure from" in caplog.text
    assert TOKEN not in repr(Credentials(TOKEN, "t", ABORT))


def test_telemetry_websocket_needs_a_token(client, cell: Cell) -> None:
    with client.websocket_connect("/ws/telemetry") as ws:
        ws.send_json({"token": "nope-nope-nope"})
        assert ws.receive_json()["type"] == "error"
        with pytest.raises(WebSocketDisconnect) as err:
            ws.receive_json()
        assert err.value.code == 4401
    with (
        pytest.raises(WebSocketDisconnect),
        client.websocket_connect("/ws/telemetry", headers={"Authorization": "Bearer nope"}) as ws,
    ):
        ws.receive_json()


def test_telemetry_websocket_streams_samples(client, cell: Cell) -> None:
    pub = cell.loop_bus.publisher(cell.keys.loop_state, LoopState)
    for i in range(5):
        pub.put(loop_state(i, t=i * 0.1))
        cell.clock.advance(0.1)
    with client.websocket_connect("/ws/telemetry") as ws:
        ws.send_json({"token": ABORT})  # the abort station may watch
        assert ws.receive_json() == {"type": "hello", "role": "abort", "cell": "lab"}
        msg = ws.receive_json()
        assert msg["type"] == "telemetry"
        assert [s["seq"] for s in msg["samples"]] == [0, 1, 2, 3, 4]
        assert msg["samples"][4]["p_WD_m"] == [2.6, 23.0, 1.655]
    with client.websocket_connect("/ws/telemetry", headers=OP) as ws:
        assert ws.receive_json()["role"] == "operator"


def test_credentials_resolution() -> None:
    api = ApiSection(token=TOKEN, abort_token_env="T_ABORT")
    creds = resolve_credentials(api, environ={"T_ABORT": ABORT})
    assert creds.token == TOKEN and creds.abort_token == ABORT
    assert TOKEN not in repr(creds) and ABORT not in repr(creds)
    assert resolve_credentials(api, environ={}).abort_token is None
    with pytest.raises(ConfigError, match="must differ"):
        resolve_credentials(api, environ={"T_ABORT": TOKEN})
    generated = resolve_credentials(ApiSection(token_env=None), environ={})
    assert generated.source == "generated for this run" and len(generated.token) >= 24


def test_dashboard_page_is_served(client) -> None:
    r = client.get("/")
    assert r.status_code == 200
    assert "text/html" in r.headers["content-type"]
    assert "default-src 'self'" in r.headers["content-security-policy"]
    assert client.get("/static/app.js").status_code == 200
