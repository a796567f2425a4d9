"""``keyprint printer-daemon`` from the command line: bad input is one line on stderr and exit 2;
``--simulate`` brings its own printer; SIGTERM stops it cleanly (exit 0, printer reported offline).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from tests.harness import REPO, wait_until


def run(args, env, timeout=60):
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True, text=True,
                          env=env, cwd=REPO, timeout=timeout)


def test_no_token_is_a_one_line_error(cli_env):
    env = {k: v for k, v in cli_env.items() if k != "KEYPRINT_PRINTER_TOKEN"}
    r = run(["printer-daemon", "--api", "http://127.0.0.1:9", "--printer", "p1", "--port", "/dev/null"], env)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "keyprint: error: no printer token: pass --token, --token-file or set KEYPRINT_PRINTER_TOKEN"
    ]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--api", "farm:8000", "--token", "t", "--printer", "p1", "--port", "/dev/null"], "must start with http://"),
        (["--api", "http://x", "--token-file", "/nonexistent/token", "--printer", "p1", "--port", "/dev/null"],
         "cannot read the token file /nonexistent/token"),
        (["--api", "http://x", "--token", "t", "--printer", "p1", "--port", "/dev/null", "--baud", "0"],
         "--baud must be positive"),
        (["--api", "http://x", "--token", "t", "--printer", "p1"], "one of the arguments --port --simulate is required"),
    ],
)
def test_bad_arguments_name_the_problem(cli_env, args, message):
    r = run(["printer-daemon", *args], cli_env)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and message in r.stderr, r.stderr


@pytest.mark.slow
def test_simulate_registers_a_printer_and_sigterm_takes_it_offline(cli_env, tmp_path):
    from tests.harness import Api, create_token, free_port

    port = free_port()
    env = dict(cli_env, KEYPRINT_PRINTER_STALE_S="30")
    api = subprocess.Popen([sys.executable, "-m", "services.cli", "api", "--port", str(port)], env=env, cwd=REPO,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    daemon = None
    try:
        url = f"http://127.0.0.1:{port}"
        probe = Api(url, None)
        wait_until(probe.healthy, 60, "the API")
        printer_token = create_token(env, "printer", "host-1")
        op = Api(url, create_token(env, "operator", "bob"))
        heartbeat = tmp_path / "alive"
        daemon = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "printer-daemon", "--api", url, "--printer", "sim-a",
             "--simulate", "--sim-instant", "--heartbeat", str(heartbeat)],
            env=dict(env, KEYPRINT_PRINTER_TOKEN=printer_token), cwd=REPO,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        p = wait_until(lambda: (v := op.printer("sim-a")) and v["state"] == "operational" and v, 30, "sim-a operational")
        assert p["port"].startswith("/dev/pts/") and "Marlin" in (p["firmware"] or "")
        assert time.time() - heartbeat.stat().st_mtime < 5
        daemon.send_signal(signal.SIGTERM)
        _, err = daemon.communicate(timeout=20)
        assert daemon.returncode == 0, err
        assert op.printer("sim-a")["state"] == "offline"
        assert "Traceback" not in err
        probe.close()
        op.close()
    finally:
        if daemon is not None and daemon.poll() is None:
            daemon.kill()
        os.killpg(api.pid, signal.SIGKILL)
        api.wait()
