"""``keyprint serve | api | worker | tokens``: the job service's processes and its API tokens.

``serve`` is the all-in-one embedded mode: the API (uvicorn), one Celery worker subprocess on the
embedded broker (or Redis when ``KEYPRINT_BROKER_URL`` says so), and N simulated printers, each a
``keyprint simulate-printer`` subprocess driven by its own ``keyprint printer-daemon``. Children
are started in their own process group and stopped (SIGTERM, then SIGKILL) when serve exits by
Ctrl-C or SIGTERM; their output is relayed line by line with a ``[name]`` prefix.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from shared.config import Settings, get_settings
from shared.errors import UserError

PY = sys.executable
log = logging.getLogger("keyprint.serve")
STOP_GRACE_S = 8.0


def register(sub: argparse._SubParsersAction) -> None:
    serve = sub.add_parser("serve", help="run the API, a worker and simulated printers on this machine")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--sim-printers", type=int, default=1, metavar="N",
                       help="simulated printers, each with its own daemon (default 1; 0 for none)")
    serve.add_argument("--sim-time-scale", type=float, default=10.0, metavar="X",
                       help="simulated motion runs X times faster than real time")
    serve.add_argument("--sim-baud", type=int, default=115200, metavar="B",
                       help="the simulated printers' serial line rate, emulated both ways (default 115200, the D300's)")
    serve.add_argument("--workers", type=int, default=1, help="Celery worker processes (default 1)")
    serve.add_argument("--tokens-file", type=Path,
                       help="write the operator/submitter/printer tokens here as JSON (default DATA/serve-tokens.json)")
    serve.set_defaults(func=cmd_serve)

    api = sub.add_parser("api", help="run only the HTTP API (uvicorn)")
    api.add_argument("--host", default="127.0.0.1")
    api.add_argument("--port", type=int, default=8000)
    api.set_defaults(func=cmd_api)

    worker = sub.add_parser("worker", help="run a Celery worker for the reconstruct and slice tasks")
    worker.add_argument("--concurrency", type=int, default=1, help="task processes (default 1)")
    worker.add_argument("--loglevel", default="INFO")
    worker.add_argument("--hostname", help="the worker's node name (default keyprint-<pid>@<host>)")
    worker.set_defaults(func=cmd_worker)

    tokens = sub.add_parser("tokens", help="API tokens: create, list, revoke")
    ts = tokens.add_subparsers(dest="tokens_command", required=True, parser_class=type(tokens))
    create = ts.add_parser("create", help="create a token; the secret is printed alone on the last line")
    create.add_argument("--role", required=True, help="submitter | operator | admin | printer")
    create.add_argument("--name", help="who it is for (jobs are owned by this name)")
    create.set_defaults(func=cmd_tokens_create)
    ls = ts.add_parser("list", help="list tokens (never their secrets)")
    ls.add_argument("--json", action="store_true")
    ls.set_defaults(func=cmd_tokens_list)
    rv = ts.add_parser("revoke", help="revoke a token by id")
    rv.add_argument("id", type=int)
    rv.set_defaults(func=cmd_tokens_revoke)


# --- tokens -----------------------------------------------------------------------------------


def cmd_tokens_create(args: argparse.Namespace) -> int:
    from shared.auth import create_token
    from shared.db import open_database

    db = open_database(get_settings())
    with db.session() as s:
        row, secret = create_token(s, args.role, args.name)
        print(f"created {row.role} token {row.id} for {row.name!r} (shown once; store it now):")
    print(secret)
    return 0


def cmd_tokens_list(args: argparse.Namespace) -> int:
    from shared.auth import list_tokens
    from shared.db import open_database
    from shared.schemas.job import TokenPublic

    db = open_database(get_settings())
    with db.session() as s:
        rows = [TokenPublic.model_validate(r, from_attributes=True) for r in list_tokens(s)]
    if args.json:
        print(json.dumps([r.model_dump(mode="json") for r in rows], indent=2))
        return 0
    print(f"{'ID':>4}  {'ROLE':<10} {'NAME':<24} {'CREATED':<20} STATE")
    for r in rows:
        state = f"revoked {r.revoked_at:%Y-%m-%d %H:%M}" if r.revoked_at else "active"
        print(f"{r.id:>4}  {r.role:<10} {r.name:<24} {r.created_at:%Y-%m-%d %H:%M:%S}  {state}")
    return 0


def cmd_tokens_revoke(args: argparse.Namespace) -> int:
    from shared.auth import revoke_token
    from shared.db import open_database

    db = open_database(get_settings())
    with db.session() as s:
        row = revoke_token(s, args.id)
        print(f"revoked token {row.id} ({row.role}, {row.name!r})")
    return 0


# --- worker and API -------------------------------------------------------------------------


def cmd_worker(args: argparse.Namespace) -> int:
    from services.worker.celery_app import make_celery, prepare_broker
    from shared.db import open_database

    if args.concurrency < 1:
        raise UserError("--concurrency must be at least 1")
    settings = get_settings()
    open_database(settings).engine.dispose()  # migrate once, before the pool forks
    app = make_celery(settings)
    prepare_broker(app)  # an embedded broker's queue, before the consumer declares it again
    hostname = args.hostname or f"keyprint-{os.getpid()}@{socket.gethostname()}"
    argv = [
        "worker", "--pool=prefork", f"--concurrency={args.concurrency}", f"--loglevel={args.loglevel}",
        "-Q", settings.celery_queue, "-n", hostname, "--without-gossip", "--without-mingle", "--without-heartbeat",
    ]
    if not settings.resolved_broker_url.startswith(("redis", "amqp")):
        app.conf.worker_enable_remote_control = False  # no fanout on the embedded transports
    app.worker_main(argv)
    return 0


def _uvicorn_server(app, host: str, port: int):  # noqa: ANN001
    import uvicorn

    class Server(uvicorn.Server):
        """Ends the SSE streams as soon as shutdown starts, so it does not wait for clients."""

        def handle_exit(self, sig, frame):  # noqa: ANN001
            app.state.stopping.set()
            super().handle_exit(sig, frame)

    config = uvicorn.Config(app, host=host, port=port, log_level="info", timeout_graceful_shutdown=5,
                            proxy_headers=True, access_log=False)
    return Server(config)


def cmd_api(args: argparse.Namespace) -> int:
    from services.api.app import create_app

    settings = get_settings()
    _uvicorn_server(create_app(settings), args.host, args.port).run()
    return 0


# --- serve: everything on one machine ---------------------------------------------------------


class Child:
    """A subprocess in its own process group whose output is relayed with a ``[name]`` prefix."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], *, first_line: bool = False):
        self.name, self.argv, self.env = name, argv, env
        self.kind = argv[3]  # "worker" | "simulate-printer" | "printer-daemon"
        self.kind = {"simulate-printer": "sim", "printer-daemon": "daemon"}.get(self.kind, self.kind)
        self.reported = False
        self.proc = subprocess.Popen(
            argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
            start_new_session=True, preexec_fn=_die_with_parent,
        )
        self._first: list[str] = []
        self._got_first = threading.Event()
        self._relay = threading.Thread(target=self._pump, daemon=True, name=f"relay-{name}")
        self._want_first = first_line
        self._relay.start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if self._want_first and not self._got_first.is_set():
                self._first.append(line.strip())
                self._got_first.set()
                continue
            sys.stdout.write(f"[{self.name}] {line}")
            sys.stdout.flush()
        self._got_first.set()

    def first_line(self, timeout: float) -> str:
        if not self._got_first.wait(timeout) or not self._first:
            raise UserError(f"{self.name} did not start (no output within {timeout:g} s)")
        return self._first[0]

    def stop(self) -> None:
        """SIGTERM to the child itself (a Celery worker then stops its own pool: warm shutdown)."""
        if self.proc.poll() is None:
            self.proc.terminate()

    def wait_or_kill(self, deadline: float) -> None:
        try:
            self.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            print(f"[serve] {self.name} did not stop in time; killing it", flush=True)
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait()


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM it if serve dies, even by SIGKILL (Linux prctl)."""
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def port_free(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _child_env(settings: Settings) -> dict[str, str]:
    env = dict(os.environ)
    env["KEYPRINT_DATA_DIR"] = str(settings.data_dir)
    env["PYTHONUNBUFFERED"] = "1"
    if settings.database_url:
        env["KEYPRINT_DATABASE_URL"] = settings.database_url
    if settings.broker_url:
        env["KEYPRINT_BROKER_URL"] = settings.broker_url
    return env


def serve_tokens(settings: Settings) -> dict[str, str]:
    """Fresh operator, submitter and printer tokens for this run (older ones stay valid)."""
    from shared.auth import create_token
    from shared.db import open_database

    db = open_database(settings)
    out = {}
    with db.session() as s:
        for role in ("operator", "submitter", "printer"):
            _, out[role] = create_token(s, role, f"serve-{role}")
    db.engine.dispose()
    return out


MAX_RESTARTS, RESTART_WINDOW_S = 5, 60.0  # a worker that keeps dying stops serve instead of looping


def cmd_serve(args: argparse.Namespace) -> int:
    from services.api.app import create_app

    if args.sim_printers < 0 or args.workers < 1:
        raise UserError("--sim-printers must be >= 0 and --workers >= 1")
    if args.sim_time_scale <= 0:
        raise UserError("--sim-time-scale must be positive")
    if args.sim_baud <= 0:
        raise UserError(f"--sim-baud {args.sim_baud}: must be positive")
    if not port_free(args.host, args.port):
        raise UserError(f"{args.host}:{args.port} is already in use (pick another --port)")
    logging.basicConfig(level=logging.INFO, format="[api] %(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)
    settings = get_settings()
    tokens = serve_tokens(settings)
    tokens_file = args.tokens_file or settings.data_dir / "serve-tokens.json"
    from shared.files import atomic_write_text

    atomic_write_text(tokens_file, json.dumps(tokens, indent=2) + "\n")
    os.chmod(tokens_file, 0o600)
    env = _child_env(settings)
    url = f"http://{args.host}:{args.port}"
    children: list[Child] = []
    server = api = None
    failed = False  # the workers kept dying: serve stops with an error

    def on_sigterm(*_a) -> None:  # noqa: ANN002
        raise KeyboardInterrupt  # the same orderly stop as Ctrl-C, wherever startup is

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        from services.worker.celery_app import make_celery, prepare_broker

        prepare_broker(make_celery(settings))  # the queue exists before the workers and the API race for it
        for i in range(args.workers):
            children.append(Child(f"worker-{i + 1}", [PY, "-m", "services.cli", "worker",
                                                      "--hostname", f"serve-{i + 1}@%h"], env))
        app = create_app(settings)
        server = _uvicorn_server(app, args.host, args.port)
        api = threading.Thread(target=server.run, name="uvicorn", daemon=True)
        api.start()
        _wait_listening(args.host, args.port, server)
        for i in range(args.sim_printers):
            name = f"sim-{i + 1}"
            sim = Child(f"{name}-sim", [PY, "-m", "services.cli", "simulate-printer",
                                        "--time-scale", f"{args.sim_time_scale:g}", "--baud", str(args.sim_baud)],
                        env, first_line=True)
            children.append(sim)
            pty = sim.first_line(timeout=30).split()[-1]
            denv = dict(env, KEYPRINT_PRINTER_TOKEN=tokens["printer"])
            children.append(Child(name, [PY, "-m", "services.cli", "printer-daemon", "--api", url,
                                         "--printer", name, "--port", pty, "--baud", str(args.sim_baud)], denv))
        print(f"Keyprint is running at {url}  (dashboard {url}/, API docs {url}/docs)", flush=True)
        print(f"operator token:  {tokens['operator']}", flush=True)
        print(f"submitter token: {tokens['submitter']}", flush=True)
        print(f"tokens also in {tokens_file}; data in {settings.data_dir}; Ctrl-C stops everything", flush=True)
        restarts: list[float] = []
        while api.is_alive():
            for i, c in enumerate(children):
                code = c.proc.poll()
                if code is None or c.reported:
                    continue
                c.reported = True
                print(f"[serve] {c.name} exited with code {code}", flush=True)
                if c.kind == "worker":  # without a worker every job would wait in submitted
                    now = time.monotonic()
                    restarts = [t for t in restarts if now - t < RESTART_WINDOW_S] + [now]
                    if len(restarts) > MAX_RESTARTS:
                        print(f"[serve] workers exited {len(restarts)} times within {RESTART_WINDOW_S:g} s; "
                              "stopping (see the log above)", flush=True)
                        failed = True
                        raise KeyboardInterrupt
                    print(f"[serve] restarting {c.name}", flush=True)
                    children[i] = Child(c.name, c.argv, c.env)
            api.join(timeout=0.5)
    except KeyboardInterrupt:
        print("[serve] stopping: printer daemons, simulators, workers, then the API", flush=True)
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not cut the cleanup
        # daemons first, while the API still answers (they report the print they stop)
        for group in (lambda c: c.kind == "daemon", lambda c: c.kind == "sim", lambda c: c.kind == "worker"):
            members = [c for c in children if group(c)]
            for c in members:
                c.stop()
            deadline = time.monotonic() + STOP_GRACE_S
            for c in members:
                c.wait_or_kill(deadline)
            log.info("stopped %s in %.1f s", ", ".join(c.name for c in members) or "-",
                     STOP_GRACE_S - (deadline - time.monotonic()))
        if server is not None:
            t0 = time.monotonic()
            server.should_exit = True
            app.state.stopping.set()
            api.join(timeout=STOP_GRACE_S)
            log.info("stopped the API in %.1f s", time.monotonic() - t0)
        signal.signal(signal.SIGTERM, previous)
        print("[serve] stopped", flush=True)
    return 1 if failed else 0


def _wait_listening(host: str, port: int, server, timeout: float = 30.0) -> None:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if server.started:
            return
        time.sleep(0.05)
    raise UserError(f"the API did not start listening on {host}:{port} within {timeout:g} s")
