"""Job service under load, against real processes on localhost (Postgres + Redis + keyprint api/worker).

1. 200 concurrent submissions of ~2 MB photos (no worker running, so only the API is measured):
   errors, jobs recorded, submission latency; meanwhile pollers time ``GET /api/jobs/{id}``
   (median and p95).
2. Pipeline throughput (reconstruct + slice of 1600×1200 synthetic photos) with 1 and 2 worker
   processes: 60 jobs are queued first, then the workers start; jobs per minute from the first
   stage a worker started to the last job ``ready`` (the jobs' own timestamps).
   Target: 2 workers ≥ 1.7× one, on 2 cores, for jobs an operator submitted confirmed (none
   waits for a person); a submitter's jobs held for review, confirmed by the poller, alongside.

Prints one Markdown section (``## Job service``). Needs Postgres at 127.0.0.1:5432 and Redis at
127.0.0.1:6379, like the test suite.
"""

from __future__ import annotations

import asyncio
import io
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.harness import (  # noqa: E402
    Api,
    Children,
    create_token,
    free_port,
    fresh_postgres_database,
    wait_until,
)

REDIS = "redis://127.0.0.1:6379"
SUBMISSIONS = 200
POLLERS = 4
# Enough jobs that two workers' span is over ~10 s: the workers' start and the last job's tail
# are fixed costs, and a job is ~0.3 s of work since the vision step got faster (24 jobs gave 5 s).
PIPELINE_JOBS = 60
PHOTO_MB = 2.0


def fresh_database():
    return fresh_postgres_database(prefix="keyprint_bench")


@contextmanager
def fresh_redis_db():
    import redis

    me = uuid.uuid4().hex
    for db in range(15, 0, -1):
        r = redis.Redis.from_url(f"{REDIS}/{db}")
        if r.set("keyprint-test-owner", me, nx=True, ex=1800):
            r.flushdb()
            r.set("keyprint-test-owner", me, ex=1800)
            try:
                yield f"{REDIS}/{db}"
            finally:
                r.flushdb()
            return
    raise RuntimeError("no free Redis database")


@contextmanager
def farm(tmp: Path):
    with fresh_database() as pg, fresh_redis_db() as rd:
        data = tmp / f"data-{uuid.uuid4().hex[:6]}"
        env = {k: v for k, v in os.environ.items() if not k.startswith("KEYPRINT_")}
        env.update(KEYPRINT_DATA_DIR=str(data), KEYPRINT_DATABASE_URL=pg, KEYPRINT_BROKER_URL=rd,
                   PYTHONPATH=str(ROOT))
        children = Children(tmp / f"logs-{data.name}", env)
        port = free_port()
        try:
            api = children.start("api", ["api", "--host", "127.0.0.1", "--port", str(port)])
            probe = Api(f"http://127.0.0.1:{port}", None)
            wait_until(lambda: api.alive() and probe.healthy(), 90, "the API")
            probe.close()
            yield children, env, f"http://127.0.0.1:{port}", api
        finally:
            children.stop_all()


def synth_photo(tmp: Path, width: int, height: int, seed: int) -> tuple[bytes, str]:
    out = tmp / f"synth-{width}x{height}-{seed}"
    subprocess.run(
        [sys.executable, "-m", "services.cli", "synth", "--blank", "KW1", "--seed", str(seed),
         "--width", str(width), "--height", str(height), "-o", str(out)],
        cwd=ROOT, check=True, capture_output=True,
    )
    return (out / "photo.jpg").read_bytes(), (out / "annotations.json").read_text()


def photo_of_size(photo: bytes, mb: float) -> bytes:
    """The synthetic photo re-encoded (upscaled, JPEG quality 95) until it is about ``mb`` MB: a real
    decodable photo of that size, not padding."""
    from PIL import Image

    img = Image.open(io.BytesIO(photo))
    scale = 1.0
    while True:
        buf = io.BytesIO()
        img.resize((int(img.width * scale), int(img.height * scale))).save(buf, "JPEG", quality=95)
        if buf.tell() >= mb * 1e6 or scale > 4:
            return buf.getvalue()
        scale *= 1.04


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))]


async def submissions(url: str, token: str, photo: bytes, annotations: str) -> dict:
    headers = {"Authorization": f"Bearer {token}"}
    limits = httpx.Limits(max_connections=SUBMISSIONS + POLLERS + 4, max_keepalive_connections=50)
    async with httpx.AsyncClient(base_url=url, headers=headers, timeout=300, limits=limits) as http:
        r = await http.post("/api/jobs", files={"photo": ("p.jpg", photo, "image/jpeg")},
                            data={"annotations": annotations})
        r.raise_for_status()
        probe_id = r.json()["id"]
        stop = asyncio.Event()
        poll_lat: list[float] = []
        poll_errors = 0

        async def poll():
            nonlocal poll_errors
            while not stop.is_set():
                t0 = time.perf_counter()
                resp = await http.get(f"/api/jobs/{probe_id}")
                poll_lat.append(time.perf_counter() - t0)
                poll_errors += resp.status_code != 200
                await asyncio.sleep(0.02)

        async def submit(i: int):
            t0 = time.perf_counter()
            try:
                resp = await http.post("/api/jobs", files={"photo": (f"p{i}.jpg", photo, "image/jpeg")},
                                       data={"annotations": annotations})
                return resp.status_code, time.perf_counter() - t0
            except httpx.HTTPError as e:
                return type(e).__name__, time.perf_counter() - t0

        pollers = [asyncio.create_task(poll()) for _ in range(POLLERS)]
        await asyncio.sleep(0.5)
        idle_lat = list(poll_lat)
        t0 = time.perf_counter()
        results = await asyncio.gather(*(submit(i) for i in range(SUBMISSIONS)))
        wall = time.perf_counter() - t0
        stop.set()
        await asyncio.gather(*pollers)
        loaded_lat = poll_lat[len(idle_lat):]
        total = (await http.get("/api/jobs", params={"limit": 1})).json()["total"]
    codes = [c for c, _ in results]
    return {
        "errors": sum(c != 201 for c in codes),
        "codes": sorted({str(c) for c in codes}),
        "recorded": total - 1,
        "wall_s": wall,
        "submit_p50": statistics.median(t for _, t in results),
        "submit_p95": pct([t for _, t in results], 0.95),
        "get_n": len(loaded_lat),
        "get_p50": statistics.median(loaded_lat) if loaded_lat else float("nan"),
        "get_p95": pct(loaded_lat, 0.95) if loaded_lat else float("nan"),
        "get_idle_p50": statistics.median(idle_lat) if idle_lat else float("nan"),
        "poll_errors": poll_errors,
    }


def _t(s: str | None) -> datetime | None:
    return datetime.fromisoformat(s.replace("Z", "+00:00")) if s else None


def throughput(tmp: Path, workers: int, photos: list[tuple[bytes, str]], held: bool) -> dict:
    """Queue the jobs first, then start the workers and time the jobs through them.

    The span runs from the first stage any worker started to the last job ready, so neither the
    submissions (which would pace a fast farm) nor the workers' start-up is counted.
    ``held=False``: an operator submits the jobs confirmed, so none waits for a person and the
    span is the workers' alone (the scaling target). ``held=True``: a submitter's jobs, held for
    review where the photo does not confirm them; the poller confirms each as soon as it sees it.
    """
    with farm(tmp) as (children, env, url, _):
        api = Api(url, create_token(env, "submitter" if held else "operator", "bench"))
        ids = [api.submit(*photos[i % len(photos)], confirmed=not held)["id"] for i in range(PIPELINE_JOBS)]
        for w in range(workers):
            children.start(f"worker{w}", ["worker", "--concurrency", "1"])

        def through() -> bool:
            """All jobs ready or failed; one held in review is confirmed at once, as its owner would.

            One list request a poll (not one per job): the poller shares the workers' two cores."""
            listed = api.http.get("/api/jobs", params={"limit": 500}).json()["items"]
            statuses = {j["id"]: j["status"] for j in listed if j["id"] in set(ids)}
            for j, status in statuses.items():
                if status == "review":
                    api.confirm(j)
            return len(statuses) == len(ids) and all(st in ("ready", "failed") for st in statuses.values())

        wait_until(through, 900, f"{PIPELINE_JOBS} jobs through {workers} worker(s)", interval_s=0.5)
        jobs = [api.job(j) for j in ids]
        api.close()
    failed = [j for j in jobs if j["status"] != "ready"]
    if failed:
        raise RuntimeError(f"{len(failed)} jobs failed: {failed[0].get('error')}")
    start = min(_t(j["stages"]["reconstructing"]["started_at"]) for j in jobs)
    end = max(_t(j["stages"]["ready"]["started_at"]) for j in jobs)
    span = (end - start).total_seconds()
    busy = [
        (_t(j["stages"]["ready"]["started_at"]) - _t(j["stages"]["reconstructing"]["started_at"])).total_seconds()
        for j in jobs
    ]
    reviewed = sum("review" in j["stages"] for j in jobs)
    return {"span_s": span, "jobs_per_min": 60.0 * len(jobs) / span, "job_p50_s": statistics.median(busy),
            "reviewed": reviewed}


def api_errors(log_path: Path) -> list[str]:
    """The distinct exceptions the API logged (what its 5xx answers were), most frequent first."""
    from collections import Counter

    text = log_path.read_text(errors="replace") if log_path.exists() else ""
    found = Counter(ln.strip()[:160] for ln in text.splitlines()
                    if re.match(r"^[A-Za-z_.]+(Error|Exception|Timeout)\b", ln.strip()))
    return [f"{n}× `{msg}`" for msg, n in found.most_common(3)]


ROUNDS = 3


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="keyprint-bench-") as d:
        tmp = Path(d)
        base_photo, annotations = synth_photo(tmp, 1600, 1200, seed=3)
        big = photo_of_size(base_photo, PHOTO_MB)
        load_avg = os.getloadavg()[0]
        with farm(tmp) as (children, env, url, api_child):
            load = asyncio.run(submissions(url, create_token(env, "submitter", "bench"), big, annotations))
        causes = api_errors(api_child.log_path)
        photos = [synth_photo(tmp, 1600, 1200, seed=s) for s in (3, 5)]
        runs: dict[tuple[bool, int], list[dict]] = {(h, n): [] for h in (False, True) for n in (1, 2)}
        for _ in range(ROUNDS):  # alternate, so drift in the machine's load hits all alike
            for held in (False, True):
                for n in (1, 2):
                    runs[held, n].append(throughput(tmp, n, photos, held))
    med = {k: statistics.median(r["jobs_per_min"] for r in v) for k, v in runs.items()}
    ratio = med[False, 2] / med[False, 1]
    held_ratio = med[True, 2] / med[True, 1]
    cores = os.cpu_count()
    print("## Job service\n")
    print(f"`bench/bench_service.py`: real `keyprint api` and `keyprint worker` processes on Postgres and "
          f"Redis on localhost, {cores} cores shared with whatever else runs.\n")
    print("### Concurrent submissions\n")
    print("| submissions | photo | errors | jobs recorded | wall | submit p50 | submit p95 | "
          "`GET /api/jobs/{id}` p50 | p95 (n) | idle p50 |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    print(f"| {SUBMISSIONS} | {len(big) / 1e6:.2f} MB | {load['errors']} ({', '.join(load['codes'])}) | "
          f"{load['recorded']} | {load['wall_s']:.1f} s | {load['submit_p50'] * 1e3:.0f} ms | "
          f"{load['submit_p95'] * 1e3:.0f} ms | {load['get_p50'] * 1e3:.1f} ms | "
          f"{load['get_p95'] * 1e3:.1f} ms ({load['get_n']}) | {load['get_idle_p50'] * 1e3:.1f} ms |")
    ok = load["errors"] == 0 and load["recorded"] == SUBMISSIONS
    print(f"\nTarget: 0 errors and {SUBMISSIONS} jobs recorded: **{'met' if ok else 'NOT met'}**.")
    if causes:
        print(f"What the API logged for its errors: {'; '.join(causes)}.")
    print("\n### Pipeline throughput (reconstruct + slice, 1600×1200 photos)\n")
    print(f"{PIPELINE_JOBS} jobs queued first, then the workers started; {ROUNDS} rounds, 1 and 2 "
          f"workers and both kinds of job alternating; load average {load_avg:.1f} when the benchmark "
          "started. *Confirmed*: an operator submits the jobs confirmed, so none waits for a person "
          "(the workers' own throughput). *Held*: a submitter's jobs; those the photo does not confirm "
          "wait in review, and the benchmark confirms each as soon as its poll (every 0.5 s) sees it, "
          "as an attentive owner would.\n")
    print("| jobs | workers | jobs/min per round | median jobs/min | span per round (first stage started → last ready) | held for review |")
    print("| --- | ---: | --- | ---: | --- | ---: |")
    for held in (False, True):
        for n in (1, 2):
            rs = runs[held, n]
            per = ", ".join(f"{r['jobs_per_min']:.1f}" for r in rs)
            spans = ", ".join(f"{r['span_s']:.1f} s" for r in rs)
            print(f"| {'held' if held else 'confirmed'} | {n} | {per} | {med[held, n]:.1f} | {spans} | "
                  f"{statistics.median(r['reviewed'] for r in rs):.0f} of {PIPELINE_JOBS} |")
    print(f"\n2 workers / 1 worker (medians), confirmed jobs: **{ratio:.2f}×** (target ≥ 1.7× on 2 cores: "
          f"**{'met' if ratio >= 1.7 else 'NOT met'}**). Held jobs: {held_ratio:.2f}× (the workers wait "
          "for the confirmations once the queue runs dry; no target).")
    if ratio > 2.0 or max(r["jobs_per_min"] for r in runs[False, 1]) > 1.5 * min(r["jobs_per_min"] for r in runs[False, 1]):
        print("\nThe rounds swing with the other processes on this shared machine (a ratio above 2 on "
              "2 cores means its load fell during the run); rerun on a quiet machine for a clean ratio.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
