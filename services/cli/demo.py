"""``keyprint demo`` (what ``make run`` does): the whole job story on one laptop, through the API.

It starts ``keyprint serve`` with one simulated printer as a child (its log goes to
``DATA/logs/serve.log``; the tokens serve creates go to ``DATA/demo-tokens.json``), waits for
``/healthz``, submits the bundled
example photo and annotations as the submitter, confirms the suggestion if the job waits in review
(saying why it was held, as the dashboard shows an operator), approves the sliced job as the
operator, shows
the job's stage, print progress and temperatures until the simulated print completes, says where
the artifacts are, and leaves the server running until Ctrl-C (or exits at once with
``--exit-when-done``). Everything goes through the public HTTP API, as a real client would.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

from services.cli.service import port_free
from shared.config import get_settings
from shared.errors import UserError

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "examples"
TERMINAL = {"completed", "failed", "cancelled", "interrupted"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="start the server, submit the example, approve it and print it")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--photo", type=Path, default=EXAMPLES / "photo.jpg")
    p.add_argument("--annotations", type=Path, default=EXAMPLES / "annotations.json")
    p.add_argument(
        "--time-scale", type=float, default=30.0,
        help="simulated printer speed-up (the example prints in about a minute at 30)",
    )
    p.add_argument("--sim-baud", type=int, default=115200, metavar="B",
                   help="the simulated printer's serial line rate (default 115200, the D300's)")
    p.add_argument("--timeout", type=float, default=600.0, help="give up on the job after this many s")
    p.add_argument("--exit-when-done", action="store_true", help="stop the server once the print ends")
    p.set_defaults(func=cmd_demo)


def read_tokens(path: Path) -> dict[str, str]:
    """The tokens ``keyprint serve --tokens-file`` wrote: operator, submitter, printer."""
    try:
        tokens = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"keyprint serve did not write its tokens to {path}: {e}") from e
    missing = {"operator", "submitter"} - set(tokens)
    if missing:
        raise UserError(f"{path} has no {', '.join(sorted(missing))} token")
    return tokens


class Server:
    """``keyprint serve`` as a child process in its own process group (so Ctrl-C reaches all of it)."""

    def __init__(self, argv: list[str], env: dict[str, str], log_path: Path):
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log_path = log_path
        self._log = open(log_path, "ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "serve", *argv],
            stdout=self._log, stderr=subprocess.STDOUT, env=env, start_new_session=True,
        )

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_tail(self, n: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    def stop(self, timeout_s: float = 20.0) -> None:
        if self.alive():
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
            except ProcessLookupError:
                pass
        self._log.close()


def wait_healthy(http, server: Server, timeout_s: float = 90.0) -> dict:
    import httpx

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not server.alive():
            raise UserError(f"keyprint serve exited ({server.proc.returncode}):\n{server.log_tail()}")
        try:
            r = http.get("/healthz", timeout=2.0)
            if r.status_code == 200 and r.json().get("status") == "ok":
                return r.json()
        except httpx.HTTPError:
            pass
        time.sleep(0.25)
    raise UserError(f"the server did not become healthy in {timeout_s:.0f} s; see {server.log_path}")


def _temps(printer: dict | None) -> str:
    if not printer:
        return ""
    t = printer.get("temperatures") or {}

    def one(label, d):
        a, g = (d or {}).get("actual"), (d or {}).get("target")
        if a is None:
            return ""
        return f"{label} {a:5.1f}/{g or 0:.0f}°C"

    return "  ".join(x for x in (one("hotend", t.get("tool")), one("bed", t.get("bed"))) if x)


def progress_line(job: dict, printer: dict | None, elapsed_s: float) -> str:
    """One terminal line: stage, print percent, layer, ETA, temperatures."""
    parts = [f"[{elapsed_s:6.1f}s]", f"{job['status']:<14}"]
    prog = job.get("progress") or (printer or {}).get("progress")
    if job["status"] in ("printing", "paused") and prog:
        bar_w = 24
        pct = float(prog.get("percent") or 0.0)
        fill = int(round(bar_w * pct / 100.0))
        parts.append(f"[{'#' * fill}{'.' * (bar_w - fill)}] {pct:5.1f}%")
        if prog.get("layer") is not None:
            parts.append(f"layer {prog['layer']}/{prog.get('layers') or '?'}")
        if prog.get("eta_s") is not None:
            parts.append(f"ETA {prog['eta_s']:.0f}s")
    if job["status"] in ("queued", "printing", "paused"):
        parts.append(_temps(printer))
    return "  ".join(p for p in parts if p)


def cmd_demo(args: argparse.Namespace) -> int:
    import httpx

    if args.time_scale <= 0 or args.sim_baud <= 0:
        raise UserError(f"--time-scale {args.time_scale:g} and --sim-baud {args.sim_baud} must be positive")
    settings = get_settings()
    settings.ensure_dirs()
    for f in (args.photo, args.annotations):
        if not f.is_file():
            raise UserError(f"the example file {f} is missing (run `keyprint synth` to make one)")
    annotations = args.annotations.read_text()
    try:
        json.loads(annotations)
    except ValueError as e:
        raise UserError(f"{args.annotations} is not JSON: {e}") from e
    if not port_free(args.host, args.port):
        raise UserError(f"port {args.port} on {args.host} is in use: is a keyprint server already running?")

    env = dict(os.environ)
    env["KEYPRINT_DATA_DIR"] = str(settings.data_dir)
    say(f"data dir {settings.data_dir}")
    base = f"http://{args.host}:{args.port}"
    tokens_file = settings.data_dir / "demo-tokens.json"
    tokens_file.unlink(missing_ok=True)
    server = Server(
        ["--host", args.host, "--port", str(args.port), "--sim-printers", "1",
         "--sim-time-scale", f"{args.time_scale:g}", "--sim-baud", str(args.sim_baud),
         "--tokens-file", str(tokens_file)],
        env, settings.data_dir / "logs" / "serve.log",
    )
    say(f"starting keyprint serve (log: {server.log_path})")
    try:
        with httpx.Client(base_url=base, timeout=30.0) as http:
            health = wait_healthy(http, server)
            say(f"server up at {base}: database {health.get('database')}, broker {health.get('broker')}")
            tokens = read_tokens(tokens_file)
            say(f"operator token {tokens['operator']} (also in {tokens_file})")
            job = run_story(http, args, annotations, tokens["submitter"], tokens["operator"], server)
            if job["status"] != "completed":
                say(f"job {job['id']} ended {job['status']}: {job.get('error') or 'no reason given'}")
                return 1
            show_artifacts(job, settings.data_dir, base)
        if args.exit_when_done:
            return 0
        say(f"the server keeps running at {base} (dashboard {base}/); press Ctrl-C to stop it")
        signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
        while server.alive():
            time.sleep(0.5)
        say(f"keyprint serve exited ({server.proc.returncode}); see {server.log_path}")
        return 1
    except KeyboardInterrupt:
        say("stopping the server")
        return 0
    finally:
        server.stop()


def run_story(http, args, annotations: str, submitter: str, operator: str, server: Server) -> dict:
    sub_h = {"Authorization": f"Bearer {submitter}"}
    op_h = {"Authorization": f"Bearer {operator}"}
    with open(args.photo, "rb") as photo:
        r = http.post(
            "/api/jobs", headers=sub_h,
            files={"photo": (args.photo.name, photo, "image/jpeg")},
            data={"annotations": annotations},
        )
    if r.status_code != 201:
        raise UserError(f"the API refused the example job ({r.status_code}): {_detail(r)}")
    job = r.json()
    say(f"submitted job {job['id']} (blank {job['blank']}) as submitter")
    t0 = time.monotonic()
    tty = sys.stdout.isatty()
    last = ""
    approved = False
    confirmed = False
    shown: set[str] = set()
    while True:
        if not server.alive():
            raise UserError(f"keyprint serve exited during the demo:\n{server.log_tail()}")
        job = http.get(f"/api/jobs/{job['id']}", headers=sub_h).json()
        printer = None
        if job.get("printer"):
            pr = http.get(f"/api/printers/{job['printer']}", headers=op_h)
            printer = pr.json() if pr.status_code == 200 else None
        for name, took in _finished_stages(job, shown):
            _newline(tty, last)
            print(f"[{time.monotonic() - t0:6.1f}s] {name:<14} done in {took:.1f} s", flush=True)
            last = ""
        if job["status"] == "review" and not confirmed:
            _newline(tty, last)
            say(f"held for review: {review_reason(job.get('review') or {})}; confirming the "
                "suggestion as operator (the dashboard offers Confirm and Correct)")
            r = http.post(f"/api/jobs/{job['id']}/confirm", headers=op_h, json={})
            if r.status_code != 200:
                raise UserError(f"confirmation refused ({r.status_code}): {_detail(r)}")
            confirmed = True
            last = ""
            continue
        if job["status"] == "ready" and not approved:
            _newline(tty, last)
            m = job.get("metrics") or {}
            say(
                f"sliced: {m.get('layers') or '?'} layers, print estimate "
                f"{(m.get('print_time_s') or 0) / 60:.1f} min, {m.get('filament_g') or 0:.2f} g; "
                f"px/mm {m.get('px_per_mm') or 0:.2f}; approving as operator"
            )
            r = http.post(f"/api/jobs/{job['id']}/approve", headers=op_h, json={})
            if r.status_code not in (200, 202):
                raise UserError(f"approval refused ({r.status_code}): {_detail(r)}")
            approved = True
            last = ""
            continue
        line = progress_line(job, printer, time.monotonic() - t0)
        if tty:
            sys.stdout.write("\r" + line.ljust(110)[:110])
            sys.stdout.flush()
        elif _stage(line) != _stage(last) or _pct_step(job) != _pct_step_of(last):
            print(line, flush=True)
        last = line
        if job["status"] in TERMINAL:
            _newline(tty, last)
            return job
        if time.monotonic() - t0 > args.timeout:
            _newline(tty, last)
            raise UserError(f"job {job['id']} still {job['status']} after {args.timeout:.0f} s")
        time.sleep(0.5)


def review_reason(review: dict) -> str:
    """Why a job waits for a person, from its ``review`` block: what scored low, what the photo
    allows."""
    from services.worker.vision.confidence import LOW

    low = [f"{kind[:-1]} {name} {v:.2f}" for kind in ("corners", "curves")
           for name, v in (review.get(kind) or {}).items() if v < LOW]
    parts = [f"confidence {review['confidence']:.2f}"] if review.get("confidence") is not None else []
    if low:
        parts.append(f"below {LOW:g}: {', '.join(low)}")
    dev = review.get("predicted_max_deviation_mm")
    if dev is not None:
        parts.append(f"predicted worst deviation {dev:.3f} mm")
    if review.get("auto"):
        parts.append(f"found without clicks: {' and '.join(review['auto'])}")
    return "; ".join(parts) or "the photo did not confirm the annotations"


def show_artifacts(job: dict, data_dir: Path, base: str) -> None:
    m = job.get("metrics") or {}
    say(f"job {job['id']} completed: printed in {m.get('actual_print_s') or 0:.0f} s (simulated)")
    jobdir = data_dir / "jobs" / job["id"]
    say(f"artifacts in {jobdir}:")
    for name in job.get("artifacts") or []:
        path = jobdir / name
        size = f"{path.stat().st_size:>9,d} B" if path.exists() else "(on the server)"
        print(f"    {name:<14} {size}   {base}/api/jobs/{job['id']}/artifacts/{name}")
    say(f"dashboard: {base}/   API docs: {base}/docs")


def _detail(r) -> str:
    try:
        return str(r.json().get("detail"))
    except ValueError:
        return r.text[:200]


def _finished_stages(job: dict, shown: set[str]) -> list[tuple[str, float]]:
    """Stages the job has finished since the last poll, in order, with how long each took.

    Read from the job's own stage times, so a stage shorter than the polling interval (a small
    photo on a fast worker) is still reported.
    """
    done = []
    for name, t in (job.get("stages") or {}).items():
        if name in shown or not (t.get("started_at") and t.get("finished_at")):
            continue
        start = datetime.fromisoformat(t["started_at"].replace("Z", "+00:00"))
        end = datetime.fromisoformat(t["finished_at"].replace("Z", "+00:00"))
        done.append((start, name, (end - start).total_seconds()))
    done.sort()
    shown.update(name for _, name, _ in done)
    return [(name, took) for _, name, took in done]


def _stage(line: str) -> str:
    return line.split("]", 1)[1].split()[0] if "]" in line else ""


def _pct_step(job: dict) -> int:
    p = (job.get("progress") or {}).get("percent") or 0.0
    return int(p // 10)


def _pct_step_of(line: str) -> int:
    try:
        return int(float(line.split("%")[0].split()[-1]) // 10)
    except (ValueError, IndexError):
        return 0


def _newline(tty: bool, last: str) -> None:
    if tty and last:
        print()


def say(msg: str) -> None:
    print(f"keyprint demo: {msg}", flush=True)
