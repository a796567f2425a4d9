"""The daemon's HTTP client: what it retries, what it never repeats, and what it reports.

The server side is scripted with httpx's ``MockTransport`` (a real httpx client, a transport
that answers from a list), so each retry rule is checked exactly; the daemon tests run the
client against the real API.
"""

from __future__ import annotations

import json

import httpx
import pytest

from services.printer.apiclient import ApiRejected, ApiUnavailable, Backoff, PrinterApi
from shared.schemas.job import PrinterState, PrinterStatusReport, PrintResult

JOB = {
    "id": "j1", "status": "printing", "blank": "KW1", "owner": "alice", "printer": "p1",
    "created_at": "2026-01-01T00:00:00Z", "updated_at": "2026-01-01T00:00:00Z",
}


def scripted(answers):
    """A transport answering each request with the next item: a status code, (code, body) or an exception."""
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        a = answers.pop(0)
        if isinstance(a, Exception):
            raise a
        code, body = a if isinstance(a, tuple) else (a, None)
        if isinstance(body, (dict, list)):
            return httpx.Response(code, json=body)
        return httpx.Response(code, content=body or b"")

    return httpx.MockTransport(handler), seen


def client(transport, **kw) -> tuple[PrinterApi, list[float]]:
    sleeps: list[float] = []
    api = PrinterApi("http://api.test", "kp_secret", transport=transport, backoff=Backoff(base=0.1, cap=1.0),
                     sleep=sleeps.append, **kw)
    return api, sleeps


def test_every_request_carries_the_printer_token():
    transport, seen = scripted([(200, {"commands": []})])
    api, _ = client(transport)
    api.report_status("p1", PrinterStatusReport(state=PrinterState.operational))
    assert seen[0].headers["authorization"] == "Bearer kp_secret"
    assert json.loads(seen[0].content)["state"] == "operational"


def test_transient_failures_are_retried_with_growing_backoff():
    transport, seen = scripted([httpx.ConnectError("refused"), 503, 502, (200, {"status": "completed"})])
    api, sleeps = client(transport, retries=3)
    assert api.post_result("j1", PrintResult(result="completed")) == {"status": "completed"}
    assert len(seen) == 4
    assert len(sleeps) == 3
    assert all(0 < s <= 1.0 for s in sleeps)
    assert sleeps[2] > sleeps[0] * 1.5 or sleeps[2] >= 0.2  # exponential with at most 50 % jitter


def test_giving_up_raises_api_unavailable_naming_the_call():
    transport, _ = scripted([503, 503, 503])
    api, _ = client(transport, retries=2)
    with pytest.raises(ApiUnavailable, match=r"POST /api/jobs/j1/print-result -> 503"):
        api.post_result("j1", PrintResult(result="failed", reason="x"))


def test_a_4xx_is_final_and_carries_the_detail():
    transport, seen = scripted([(409, {"detail": "job j1 is completed, not on a printer"})])
    api, sleeps = client(transport)
    with pytest.raises(ApiRejected) as e:
        api.post_result("j1", PrintResult(result="completed"))
    assert e.value.status_code == 409 and "not on a printer" in e.value.detail
    assert len(seen) == 1 and sleeps == []


def test_a_claim_whose_reply_was_lost_is_not_repeated():
    """The request reached the API, which may have claimed a job: claiming again could take a second one."""
    transport, seen = scripted([httpx.ReadTimeout("slow"), (200, {"job": JOB, "gcode_url": "/g"})])
    api, _ = client(transport)
    with pytest.raises(ApiUnavailable):
        api.claim("p1")
    assert len(seen) == 1


def test_a_claim_that_never_left_is_retried_and_204_means_nothing_queued():
    transport, seen = scripted([httpx.ConnectError("refused"), 204, (200, {"job": JOB, "gcode_url": "/api/jobs/j1/artifacts/key.gcode"})])
    api, _ = client(transport)
    assert api.claim("p1") is None
    claim = api.claim("p1")
    assert claim.job.id == "j1" and claim.gcode_url.endswith("key.gcode")
    assert [r.url.path for r in seen] == ["/api/printers/p1/claim"] * 3


def test_download_is_atomic_and_retried(tmp_path):
    transport, _ = scripted([503, (200, b"G28\nG1 X1\n")])
    api, _ = client(transport)
    dest = tmp_path / "spool" / "j1.gcode"
    assert api.download("/api/jobs/j1/artifacts/key.gcode", dest) == 10
    assert dest.read_bytes() == b"G28\nG1 X1\n"
    assert [p.name for p in dest.parent.iterdir()] == ["j1.gcode"]  # no partial file left


def test_a_refused_download_leaves_nothing(tmp_path):
    transport, _ = scripted([(403, {"detail": "printer tokens may only fetch key.gcode"})])
    api, _ = client(transport)
    with pytest.raises(ApiRejected, match="403"):
        api.download("/api/jobs/j1/artifacts/key.stl", tmp_path / "x.gcode")
    assert list(tmp_path.iterdir()) == []


def test_a_bad_url_is_refused_at_once():
    with pytest.raises(ValueError, match="http://"):
        PrinterApi("api:8000", "t")
