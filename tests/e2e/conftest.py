"""A farm on this machine for the end-to-end stories: Postgres, Redis, and real keyprint processes.

Each test gets a fresh Postgres database (``pg_url``), its own Redis database number (claimed
with a ``SET NX`` owner key and flushed afterwards), a temporary data dir, random free ports, and
every child process killed at teardown. A missing Postgres or Redis fails the test.
"""

from __future__ import annotations

import json
import random
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from tests.conftest import REDIS_URL, require_service
from tests.harness import REPO, Api, Children, create_token, free_port, wait_until

OWNER_KEY = "keyprint-test-owner"


@pytest.fixture
def redis_db_url() -> str:
    """A Redis database number nobody else is using, flushed after the test."""
    require_service("Redis", "127.0.0.1", 6379)
    import redis

    me = uuid.uuid4().hex
    for db in random.sample(range(1, 16), 15):
        r = redis.Redis.from_url(f"{REDIS_URL}/{db}")
        if r.set(OWNER_KEY, me, nx=True, ex=900):
            if r.dbsize() > 1:  # leftovers of a killed run that no owner holds any more
                r.flushdb()
                r.set(OWNER_KEY, me, ex=900)
            try:
                yield f"{REDIS_URL}/{db}"
            finally:
                r.flushdb()
                r.close()
            return
        r.close()
    pytest.fail("every Redis database 1-15 is in use by other tests")


@pytest.fixture(scope="session")
def synthetic_key(tmp_path_factory) -> tuple[bytes, str]:
    """A small synthetic photo (1600×1200) of a known key and its annotations, made once."""
    out = tmp_path_factory.mktemp("synth")
    cmd = [sys.executable, "-m", "services.cli", "synth", "--blank", "KW1", "--seed", "11",
           "--width", "1600", "--height", "1200", "-o", str(out)]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return (out / "photo.jpg").read_bytes(), (out / "annotations.json").read_text()


class Farm:
    """The processes of one test: API, workers, simulated printers with their daemons."""

    def __init__(self, children: Children, env: dict[str, str], data_dir: Path):
        self.children = children
        self.env = env
        self.data_dir = data_dir
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.api_proc = None
        self.sims: dict[str, tuple] = {}
        self.daemons: dict[str, object] = {}
        self._tokens: dict[str, str] = {}
        self._clients: list[Api] = []

    # -- tokens and clients -----------------------------------------------------------------

    def token(self, role: str) -> str:
        if role not in self._tokens:
            self._tokens[role] = create_token(self.env, role, f"{role}-{uuid.uuid4().hex[:6]}")
        return self._tokens[role]

    def client(self, role: str) -> Api:
        c = Api(self.url, self.token(role))
        self._clients.append(c)
        return c

    # -- processes --------------------------------------------------------------------------

    def start_api(self) -> None:
        self.api_proc = self.children.start(
            "api", ["api", "--host", "127.0.0.1", "--port", str(self.port)]
        )
        probe = Api(self.url, None)
        try:
            wait_until(lambda: self._api_up(probe), 60, "the API's /healthz")
        finally:
            probe.close()

    def _api_up(self, probe: Api) -> bool:
        if not self.api_proc.alive():
            raise AssertionError(f"the API exited\n{self.api_proc.log_tail()}")
        return probe.healthy()

    def kill_api(self) -> None:
        self.api_proc.kill9()

    def start_worker(self, name: str = "worker"):
        w = self.children.start(name, ["worker", "--concurrency", "1", "--hostname", f"{name}-{uuid.uuid4().hex[:6]}@%h"])
        return w

    def start_printer(self, name: str, *sim_args: str):
        """A simulated printer on a pty and its daemon; returns the daemon's child."""
        sim_log = self.data_dir / f"{name}.sim.log"
        sim, port = self.children.simulator(*(sim_args or ("--instant", "--baud", "0")), "--log", str(sim_log), name=f"sim-{name}")
        self.sims[name] = (sim, port, sim_log)
        return self.start_daemon(name)

    def start_daemon(self, name: str):
        _, port, _ = self.sims[name]
        d = self.children.start(
            f"daemon-{name}",
            ["printer-daemon", "--api", self.url, "--printer", name, "--port", port,
             "--spool", str(self.data_dir / f"spool-{name}")],
            env={**self.env, "KEYPRINT_PRINTER_TOKEN": self.token("printer")},
        )
        self.daemons[name] = d
        return d

    def wait_printer(self, name: str, state: str, timeout_s: float = 30) -> dict:
        op = self.client("operator")
        return wait_until(
            lambda: (p := op.printer(name)) and p["state"] == state and p,
            timeout_s, f"printer {name} to be {state}",
        )

    def close(self) -> None:
        for c in self._clients:
            c.close()


@pytest.fixture
def farm(request, tmp_path, pg_url, redis_db_url):
    data_dir = tmp_path / "data"
    data_dir.mkdir()
    env = {k: v for k, v in __import__("os").environ.items() if not k.startswith("KEYPRINT_")}
    env.update(
        KEYPRINT_DATA_DIR=str(data_dir),
        KEYPRINT_DATABASE_URL=pg_url,
        KEYPRINT_BROKER_URL=redis_db_url,
        KEYPRINT_BROKER_VISIBILITY_TIMEOUT_S="10",  # > a stage; a dead worker's task returns after 10 s
        KEYPRINT_PRINTER_STALE_S="3",
        PYTHONPATH=str(REPO),
    )
    children = Children(tmp_path / "logs", env)
    f = Farm(children, env, data_dir)
    try:
        yield f
    finally:
        f.close()
        failed = getattr(request.node, "rep_call", None)
        if failed is not None and failed.failed:
            print(children.logs())
        children.stop_all()
        shutil.rmtree(data_dir / "jobs", ignore_errors=True)


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    setattr(item, f"rep_{rep.when}", rep)


def audit_times(api: Api, job_id: str) -> list[dict]:
    return sorted(api.audit(job_id), key=lambda a: a["at"])


def artifact(api: Api, job_id: str, name: str) -> bytes:
    r = api.http.get(f"/api/jobs/{job_id}/artifacts/{name}")
    assert r.status_code == 200, f"{name}: {r.status_code} {r.text[:200]}"
    return r.content


def check_artifact(name: str, body: bytes) -> None:
    """Each artifact is what its name says, not just a non-empty file."""
    assert body, f"{name} is empty"
    if name.endswith(".png"):
        assert body[:8] == b"\x89PNG\r\n\x1a\n", name
    elif name.endswith(".json"):
        json.loads(body)
    elif name.endswith(".ply"):
        assert body.startswith(b"ply"), name
    elif name.endswith(".stl"):
        # binary STL: 80-byte header, uint32 count, 50 bytes a triangle
        n = int.from_bytes(body[80:84], "little")
        assert n > 100 and len(body) == 84 + 50 * n, name
    elif name.endswith(".gcode"):
        text = body.decode()
        assert "G1 " in text and ("G28" in text or "M109" in text), name
