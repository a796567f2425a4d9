"""A real Celery worker process on real Redis: the chain runs, and a kill -9 mid-task is redelivered.

Each test gets its own Celery queue on the shared Redis, so parallel runs (and other suites)
never consume each other's tasks. Jobs are submitted through the API (TestClient) with the Redis
broker, exactly as in production; the worker is ``keyprint worker`` in its own process group.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid

import pytest

from shared.config import Settings
from tests.services.api.conftest import make_api

REPO = __import__("pathlib").Path(__file__).resolve().parents[3]


@pytest.fixture
def redis_settings(data_dir, redis_url, pg_url) -> Settings:
    return Settings(
        data_dir=data_dir,
        database_url=pg_url,
        broker_url=f"{redis_url}/0",
        celery_queue=f"keyprint-test-{uuid.uuid4().hex[:10]}",
        broker_visibility_timeout_s=4.0,
    )


def worker_env(settings: Settings) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("KEYPRINT_")}
    env.update(
        KEYPRINT_DATA_DIR=str(settings.data_dir),
        KEYPRINT_CELERY_QUEUE=settings.celery_queue,
        KEYPRINT_BROKER_VISIBILITY_TIMEOUT_S=str(settings.broker_visibility_timeout_s),
        PYTHONUNBUFFERED="1",
    )
    if settings.database_url:
        env["KEYPRINT_DATABASE_URL"] = settings.database_url
    if settings.broker_url:
        env["KEYPRINT_BROKER_URL"] = settings.broker_url
    return env


class Worker:
    def __init__(self, settings: Settings, log, extra_env=None):  # noqa: ANN001
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "worker", "--loglevel", "INFO"],
            env={**worker_env(settings), **(extra_env or {})}, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def kill9(self) -> None:
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.kill9()


@pytest.fixture
def workers(tmp_path):
    started: list[Worker] = []
    log = open(tmp_path / "worker.log", "w")  # noqa: SIM115

    def start(settings: Settings, extra_env=None) -> Worker:  # noqa: ANN001
        w = Worker(settings, log, extra_env)
        started.append(w)
        return w

    yield start
    for w in started:
        w.stop()
    log.close()


def confirm_if_held(api, job_id, timeout):  # noqa: ANN001
    """Wait for ready; a job held in review is confirmed by the operator (the slicing stage is then
    sent on its own). Returns the job and the statuses seen."""
    job, seen = wait_for(api, job_id, {"review", "ready", "failed"}, timeout)
    if job["status"] == "review":
        r = api.client.post(f"/api/jobs/{job_id}/confirm", headers=api.h("olga"))
        assert r.status_code == 200 and r.json()["status"] == "slicing", r.text
        job, more = wait_for(api, job_id, {"ready", "failed"}, timeout)
        seen += more
    return job, seen


def wait_for(api, job_id, statuses, timeout):  # noqa: ANN001
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        j = api.client.get(f"/api/jobs/{job_id}", headers=api.h("olga")).json()
        if not seen or seen[-1] != j["status"]:
            seen.append(j["status"])
        if j["status"] in statuses:
            return j, seen
        time.sleep(0.02)
    raise AssertionError(f"job {job_id} never reached {statuses}; went {seen}")


@pytest.fixture(scope="module")
def big_synthetic():
    """A 2400 x 1800 photo, so reconstruction lasts long enough to kill the worker inside it."""
    from services.worker.synth.scene import synthesize
    from shared.schemas.blank import BlankSpec
    from tests.services.api.conftest import SEED

    blank = next(BlankSpec.model_validate(b) for b in json.loads(SEED.read_text()) if b["name"] == "TRK-A")
    return synthesize(blank, seed=5, size=(2400, 1800))


@pytest.fixture(scope="module")
def huge_synthetic():
    """A 4000 x 3000 photo: decoding alone takes longer than the tiny limits below."""
    from services.worker.synth.scene import synthesize
    from shared.schemas.blank import BlankSpec
    from tests.services.api.conftest import SEED

    blank = next(BlankSpec.model_validate(b) for b in json.loads(SEED.read_text()) if b["name"] == "TRK-A")
    return synthesize(blank, seed=5, size=(4000, 3000))


def submit(api, syn) -> str:  # noqa: ANN001
    r = api.client.post("/api/jobs", headers=api.h("alice"),
                        files={"photo": ("k.jpg", syn.jpeg, "image/jpeg")},
                        data={"annotations": json.dumps(syn.annotations)})
    assert r.status_code == 201, r.text
    return r.json()["id"]


@pytest.mark.slow
@pytest.mark.redis
def test_a_worker_on_redis_reconstructs_and_slices_a_submitted_job(redis_settings, workers, big_synthetic):
    api = make_api(redis_settings)
    workers(redis_settings)
    job_id = submit(api, big_synthetic)
    job, seen = confirm_if_held(api, job_id, timeout=90)
    assert job["status"] == "ready", job["error"]
    assert seen[-1] == "ready" and "failed" not in seen
    assert {"key.stl", "key.gcode", "report.json"} <= set(job["artifacts"])
    assert job["metrics"]["layers"] > 0 and job["metrics"]["print_time_s"] > 0
    gcode = api.client.get(f"/api/jobs/{job_id}/artifacts/key.gcode", headers=api.h("printer"))
    assert gcode.status_code == 200 and b"G1 " in gcode.content


@pytest.mark.slow
@pytest.mark.redis
def test_a_worker_killed_mid_reconstruct_is_redelivered_to_the_next(redis_settings, workers, big_synthetic):
    api = make_api(redis_settings)
    first = workers(redis_settings)
    job_id = submit(api, big_synthetic)
    wait_for(api, job_id, {"reconstructing"}, timeout=60)
    first.kill9()  # the whole process group: the main process and its pool child
    j = api.client.get(f"/api/jobs/{job_id}", headers=api.h("olga")).json()
    assert j["status"] == "reconstructing", "the kill must land inside the reconstruction"
    workers(redis_settings)
    job, _ = confirm_if_held(api, job_id, timeout=90)
    assert job["status"] == "ready", job["error"]
    assert job["attempts"] == 1  # the redelivered run restarted the stage, it was not a new attempt
    actions = [a["action"] for a in api.client.get(f"/api/jobs/{job_id}/audit", headers=api.h("olga")).json()]
    assert "restart:reconstructing" in actions
    assert actions.count("status:submitted->reconstructing") == 1


def test_the_hard_time_limit_fails_the_job_in_the_main_process(sqlite_settings):
    """Celery calls ``on_failure`` in the worker's main process when it kills a child at the hard
    limit (celery/worker/request.py ``on_timeout``); the job must not stay in its stage."""
    from billiard.exceptions import TimeLimitExceeded

    from services.worker.celery_app import make_celery
    from services.worker.jobs import get_database
    from services.worker.tasks import reconstruct
    from shared.jobs import create_job, get_job, new_job_id, transition
    from shared.schemas.annotations import Annotations
    from shared.schemas.job import JobStatus

    app = make_celery(sqlite_settings)
    app.loader.import_default_modules()
    task = app.tasks[reconstruct.name]
    db = get_database(sqlite_settings)
    job_id = new_job_id()
    with db.session() as s:
        job = create_job(s, job_id=job_id, owner="alice", annotations=Annotations(blank="TRK-A"), photo="p.jpg")
        transition(s, job, JobStatus.reconstructing, actor="worker")
    task.on_failure(TimeLimitExceeded(110.0), "task-1", (job_id,), {}, None)
    with db.session() as s:
        job = get_job(s, job_id)
        assert job.status == "failed"
        assert job.error == "reconstructing: killed at the hard time limit of 110 s"


def test_limits_that_cannot_work_are_refused(sqlite_settings):
    from services.worker.celery_app import make_celery
    from shared.errors import UserError

    with pytest.raises(UserError, match="task_soft_time_limit_s .* must be below task_time_limit_s"):
        make_celery(sqlite_settings.model_copy(update={"task_soft_time_limit_s": 60, "task_time_limit_s": 1}))


def test_processes_preparing_the_embedded_broker_at_once_all_succeed(sqlite_settings):
    """kombu's SQLAlchemy transport creates its tables and its queue row under a lock of one
    process: a worker and the API starting together failed ("table kombu_queue already exists",
    or on the queue's unique name) and the worker exited (``keyprint serve``'s demo then waited
    for ever). ``prepare_broker`` survives both races."""
    import sqlite3

    from services.worker.celery_app import make_celery, prepare_broker

    go = sqlite_settings.data_dir / "go"
    code = (
        "import sys, time, pathlib\n"
        f"sys.path.insert(0, {str(REPO)!r})\n"
        "from services.worker.celery_app import make_celery, prepare_broker\n"
        "from shared.config import Settings\n"
        f"app = make_celery(Settings(data_dir={str(sqlite_settings.data_dir)!r}))\n"
        f"while not pathlib.Path({str(go)!r}).exists(): time.sleep(0.001)\n"
        "prepare_broker(app)\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("KEYPRINT_")}
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stderr=subprocess.PIPE, text=True)
             for _ in range(6)]
    time.sleep(3.0)  # all imported and waiting
    go.touch()
    for p in procs:
        _, err = p.communicate(timeout=60)
        assert p.returncode == 0, err[-2000:]
    prepare_broker(make_celery(sqlite_settings))  # and again: idempotent
    broker_db = sqlite_settings.resolved_broker_url.split("sqlite:///", 1)[1]
    with sqlite3.connect(broker_db) as db:
        names = [r[0] for r in db.execute("SELECT name FROM kombu_queue")]
    assert names == [sqlite_settings.celery_queue]
