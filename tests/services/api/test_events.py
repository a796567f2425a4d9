"""Server-Sent Events on a real uvicorn: changes arrive, Last-Event-ID resumes, streams end cleanly."""

from __future__ import annotations

import json
import socket
import threading
import time

import httpx
import pytest

from services.cli.service import _uvicorn_server
from tests.services.api.conftest import make_api


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Live:
    def __init__(self, settings):  # noqa: ANN001
        self.api = make_api(settings)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.server = _uvicorn_server(self.api.app, "127.0.0.1", self.port)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 15
        while not self.server.started:
            assert time.monotonic() < deadline, "uvicorn did not start"
            time.sleep(0.02)

    def stop(self, *, stopping: bool = True) -> float:
        t0 = time.monotonic()
        if stopping:
            self.api.app.state.stopping.set()
        self.server.should_exit = True
        self.thread.join(timeout=15)
        return time.monotonic() - t0


@pytest.fixture
def live(any_settings):
    lv = Live(any_settings)
    yield lv
    if lv.thread.is_alive():
        lv.stop()
    lv.api.db.engine.dispose()


def read_events(response: httpx.Response, want: int, timeout: float = 10.0) -> list[dict]:
    """Parse SSE frames until ``want`` events arrived."""
    events, frame = [], {}
    deadline = time.monotonic() + timeout
    for line in response.iter_lines():
        assert time.monotonic() < deadline, f"only {len(events)} events within {timeout} s"
        if line == "":
            if "event" in frame:
                events.append(frame)
                if len(events) >= want:
                    return events
            frame = {}
        elif not line.startswith(":"):
            key, _, value = line.partition(": ")
            frame[key] = value
    return events


def submit_http(url: str, api, synthetic) -> str:  # noqa: ANN001
    r = httpx.post(f"{url}/api/jobs", headers=api.h("alice"),
                   files={"photo": ("k.jpg", synthetic.jpeg, "image/jpeg")},
                   data={"annotations": json.dumps(synthetic.annotations)}, timeout=30)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_a_job_change_arrives_and_last_event_id_resumes(live, synthetic):
    api, url = live.api, live.url
    with httpx.Client(timeout=httpx.Timeout(30, read=15)) as c:
        with c.stream("GET", f"{url}/api/events", headers=api.h("olga")) as r:
            assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
            job_id = submit_http(url, api, synthetic)
            (first,) = read_events(r, 1)
        assert first["event"] == "job"
        data = json.loads(first["data"])
        assert data["id"] == job_id and data["status"] == "submitted"

        api.client.post(f"/api/jobs/{job_id}/cancel", headers=api.h("alice"))
        headers = {**api.h("olga"), "Last-Event-ID": first["id"]}
        with c.stream("GET", f"{url}/api/events", headers=headers) as r:
            (second,) = read_events(r, 1)
        assert int(second["id"]) > int(first["id"])
        assert json.loads(second["data"])["status"] == "cancelled"


def test_submitters_get_only_their_own_job_events(live, synthetic):
    api, url = live.api, live.url
    theirs = api.client.post("/api/jobs", headers=api.h("bob"),
                             files={"photo": ("k.jpg", synthetic.jpeg, "image/jpeg")},
                             data={"annotations": json.dumps(synthetic.annotations)}).json()["id"]
    mine = submit_http(url, api, synthetic)
    with httpx.Client(timeout=httpx.Timeout(30, read=15)) as c:
        with c.stream("GET", f"{url}/api/events?last_event_id=0&token={api.tokens['alice']}") as r:
            (only,) = read_events(r, 1)
    assert json.loads(only["data"])["id"] == mine != theirs


def test_server_shutdown_ends_open_streams(live):
    got_end = threading.Event()

    def listen() -> None:
        with httpx.Client(timeout=httpx.Timeout(30, read=20)) as c:
            with c.stream("GET", f"{live.url}/api/events", headers=live.api.h("olga")) as r:
                for _ in r.iter_lines():
                    pass
        got_end.set()

    t = threading.Thread(target=listen, daemon=True)
    t.start()
    time.sleep(0.5)
    took = live.stop()
    assert got_end.wait(5), "the client's stream did not end when the server stopped"
    assert took < 4


def test_a_disconnected_client_does_not_hold_the_server(live):
    with httpx.Client(timeout=httpx.Timeout(30, read=15)) as c:
        with c.stream("GET", f"{live.url}/api/events", headers=live.api.h("olga")) as r:
            assert r.status_code == 200
            next(r.iter_lines())
    time.sleep(1.0)  # the poll loop notices the gone client
    assert live.stop(stopping=False) < 4  # no SSE generator left for uvicorn to wait for
