"""A browser, and a server of the dashboard's static files for the tests of its JavaScript cores."""

from __future__ import annotations

import threading
import time

import pytest
import uvicorn
from fastapi import FastAPI

from services.api.web import mount
from tests.harness import free_port
from tests.services.api.web.browser import ConsoleLog, launch


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch(p)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="module")
def static_url():
    """The front end's files (and its page routes) without the job API behind them."""
    app = FastAPI()
    mount(app)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    t = threading.Thread(target=server.run, daemon=True)
    t.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline:
            pytest.fail("the static server did not start")
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        t.join(10)


@pytest.fixture
def page(browser, static_url):
    """A page on the sign-in screen (no token, so no API calls), for importing the modules."""
    ctx = browser.new_context()
    pg = ctx.new_page()
    log = ConsoleLog()
    log.watch(pg)
    pg.goto(f"{static_url}/signin")
    pg.wait_for_selector("#token")
    yield pg
    ctx.close()
    log.assert_clean()
