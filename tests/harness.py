"""Real processes for the service tests: ``keyprint`` children, the simulated printer, an API client.

Every child runs in its own session with its output in a log file under the test's tmp dir (shown
when a test fails), and ``Children.stop_all()`` kills every one of them in fixture teardown, so no
test leaves a process behind. ``kill9()`` is what a crashing machine does; ``stop()`` is SIGTERM.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

import httpx

REPO = Path(__file__).resolve().parents[1]
T = TypeVar("T")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(pred: Callable[[], T], timeout_s: float, what: str, interval_s: float = 0.1) -> T:
    """Poll ``pred`` until it returns something truthy; fail naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    last_exc: Exception | None = None
    while time.monotonic() < deadline:
        try:
            v = pred()
            if v:
                return v
        except (httpx.HTTPError, OSError) as e:
            last_exc = e
        time.sleep(interval_s)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}" + (f" ({last_exc})" if last_exc else ""))


class Child:
    """One ``keyprint`` subprocess with its log file."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], log_dir: Path, *, capture_first_line: bool = False):
        self.name = name
        self.argv = argv
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "ab")
        self.first_line: str | None = None
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", *argv],
            stdout=subprocess.PIPE if capture_first_line else self._log,
            stderr=self._log,
            env=env,
            cwd=REPO,
            start_new_session=True,
        )
        if capture_first_line:
            got: list[bytes] = []
            t = threading.Thread(target=lambda: got.append(self.proc.stdout.readline()), daemon=True)
            t.start()
            t.join(30)
            self.first_line = got[0].decode().strip() if got else None
            threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        for chunk in iter(lambda: self.proc.stdout.read(4096), b""):
            self._log.write(chunk)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill9(self) -> None:
        """What a crash does: SIGKILL to the whole process group, no chance to clean up."""
        try:  # the whole group, even when its leader is gone (e.g. Celery's pool processes)
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self.proc.wait(10)

    def stop(self, timeout_s: float = 15.0) -> int | None:
        if self.alive():
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.kill9()
            except ProcessLookupError:
                pass
        return self.proc.returncode

    def log_tail(self, n: int = 40) -> str:
        self._log.flush()
        try:
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return f"--- {self.name} ({self.log_path}) ---\n" + "\n".join(lines[-n:])

    def close(self) -> None:
        self.kill9()
        try:
            self._log.close()
        except Exception:
            pass


class Children:
    """Every child a test started; ``stop_all`` in teardown (SIGTERM, then SIGKILL)."""

    def __init__(self, log_dir: Path, env: dict[str, str]):
        self.log_dir = log_dir
        self.env = env
        self.items: list[Child] = []

    def start(self, name: str, argv: list[str], *, env: dict[str, str] | None = None, capture_first_line: bool = False) -> Child:
        n = sum(1 for c in self.items if c.name == name or c.name.startswith(name + "."))
        child = Child(name if n == 0 else f"{name}.{n}", argv, env or self.env, self.log_dir, capture_first_line=capture_first_line)
        self.items.append(child)
        return child

    def simulator(self, *args: str, name: str = "sim") -> tuple[Child, str]:
        """A simulated Marlin printer; returns the child and its pty path."""
        child = self.start(name, ["simulate-printer", *args], capture_first_line=True)
        if not child.first_line:
            raise AssertionError(f"the simulator did not print its pty path\n{child.log_tail()}")
        return child, child.first_line

    def logs(self) -> str:
        return "\n".join(c.log_tail() for c in self.items)

    def stop_all(self, timeout_s: float = 5.0) -> None:
        """SIGTERM to every child at once, then SIGKILL to whatever is left after ``timeout_s``."""
        for c in self.items:
            if c.alive():
                try:
                    os.killpg(c.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for c in self.items:
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for c in self.items:
            c.close()  # SIGKILL to the group if anything is still there


def create_token(env: dict[str, str], role: str, name: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "tokens", "create", "--role", role, "--name", name],
        capture_output=True, text=True, env=env, cwd=REPO, timeout=120,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.strip().splitlines()[-1].strip()


# A blade too narrow for the automatic curves' search bands: the one blank they refuse.
NARROW_TRACK = {"name": "NARROW", "cut": "track", "length": 30.0, "width": 0.8, "thickness": 2.4,
                "rib_thickness": 1.2, "handle": {"length": 24.0, "width": 21.0}}


class Api:
    """A thin client of the job API for test stories (one token per instance)."""

    def __init__(self, base_url: str, token: str | None):
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(base_url=base_url, headers=headers, timeout=30.0)
        self.base_url = base_url

    def close(self) -> None:
        self.http.close()

    def healthy(self) -> bool:
        try:
            r = self.http.get("/healthz", timeout=2.0)
        except httpx.HTTPError:
            return False
        return r.status_code == 200 and r.json().get("status") == "ok"

    def submit(self, photo: bytes, annotations: str, *, confirmed: bool = False) -> dict:
        """``confirmed``: the annotations are vouched for (an operator's token), never held for review."""
        r = self.http.post(
            "/api/jobs",
            files={"photo": ("photo.jpg", photo, "image/jpeg")},
            data={"annotations": annotations, **({"confirmed": "true"} if confirmed else {})},
        )
        assert r.status_code == 201, r.text
        return r.json()

    def add_blank(self, blank: dict) -> dict:
        r = self.http.post("/api/blanks", data={"blank": json.dumps(blank)})
        assert r.status_code == 201, r.text
        return r.json()

    def job(self, job_id: str) -> dict:
        r = self.http.get(f"/api/jobs/{job_id}")
        assert r.status_code == 200, r.text
        return r.json()

    def audit(self, job_id: str) -> list[dict]:
        r = self.http.get(f"/api/jobs/{job_id}/audit")
        assert r.status_code == 200, r.text
        return r.json()

    def printer(self, name: str) -> dict | None:
        r = self.http.get(f"/api/printers/{name}")
        return r.json() if r.status_code == 200 else None

    def approve(self, job_id: str, printer: str | None = None) -> dict:
        r = self.http.post(f"/api/jobs/{job_id}/approve", json={"printer": printer} if printer else {})
        assert r.status_code in (200, 202), r.text
        return r.json()

    def approve_refused(self, job_id: str) -> int:
        """Try to approve; the status code of the refusal (fails if it was accepted)."""
        r = self.http.post(f"/api/jobs/{job_id}/approve", json={})
        assert r.status_code >= 400, r.text
        return r.status_code

    def confirm(self, job_id: str, annotations: dict | None = None) -> dict:
        """A person's verdict on a job in review: the suggestion as it is, or their annotations."""
        r = self.http.post(f"/api/jobs/{job_id}/confirm",
                           json={} if annotations is None else {"annotations": annotations})
        assert r.status_code == 200, r.text
        return r.json()

    def wait_ready(self, job_id: str, timeout_s: float, reviewer: Api | None = None) -> dict:
        """Wait until the job is ready; if it waits in review first, ``reviewer`` (this client if
        None) confirms the suggestion as a person would. The job says whether it was held."""
        job = self.wait_status(job_id, {"review", "ready"}, timeout_s)
        if job["status"] == "review":
            (reviewer or self).confirm(job_id)
            job = self.wait_status(job_id, "ready", timeout_s)
        return job

    def wait_status(self, job_id: str, wanted: set[str] | str, timeout_s: float) -> dict:
        """Wait until the job reaches one of ``wanted``; fail early if it ends anywhere else."""
        wanted = {wanted} if isinstance(wanted, str) else set(wanted)
        terminal = {"completed", "failed", "cancelled", "interrupted"}
        seen: dict = {}

        def reached():
            job = self.job(job_id)
            seen["job"] = job
            if job["status"] in terminal and job["status"] not in wanted:
                raise AssertionError(f"job {job_id} ended {job['status']}: {job.get('error')}")
            return job if job["status"] in wanted else None

        try:
            return wait_until(reached, timeout_s, f"job {job_id} to be {sorted(wanted)}", interval_s=0.2)
        except AssertionError as e:
            last = seen.get("job", {})
            raise AssertionError(f"{e}; last seen {last.get('status')} ({last.get('error')})") from None


@contextmanager
def fresh_postgres_database(host: str = "127.0.0.1", port: int = 5432, prefix: str = "keyprint_test"):
    """A new, empty Postgres database (its SQLAlchemy URL), dropped afterwards."""
    import uuid

    import psycopg

    name = f"{prefix}_{uuid.uuid4().hex[:12]}"
    admin = f"postgresql://postgres@{host}:{port}/postgres"
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql+psycopg://postgres@{host}:{port}/{name}"
    finally:
        with psycopg.connect(admin, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
