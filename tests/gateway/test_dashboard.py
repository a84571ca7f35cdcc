"""The dashboard in headless Chromium against a real uvicorn server on 127.0.0.1.

Debian's /usr/bin/chromium (``scripts/ensure-chromium`` installs it; ``make
unit`` runs that first). Playwright never downloads a browser here. Without
Chromium this test fails: it never skips.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import uvicorn

from gateway.api import Credentials, create_app
from gateway.catalog import SpecCatalog
from hilmsg.loop import LoopState
from hilmsg.mission import Phase
from tests.gateway.fake_cell import Cell, loop_state

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
TOKEN = "dashboard-token-0123456789"
ABORT = "dashboard-abort-9876543210"


@dataclass
class Server:
    cell: Cell
    url: str


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Server]:
    cell = Cell(tmp_path)
    app = create_app(cell.service, credentials=Credentials(TOKEN, "test", ABORT))
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))  # the OS picks the port
    port = sock.getsockname()[1]
    config = uvicorn.Config(app, log_level="warning", ws="websockets-sansio", lifespan="off")
    srv = uvicorn.Server(config)
    thread = threading.Thread(target=srv.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not srv.started:
        assert time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.02)
    try:
        yield Server(cell, f"http://127.0.0.1:{port}")
    finally:
        srv.should_exit = True
        thread.join(10)
        sock.close()


def _browser(p: Any) -> Any:
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: run scripts/ensure-chromium (make unit does)")
    return p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS, headless=True)


def test_dashboard_end_to_end(server: Server, tmp_path: Path) -> None:
    from playwright.sync_api import expect, sync_playwright

    cell = server.cell
    cell.bring_up()
    with sync_playwright() as p:
        browser = _browser(p)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 1100})
            console_errors: list[str] = []
            page.on(
                "console", lambda m: console_errors.append(m.text) if m.type == "error" else None
            )
            page.goto(server.url + "/")
            expect(page.locator("#phase")).to_have_text("IDLE")
            expect(page.locator("#unmet")).to_contain_text("no scenario selected")
            expect(page.locator("#devices")).to_contain_text("robot")
            n_scenarios = len(SpecCatalog().list())
            expect(page.locator("#scenario-select option")).to_have_count(n_scenarios)

            # Abort is always enabled; without a token the gateway says why it refused.
            page.click("#abort-btn")
            expect(page.locator("#errors")).to_contain_text("401 missing bearer token")

            page.fill("#token", TOKEN)
            page.fill("#operator", "alice")
            page.click("#save-token")
            expect(page.locator("#telemetry-state")).to_contain_text("live (operator token)")
            assert page.evaluate("sessionStorage.getItem('hilgw.token')") == TOKEN
            assert page.input_value("#token") == ""  # not left on screen

            page.select_option("#scenario-select", "paper")
            page.click("#select-btn")
            expect(page.locator("#ready")).to_have_text("ready to arm")
            page.click("#arm-btn")
            expect(page.locator("#phase")).to_have_text("SEARCH")
            expect(page.locator("#armed")).to_have_text("ARMED")

            pub = cell.loop_bus.publisher(cell.keys.loop_state, LoopState)
            for i in range(60):
                pub.put(loop_state(i, phase=Phase.APPROACH, t=i * 0.2))
                cell.clock.advance(0.2)
            cell.loop.publish(phase=Phase.APPROACH)
            expect(page.locator("#telemetry-readout")).to_contain_text("distance")
            expect(page.locator("#telemetry-readout")).to_contain_text("t 11.80 s")
            blue = page.evaluate(
                """() => {
                  const c = document.getElementById('top-view');
                  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                  let n = 0;
                  for (let i = 0; i < d.length; i += 4)
                    if (d[i + 2] > 180 && d[i] < 120) n++;
                  return n;
                }"""
            )
            assert blue > 100, "the vehicle's path is not drawn"
            page.screenshot(path=str(tmp_path / "dashboard.png"), full_page=True)

            page.click("#abort-btn")
            expect(page.locator("#phase")).to_have_text("ABORT")
            expect(page.locator("#abort-state")).to_contain_text("ABORT latched by alice")
            page.click("#arm-btn")
            expect(page.locator("#errors")).to_contain_text("unmet: an abort is latched")
            expect(page.locator("#events")).to_contain_text("ABORT")

            page.click("#reset-btn")
            expect(page.locator("#phase")).to_have_text("IDLE")
            audit = [a.action for a in cell.service.audit() if a.result.startswith("ok")]
            assert audit == ["select_scenario", "arm", "abort", "reset"]
            assert all("alice" in a.who for a in cell.service.audit() if a.result.startswith("ok"))
            assert not [e for e in console_errors if "401" not in e and "409" not in e]
        finally:
            browser.close()


def test_abort_station_token_aborts_from_the_page(server: Server) -> None:
    from playwright.sync_api import expect, sync_playwright

    with sync_playwright() as p:
        browser = _browser(p)
        try:
            page = browser.new_page()
            page.goto(server.url + "/")
            page.fill("#token", ABORT)
            page.click("#save-token")
            expect(page.locator("#telemetry-state")).to_contain_text("live (abort token)")
            page.click("#arm-btn")
            expect(page.locator("#errors")).to_contain_text("403 this token may only abort")
            page.click("#abort-btn")
            expect(page.locator("#abort-state")).to_contain_text("ABORT latched")
        finally:
            browser.close()
