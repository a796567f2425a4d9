"""The printer daemon's side of the job API: what a printer host may say, over HTTP with a printer token.

A printer host holds only the API's URL and a printer token (never database credentials). Every
call retries transient failures (connection refused, timeouts, 5xx, 429) with exponential backoff
and jitter, then raises ``ApiUnavailable``; a 4xx answer is final and raises ``ApiRejected`` with
the API's ``detail``. The claim is the one call that is not safe to repeat blindly (a lost reply
may have claimed a job), so it is retried only when the request never left this host.
"""

from __future__ import annotations

import os
import random
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import httpx

from shared.schemas.job import (
    JobPublic,
    PrinterPublic,
    PrinterStatusReply,
    PrinterStatusReport,
    PrintResult,
)


class ApiError(Exception):
    """Base of what can go wrong talking to the job API."""


class ApiUnavailable(ApiError):
    """The API did not answer usefully (network down, timeouts, 5xx) after every retry."""


class ApiRejected(ApiError):
    """The API answered 4xx: the request itself is wrong or does not fit the state."""

    def __init__(self, status_code: int, detail: str, method: str, path: str):
        super().__init__(f"{method} {path} -> {status_code}: {detail}")
        self.status_code = status_code
        self.detail = detail


@dataclass(frozen=True)
class Backoff:
    """Exponential backoff with full jitter: try n waits up to ``min(cap, base * factor**n)`` seconds."""

    base: float = 0.25
    factor: float = 2.0
    cap: float = 10.0
    jitter: float = 0.5  # fraction of each delay drawn at random, so a farm of daemons does not stampede

    def delay(self, attempt: int) -> float:
        d = min(self.cap, self.base * self.factor**attempt)
        return d * (1.0 - self.jitter * random.random())


@dataclass(frozen=True)
class Claim:
    job: JobPublic
    gcode_url: str


_RETRY_STATUS = {429, 500, 502, 503, 504}


class PrinterApi:
    """HTTP client for the printer endpoints of the job API (``/api/printers/...``, print results, G-code)."""

    def __init__(
        self,
        base_url: str,
        token: str,
        *,
        timeout_s: float = 5.0,
        retries: int = 3,
        backoff: Backoff | None = None,
        transport: httpx.BaseTransport | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if not base_url.startswith(("http://", "https://")):
            raise ValueError(f"the API URL must start with http:// or https://, not {base_url!r}")
        self.base_url = base_url.rstrip("/")
        self.retries = retries
        self.backoff = backoff or Backoff()
        self._sleep = sleep
        self._http = httpx.Client(
            base_url=self.base_url,
            headers={"Authorization": f"Bearer {token}", "User-Agent": "keyprint-printer-daemon"},
            timeout=httpx.Timeout(timeout_s, connect=min(timeout_s, 3.0)),
            transport=transport,
        )

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> PrinterApi:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the calls --------------------------------------------------------------------------

    def register(
        self, name: str, port: str, baud: int, firmware: str | None = None
    ) -> PrinterPublic:
        body = {"name": name, "port": port, "baud": baud, "firmware": firmware}
        r = self._request("POST", "/api/printers/register", json=body)
        return PrinterPublic.model_validate(r.json())

    def claim(self, name: str) -> Claim | None:
        """The next queued job for this printer (now ``printing`` on it), or None when nothing waits."""
        r = self._request("POST", f"/api/printers/{name}/claim", retry_sent=False)
        if r.status_code == 204 or not r.content:
            return None
        payload = r.json()
        job = JobPublic.model_validate(payload["job"])
        url = payload.get("gcode_url") or f"/api/jobs/{job.id}/artifacts/key.gcode"
        return Claim(job=job, gcode_url=url)

    def report_status(self, name: str, report: PrinterStatusReport) -> PrinterStatusReply:
        """One status report; retried only once, because the next report is half a second away."""
        r = self._request(
            "POST",
            f"/api/printers/{name}/status",
            json=report.model_dump(mode="json"),
            retries=1,
        )
        return PrinterStatusReply.model_validate(r.json() if r.content else {})

    def post_result(self, job_id: str, result: PrintResult) -> dict:
        r = self._request(
            "POST", f"/api/jobs/{job_id}/print-result", json=result.model_dump(mode="json")
        )
        return r.json() if r.content else {}

    def download(self, url: str, dest: Path, *, retries: int | None = None) -> int:
        """Stream ``url`` (the job's G-code) to ``dest`` atomically; the number of bytes written."""
        dest = Path(dest)
        dest.parent.mkdir(parents=True, exist_ok=True)
        retries = self.retries if retries is None else retries
        for attempt in range(retries + 1):
            fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=f".{dest.name}.", suffix=".part")
            try:
                with os.fdopen(fd, "wb") as f, self._http.stream("GET", url) as r:
                    if r.status_code >= 400 and r.status_code not in _RETRY_STATUS:
                        r.read()
                        raise ApiRejected(r.status_code, _detail(r), "GET", url)
                    if r.status_code in _RETRY_STATUS:
                        raise httpx.HTTPStatusError("retryable", request=r.request, response=r)
                    n = 0
                    for chunk in r.iter_bytes(1 << 16):
                        f.write(chunk)
                        n += len(chunk)
                    f.flush()
                    os.fsync(f.fileno())
                os.replace(tmp, dest)
                return n
            except (httpx.TransportError, httpx.HTTPStatusError) as e:
                Path(tmp).unlink(missing_ok=True)
                if attempt >= retries:
                    raise ApiUnavailable(f"GET {url}: {_describe(e)}") from e
                self._sleep(self.backoff.delay(attempt))
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
        raise AssertionError("unreachable")  # pragma: no cover

    # -- plumbing ---------------------------------------------------------------------------

    def _request(
        self,
        method: str,
        path: str,
        *,
        json: dict | None = None,
        retries: int | None = None,
        retry_sent: bool = True,
    ) -> httpx.Response:
        """Send with retries; ``retry_sent=False`` retries only failures before the request was sent."""
        retries = self.retries if retries is None else retries
        last: Exception | None = None
        for attempt in range(retries + 1):
            try:
                r = self._http.request(method, path, json=json)
            except (httpx.ConnectError, httpx.ConnectTimeout) as e:
                last = e  # never reached the server: always safe to retry
            except httpx.TransportError as e:
                last = e
                if not retry_sent:
                    break
            else:
                if r.status_code in _RETRY_STATUS and (retry_sent or r.status_code in (429, 503)):
                    last = ApiUnavailable(f"{method} {path} -> {r.status_code}: {_detail(r)}")
                elif r.status_code >= 400:
                    raise ApiRejected(r.status_code, _detail(r), method, path)
                else:
                    return r
            if attempt < retries:
                self._sleep(self.backoff.delay(attempt))
        if isinstance(last, ApiUnavailable):
            raise last
        raise ApiUnavailable(f"{method} {path}: {_describe(last)}") from last


def _detail(r: httpx.Response) -> str:
    try:
        body = r.json()
    except ValueError:
        return r.text[:200] or r.reason_phrase
    if isinstance(body, dict) and "detail" in body:
        d = body["detail"]
        return d if isinstance(d, str) else str(d)
    return str(body)[:200]


def _describe(e: Exception | None) -> str:
    if e is None:
        return "no answer"
    return f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
