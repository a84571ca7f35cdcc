"""Schemathesis against the API's own OpenAPI: no 500, responses match the documented schemas.

Runs with the operator token (the deepest paths) on an in-memory cell that is ready to
arm, so arm/abort/reset/select really execute; generated bodies include nonsense.

``negative_data_rejection`` is left out on purpose: unknown query parameters are ignored
(ordinary HTTP practice), and POST /api/abort accepts any body so that nothing can stand
in the way of an abort. The 4xx answers to invalid bodies are tested one by one in
``test_api.py``.
"""

from __future__ import annotations

from typing import Any

import schemathesis
from fastapi import FastAPI
from hypothesis import HealthCheck, settings

from gateway.api import Credentials, create_app
from tests.gateway.fake_cell import Cell

TOKEN = "schema-token-0123456789"


def _app() -> FastAPI:
    cell = Cell()
    cell.ready()
    # No failure limit here: schemathesis checks that bad credentials get 401 (the limiter's
    # 429 is tested in test_api.py).
    return create_app(
        cell.service,
        credentials=Credentials(TOKEN, "test"),
        static_dir=None,
        auth_failure_limit=10**9,
    )


schema = schemathesis.openapi.from_asgi("/openapi.json", _app())


@schema.parametrize()
@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
def test_api_conforms_to_its_openapi(case: Any) -> None:
    case.call_and_validate(
        headers={"Authorization": f"Bearer {TOKEN}"},
        excluded_checks=[schemathesis.checks.negative_data_rejection],
    )
