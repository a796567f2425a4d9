"""``keyprint tokens`` and ``keyprint serve`` as subprocesses, as an operator runs them."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time

import httpx
import pytest

from tests.conftest import REPO


def keyprint(cli_env, *args, timeout=60):  # noqa: ANN001, ANN002
    return subprocess.run([sys.executable, "-m", "services.cli", *args], env=cli_env, cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def test_tokens_create_prints_the_secret_alone_on_the_last_line_then_list_and_revoke(cli_env):
    r = keyprint(cli_env, "tokens", "create", "--role", "operator", "--name", "olga")
    assert r.returncode == 0, r.stderr
    secret = r.stdout.strip().splitlines()[-1]
    assert re.fullmatch(r"kp_[A-Za-z0-9_-]{43}", secret)
    r = keyprint(cli_env, "tokens", "list", "--json")
    import json

    (row,) = json.loads(r.stdout)
    assert row["name"] == "olga" and row["role"] == "operator" and row["revoked_at"] is None
    assert secret not in r.stdout
    r = keyprint(cli_env, "tokens", "revoke", str(row["id"]))
    assert r.returncode == 0 and "revoked" in r.stdout
    assert json.loads(keyprint(cli_env, "tokens", "list", "--json").stdout)[0]["revoked_at"] is not None


@pytest.mark.parametrize(
    ("args", "words"),
    [(("tokens", "create", "--role", "king"), "unknown role 'king'"),
     (("tokens", "revoke", "999"), "no token with id 999")],
)
def test_token_mistakes_are_one_line_exit_2(cli_env, args, words):
    r = keyprint(cli_env, *args)
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("args", [("--sim-baud", "0"), ("--sim-time-scale", "-2")])
def test_serve_refuses_a_simulated_printer_that_cannot_run(cli_env, args):
    r = keyprint(cli_env, "serve", "--port", "0", *args)
    assert r.returncode == 2 and "must be positive" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def children_of(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-eo", "pid=,ppid="], capture_output=True, text=True).stdout
    return [int(p) for p, pp in (line.split() for line in out.splitlines()) if int(pp) == pid]


@pytest.mark.slow
def test_serve_runs_api_worker_and_a_simulated_printer_and_stops_them_all(cli_env, tmp_path):
    port = free_port()
    log = open(tmp_path / "serve.log", "w+")  # noqa: SIM115
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "serve", "--port", str(port), "--sim-printers", "1",
         "--sim-baud", "250000"],
        env=cli_env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 90
        token = None
        while time.monotonic() < deadline and token is None:
            assert proc.poll() is None, (tmp_path / "serve.log").read_text()
            m = re.search(r"operator token:\s+(\S+)", (tmp_path / "serve.log").read_text())
            token = m.group(1) if m else None
            time.sleep(0.2)
        assert token, "serve never printed the operator token"
        url = f"http://127.0.0.1:{port}"
        assert httpx.get(f"{url}/healthz").json()["status"] == "ok"
        while time.monotonic() < deadline:
            printers = httpx.get(f"{url}/api/printers", headers={"Authorization": f"Bearer {token}"}).json()
            if printers and printers[0]["state"] == "operational":
                break
            time.sleep(0.3)
        assert printers[0]["name"] == "sim-1" and printers[0]["state"] == "operational"
        kids = children_of(proc.pid)
        assert len(kids) == 3  # worker, simulator, daemon
        cmdlines = [open(f"/proc/{k}/cmdline").read().split("\0") for k in kids]
        link = [c for c in cmdlines if "simulate-printer" in c or "printer-daemon" in c]
        assert len(link) == 2 and all(c[c.index("--baud") + 1] == "250000" for c in link), \
            "the simulator and its daemon share the line rate asked for"
        # a worker that dies is started again: without one every job would wait in submitted
        (dead,) = [k for k in kids if " worker " in open(f"/proc/{k}/cmdline").read().replace("\0", " ")]
        os.killpg(dead, signal.SIGKILL)
        while time.monotonic() < deadline and "[serve] restarting worker-1" not in (tmp_path / "serve.log").read_text():
            time.sleep(0.2)
        assert "[serve] worker-1 exited with code -9" in (tmp_path / "serve.log").read_text()
        kids = children_of(proc.pid)
        assert dead not in kids and len(kids) == 3
    finally:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(60)
        log.close()
    assert code == 0
    assert "[serve] stopped" in (tmp_path / "serve.log").read_text()
    for pid in kids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
