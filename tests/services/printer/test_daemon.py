"""The printer daemon's loop against the real API (uvicorn in a thread, SQLite) and a real simulated
Marlin printer on a pty: register, claim, stream, report, obey the operator, survive outages.

Jobs are put in the queue directly through the job repository (the worker's part is tested
elsewhere); everything the daemon does goes over HTTP and the serial pty.
"""

from __future__ import annotations

import threading
import time

import httpx
import pytest
import uvicorn

from services.printer.apiclient import Backoff, PrinterApi
from services.printer.daemon import DaemonConfig, PrinterDaemon, print_runner_factory
from shared.auth import create_token
from shared.config import Settings
from shared.db import open_database
from shared.jobs import apply_action, create_job, get_job, new_job_id, transition
from shared.schemas.annotations import Annotations
from shared.schemas.job import JobStatus
from tests.harness import Children, free_port, wait_until

pytestmark = pytest.mark.slow  # each test runs a real API, simulator and print


def gcode(moves: int, feed: int = 3000) -> str:
    """A small print: heat, home, ``moves`` 10 mm extruding moves, cool down."""
    lines = [
        "; estimated printing time (normal mode) = 1m 0s",
        "M140 S60", "M104 S200", "M190 S60", "M109 S200", "G28", "G90", "M83", "G1 Z0.2 F600",
    ]
    for i in range(moves):
        x = 10 + (i % 2) * 10
        lines.append(f";LAYER:{i // 50}" if i % 50 == 0 else f"G1 X{x} Y{10 + i * 0.01:.2f} E0.4 F{feed}")
    lines += ["M104 S0", "M140 S0", "M84"]
    return "\n".join(lines) + "\n"


class ApiServer:
    """The real API app under uvicorn in a thread; restartable on the same port and database."""

    def __init__(self, settings: Settings, port: int):
        from services.api.app import create_app

        self.settings, self.port = settings, port
        self._create_app = create_app
        self.server: uvicorn.Server | None = None
        self.thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> None:
        app = self._create_app(self.settings)
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning", lifespan="on")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        wait_until(lambda: self.server.started, 30, "uvicorn to start")

    def stop(self) -> None:
        if self.server is not None:
            self.server.should_exit = True
            self.thread.join(15)
            self.server = None


@pytest.fixture
def settings(tmp_path) -> Settings:
    return Settings(data_dir=tmp_path / "data", printer_stale_s=3.0)


@pytest.fixture
def api_server(settings):
    server = ApiServer(settings, free_port())
    server.start()
    yield server
    server.stop()


@pytest.fixture
def db(settings, api_server):
    return open_database(settings)


@pytest.fixture
def tokens(db) -> dict[str, str]:
    with db.session() as s:
        return {role: create_token(s, role, f"{role}-test")[1] for role in ("printer", "operator")}


@pytest.fixture
def children(tmp_path):
    c = Children(tmp_path / "logs", dict(__import__("os").environ))
    yield c
    c.stop_all()


def queue_job(db, settings: Settings, text: str, printer: str | None = None) -> str:
    """A job that is sliced and approved: ``queued`` with its key.gcode on disk."""
    job_id = new_job_id()
    jobdir = settings.data_dir / "jobs" / job_id
    jobdir.mkdir(parents=True)
    (jobdir / "key.gcode").write_text(text)
    (jobdir / "photo.jpg").write_bytes(b"\xff\xd8\xff")
    with db.session() as s:
        job = create_job(s, job_id=job_id, owner="alice", annotations=Annotations(blank="KW1"), photo="photo.jpg")
        job = transition(s, job, JobStatus.reconstructing, actor="worker")
        job = transition(s, job, JobStatus.slicing, actor="worker")
        transition(s, job, JobStatus.ready, actor="worker", changes={"artifacts": ["key.gcode"]})
        apply_action(s, job_id, "approve", actor="operator-test", printer=printer)
    return job_id


def job_status(db, job_id: str) -> tuple[str, str | None]:
    with db.session() as s:
        j = get_job(s, job_id)
        return j.status, j.error


class RunningDaemon:
    def __init__(self, daemon: PrinterDaemon):
        self.daemon = daemon
        self.thread = threading.Thread(target=daemon.run, daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.daemon.stop()
        self.thread.join(30)
        assert not self.thread.is_alive(), "the daemon did not stop"


@pytest.fixture
def start_daemon(api_server, tokens, tmp_path):
    running: list[RunningDaemon] = []

    def start(name: str, port: str, **cfg) -> RunningDaemon:
        api = PrinterApi(api_server.url, tokens["printer"], timeout_s=3.0, retries=1,
                         backoff=Backoff(base=0.1, cap=0.5))
        config = DaemonConfig(printer=name, port=port, spool_dir=tmp_path / f"spool-{name}",
                              printer_backoff=Backoff(base=0.2, cap=1.0), api_backoff=Backoff(base=0.2, cap=1.0), **cfg)
        d = RunningDaemon(PrinterDaemon(api, config, print_runner_factory(port, 115200, "window")))
        running.append(d)
        return d

    yield start
    for d in running:
        if d.thread.is_alive():
            d.stop()
        d.daemon.api.close()


def operator(api_server, tokens) -> httpx.Client:
    return httpx.Client(base_url=api_server.url, headers={"Authorization": f"Bearer {tokens['operator']}"}, timeout=10)


def printer_view(op: httpx.Client, name: str) -> dict:
    r = op.get(f"/api/printers/{name}")
    return r.json() if r.status_code == 200 else {}


def test_a_queued_job_is_claimed_printed_and_reported_completed(settings, db, api_server, tokens, children, start_daemon, tmp_path):
    sim_log = tmp_path / "sim.log"
    _, pty = children.simulator("--time-scale", "20", "--log", str(sim_log))
    d = start_daemon("p1", pty)
    op = operator(api_server, tokens)
    p = wait_until(lambda: (v := printer_view(op, "p1")).get("state") == "operational" and v, 20, "p1 operational")
    assert p["port"] == pty
    text = gcode(200)
    job_id = queue_job(db, settings, text)

    seen_progress: list[float] = []
    seen_temps: list[float] = []

    def done():
        v = printer_view(op, "p1")
        if v.get("progress"):
            seen_progress.append(v["progress"]["percent"])
        if (v.get("temperatures") or {}).get("tool", {}).get("actual") is not None:
            seen_temps.append(v["temperatures"]["tool"]["actual"])
        return job_status(db, job_id)[0] in ("completed", "failed", "interrupted", "cancelled")

    wait_until(done, 60, "the print to end", interval_s=0.2)
    assert job_status(db, job_id) == ("completed", None)
    job = op.get(f"/api/jobs/{job_id}").json()
    assert job["printer"] == "p1"
    assert job["metrics"]["actual_print_s"] > 0
    assert seen_temps and max(seen_temps) > 150, "temperatures reached the API while printing"
    assert seen_progress and max(seen_progress) > 0
    # every move of the file reached the printer, in order
    executed = [ln.split(";")[0].strip() for ln in sim_log.read_text().splitlines()]
    moves = [ln for ln in text.splitlines() if ln.startswith("G1 X")]
    it = iter(executed)
    assert all(any(m == e or e.endswith(m) for e in it) for m in moves)
    # the printer is free again and the spool was cleaned up
    wait_until(lambda: printer_view(op, "p1").get("job_id") is None, 5, "p1 to be free")
    assert list((tmp_path / "spool-p1").iterdir()) == []
    d.stop()
    assert printer_view(op, "p1")["state"] == "offline"


def test_pause_resume_and_cancel_take_effect_within_a_second(settings, db, api_server, tokens, children, start_daemon):
    _, pty = children.simulator("--time-scale", "50")
    start_daemon("p1", pty)
    op = operator(api_server, tokens)
    wait_until(lambda: printer_view(op, "p1").get("state") == "operational", 20, "p1 operational")
    job_id = queue_job(db, settings, gcode(3000, feed=1200), printer="p1")
    wait_until(lambda: (printer_view(op, "p1").get("progress") or {}).get("lines_sent", 0) > 20, 60, "the print to run")

    t0 = time.monotonic()
    assert op.post("/api/printers/p1/pause").status_code == 202
    wait_until(lambda: job_status(db, job_id)[0] == "paused", 5, "the job to be paused")
    assert time.monotonic() - t0 < 1.5  # one report (0.5 s) + the runner stopping at a line boundary
    sent = printer_view(op, "p1")["progress"]["lines_sent"]
    time.sleep(1.0)
    assert printer_view(op, "p1")["progress"]["lines_sent"] <= sent + 5, "nothing is fed while paused"

    t0 = time.monotonic()
    assert op.post("/api/printers/p1/resume").status_code == 202
    wait_until(lambda: job_status(db, job_id)[0] == "printing", 5, "the job to print again")
    assert time.monotonic() - t0 < 1.5

    assert op.post("/api/printers/p1/cancel").status_code == 202
    wait_until(lambda: printer_view(op, "p1").get("state") == "operational"
               and printer_view(op, "p1").get("job_id") is None, 10, "the printer to be free after cancel")
    status, error = job_status(db, job_id)
    assert status == "cancelled" and "cancelled by the operator" in error


def test_a_disconnect_mid_print_ends_it_interrupted_and_the_daemon_reconnects(settings, db, api_server, tokens, children, start_daemon, tmp_path):
    """The printer vanishes (USB unplugged); the daemon retries until it is back, at the same path."""
    link = tmp_path / "ttyPRINTER"
    sim, pty = children.simulator("--time-scale", "50")
    link.symlink_to(pty)
    start_daemon("p1", str(link))
    op = operator(api_server, tokens)
    wait_until(lambda: printer_view(op, "p1").get("state") == "operational", 20, "p1 operational")
    job_id = queue_job(db, settings, gcode(3000, feed=1200))
    wait_until(lambda: job_status(db, job_id)[0] == "printing", 20, "the print to start")
    time.sleep(0.5)

    sim.kill9()  # the pty's other end is gone
    wait_until(lambda: job_status(db, job_id)[0] == "interrupted", 15, "the job to be interrupted")
    assert job_status(db, job_id)[1], "an interrupted job says why"
    wait_until(lambda: printer_view(op, "p1").get("state") in ("offline", "error", "connecting"), 10, "p1 to show the loss")
    assert printer_view(op, "p1")["error"]

    _, pty2 = children.simulator("--instant")  # the printer is plugged back in
    link.unlink()
    link.symlink_to(pty2)
    wait_until(lambda: printer_view(op, "p1").get("state") == "operational", 30, "p1 back after reconnecting")
    job2 = queue_job(db, settings, gcode(50))
    wait_until(lambda: job_status(db, job2)[0] == "completed", 30, "a new job to print on the reconnected printer")


def test_a_printer_that_is_not_there_yet_is_reported_offline_until_it_appears(settings, db, api_server, tokens, children, start_daemon, tmp_path):
    link = tmp_path / "ttyLATE"
    start_daemon("p1", str(link))
    op = operator(api_server, tokens)
    p = wait_until(lambda: (v := printer_view(op, "p1")).get("state") == "offline" and v, 10, "p1 offline")
    assert str(link) in (p["error"] or "")
    _, pty = children.simulator("--instant")
    link.symlink_to(pty)
    wait_until(lambda: printer_view(op, "p1").get("state") == "operational", 30, "p1 operational once plugged in")


def test_the_print_carries_on_while_the_api_is_down_and_the_result_arrives_after(settings, db, api_server, tokens, children, start_daemon):
    _, pty = children.simulator("--time-scale", "20")
    start_daemon("p1", pty)
    op = operator(api_server, tokens)
    wait_until(lambda: printer_view(op, "p1").get("state") == "operational", 20, "p1 operational")
    job_id = queue_job(db, settings, gcode(400, feed=3000))
    wait_until(lambda: job_status(db, job_id)[0] == "printing", 20, "the print to start")

    api_server.stop()  # shorter than the 3 s staleness rule
    time.sleep(2.0)
    api_server.start()
    op = operator(api_server, tokens)
    wait_until(lambda: job_status(db, job_id)[0] == "completed", 60, "the job to complete after the outage")
    wait_until(lambda: printer_view(op, "p1").get("state") == "operational", 3, "p1 idle again")


def test_a_stopped_daemon_cancels_its_print_and_reports_it_interrupted(settings, db, api_server, tokens, children, start_daemon):
    _, pty = children.simulator("--time-scale", "50")
    d = start_daemon("p1", pty)
    op = operator(api_server, tokens)
    wait_until(lambda: printer_view(op, "p1").get("state") == "operational", 20, "p1 operational")
    job_id = queue_job(db, settings, gcode(3000, feed=1200))
    wait_until(lambda: job_status(db, job_id)[0] == "printing", 20, "the print to start")
    d.stop()
    status, error = job_status(db, job_id)
    assert status == "interrupted" and "printer daemon was stopped" in error
    assert printer_view(op, "p1")["state"] == "offline"


def test_emergency_stop_fails_the_job_at_once(settings, db, api_server, tokens, children, start_daemon):
    _, pty = children.simulator("--time-scale", "50")
    start_daemon("p1", pty)
    op = operator(api_server, tokens)
    wait_until(lambda: printer_view(op, "p1").get("state") == "operational", 20, "p1 operational")
    job_id = queue_job(db, settings, gcode(3000, feed=1200))
    wait_until(lambda: job_status(db, job_id)[0] == "printing", 20, "the print to start")
    assert op.post("/api/printers/p1/emergency-stop").status_code == 202
    status, error = job_status(db, job_id)
    assert status == "failed" and "emergency stop" in error
    wait_until(lambda: printer_view(op, "p1").get("state") in ("error", "offline"), 5, "p1 halted")


def test_two_daemons_never_print_one_job(settings, db, api_server, tokens, children, start_daemon):
    ports = [children.simulator("--instant", name=f"sim{i}")[1] for i in range(2)]
    for i, pty in enumerate(ports):
        start_daemon(f"p{i}", pty)
    op = operator(api_server, tokens)
    for i in range(2):
        wait_until(lambda i=i: printer_view(op, f"p{i}").get("state") == "operational", 20, f"p{i} operational")
    jobs = [queue_job(db, settings, gcode(30)) for _ in range(6)]
    wait_until(lambda: all(job_status(db, j)[0] == "completed" for j in jobs), 60, "all six jobs to complete")
    claims = {}
    for j in jobs:
        audit = op.get(f"/api/jobs/{j}/audit").json()
        claims[j] = [a for a in audit if a["action"] == "claim"]
    assert all(len(c) == 1 for c in claims.values()), claims
    assert {c[0]["actor"] for c in claims.values()} <= {"p0", "p1"}


def test_a_refused_token_is_logged_and_retried_without_crashing(settings, api_server, tmp_path, children, caplog):
    _, pty = children.simulator("--instant")
    api = PrinterApi(api_server.url, "kp_not_a_token", retries=0, backoff=Backoff(base=0.05, cap=0.2))
    d = PrinterDaemon(api, DaemonConfig(printer="p1", port=pty, spool_dir=tmp_path / "spool",
                                        api_backoff=Backoff(base=0.05, cap=0.2)),
                      print_runner_factory(pty, 115200, "window"))
    t = threading.Thread(target=d.run, daemon=True)
    with caplog.at_level("WARNING", logger="keyprint.printer.daemon"):
        t.start()
        wait_until(lambda: sum("401" in r.getMessage() for r in caplog.records) >= 2, 10, "two refused registrations")
    assert t.is_alive() and not d.registered
    d.stop()
    t.join(10)
    api.close()
    assert not t.is_alive()
