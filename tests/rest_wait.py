"""Waiting for a gateway's REST API to come up (the end-to-end and multi-host tests)."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from typing import Any

import httpx


def wait_healthy(
    api: httpx.Client,
    proc: subprocess.Popen[Any],
    output: Callable[[], str],
    timeout_s: float = 60.0,
) -> None:
    """Poll ``/healthz`` until it answers 200; fail with ``output()`` if ``proc`` exits."""
    deadline = time.monotonic() + timeout_s
    while True:
        assert proc.poll() is None, output()
        try:
            if api.get("/healthz").status_code == 200:
                return
        except httpx.TransportError:
            pass
        assert time.monotonic() < deadline, "the REST API never came up"
        time.sleep(0.2)
