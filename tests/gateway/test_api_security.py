"""Security properties of the REST API and the telemetry WebSocket, over every route.

Schemathesis (``test_api_schema.py``) runs with the operator token and cannot
reach the WebSocket (OpenAPI does not describe it); this file closes those
gaps: every mutating route refuses a missing or wrong token, whatever routes
are added later; the WebSocket accepts each credential and refuses the rest,
and each refusal is audited; tokens are compared with
``secrets.compare_digest`` against both tokens every time; no token reaches a
log, the audit or an error message; everything binds to loopback by default.
"""

from __future__ import annotations

import json
import logging
import secrets
from typing import Any

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

import gateway.api
from gateway.api import Credentials, create_app
from gateway.config import ApiSection
from tests.gateway.fake_cell import Cell

TOKEN = "operator-token-sec-0123456789"
ABORT = "abort-token-sec-0123456789"
WRONG = "wrong-token-sec-0123456789"


@pytest.fixture
def cell() -> Cell:
    c = Cell()
    c.ready()
    return c


@pytest.fixture
def client(cell: Cell) -> Any:
    app = create_app(cell.service, credentials=Credentials(TOKEN, "t", ABORT, "t"))
    with TestClient(app) as c:
        yield c


def _routes(client: Any) -> list[tuple[str, str]]:
    out = []
    for r in client.app.routes:
        if isinstance(r, APIRoute):
            out += [(m, r.path) for m in sorted(r.methods or ()) if m not in ("HEAD", "OPTIONS")]
    return out


def test_every_mutating_route_and_the_audit_refuse_a_missing_or_wrong_token(client) -> None:
    guarded = [(m, p) for m, p in _routes(client) if m != "GET" or p == "/api/audit"]
    assert {("POST", "/api/arm"), ("POST", "/api/abort"), ("GET", "/api/audit")} <= set(guarded)
    for method, path in guarded:
        for headers in ({}, {"Authorization": f"Bearer {WRONG}"}, {"Authorization": TOKEN}):
            r = client.request(method, path, headers=headers, json={})
            assert r.status_code == 401, (method, path, headers, r.status_code)
            assert r.headers.get("www-authenticate") == "Bearer"
            assert WRONG not in r.text and TOKEN not in r.text


def test_both_tokens_are_compared_in_constant_time_every_time(client, monkeypatch) -> None:
    calls: list[tuple[bytes, bytes]] = []
    real = secrets.compare_digest

    def counting(a: bytes, b: bytes) -> bool:
        calls.append((a, b))
        return real(a, b)

    monkeypatch.setattr(secrets, "compare_digest", counting)
    for given in (WRONG, TOKEN, ABORT):
        calls.clear()
        client.post("/api/abort", headers={"Authorization": f"Bearer {given}"}, json={})
        assert sorted(b for _a, b in calls) == sorted([TOKEN.encode(), ABORT.encode()])


def _ws_refused(client: Any, headers: dict[str, str] | None, first: str | None) -> int:
    """The close code of a connection that must never say hello."""
    with (
        pytest.raises(WebSocketDisconnect) as err,  # on connect (header) or on receive
        client.websocket_connect("/ws/telemetry", headers=headers or {}) as ws,
    ):
        if first is not None:
            ws.send_text(first)
        while True:
            msg = ws.receive_json()
            assert msg["type"] != "hello", msg
    return err.value.code


def test_websocket_accepts_each_credential_and_refuses_the_rest(client, cell, caplog) -> None:
    caplog.set_level(logging.DEBUG)
    for headers, first, role in (
        ({"Authorization": f"Bearer {TOKEN}"}, None, "operator"),
        ({"Authorization": f"Bearer {ABORT}"}, None, "abort"),
        (None, json.dumps({"token": TOKEN}), "operator"),
        (None, json.dumps({"token": ABORT}), "abort"),
    ):
        with client.websocket_connect("/ws/telemetry", headers=headers or {}) as ws:
            if first is not None:
                ws.send_text(first)
            assert ws.receive_json() == {"type": "hello", "role": role, "cell": cell.keys.cell}
    before = len(cell.service.audit())
    refusals: list[tuple[dict[str, str] | None, str | None]] = [
        ({"Authorization": f"Bearer {WRONG}"}, None),
        ({"Authorization": f"Basic {TOKEN}"}, None),  # the right secret, the wrong scheme
        (None, json.dumps({"token": WRONG})),
        (None, "not json"),
        (None, json.dumps({"token": 12345})),
        (None, json.dumps(["token", TOKEN])),
    ]
    for headers, first in refusals:
        assert _ws_refused(client, headers, first) == gateway.api.WS_CLOSE_UNAUTHENTICATED
    audit = cell.service.audit()[before:]
    assert len(audit) == len(refusals)
    assert all(e.action == "WS /ws/telemetry" and e.result.startswith("denied") for e in audit)
    text = caplog.text + "\n".join(e.model_dump_json() for e in cell.service.audit())
    assert WRONG not in text and TOKEN not in text and ABORT not in text


def test_everything_binds_to_loopback_by_default() -> None:
    from drivers.abb_egm.driver import EgmDriverConfig
    from drivers.mavlink.config import MavlinkConfig
    from drivers.stewart.driver import DriverConfig
    from hilmsg.bus import BusConfig, zenoh_config

    assert ApiSection().host == "127.0.0.1"
    assert EgmDriverConfig().bind_host == "127.0.0.1"
    assert EgmDriverConfig().controller_host == "127.0.0.1"
    assert DriverConfig().local[0] == "127.0.0.1"
    assert MavlinkConfig().connection.startswith("udpin:127.0.0.1:")
    bus = BusConfig()
    assert all(e.startswith("tcp/127.0.0.1:") for e in bus.listen)
    conf = zenoh_config(bus)
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
