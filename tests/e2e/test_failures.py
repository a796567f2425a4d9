"""Processes die and the farm loses nothing: a worker killed mid-task, an API restarted mid-flow,
a printer daemon killed mid-print. Real Postgres, Redis, Celery and simulated printers.
"""

from __future__ import annotations

import time

import pytest

from shared.schemas.job import ARTIFACTS
from tests.e2e.conftest import artifact, check_artifact
from tests.harness import wait_until

pytestmark = [pytest.mark.slow, pytest.mark.postgres, pytest.mark.redis]


def test_a_worker_killed_during_reconstruction_is_replaced_and_the_job_completes(farm, synthetic_key):
    photo, annotations = synthetic_key
    farm.start_api()
    worker = farm.start_worker("doomed")
    farm.start_printer("p1")
    alice = farm.client("submitter")
    bob = farm.client("operator")
    job = alice.submit(photo, annotations)
    alice.wait_status(job["id"], "reconstructing", timeout_s=60)

    worker.kill9()  # the machine dies with the task unacknowledged
    time.sleep(1.0)
    assert alice.job(job["id"])["status"] == "reconstructing", "nobody else touched it"

    farm.start_worker("replacement")  # Redis hands the task over after its visibility timeout
    ready = alice.wait_ready(job["id"], timeout_s=90, reviewer=bob)
    assert set(ARTIFACTS) <= set(ready["artifacts"])
    bob.approve(job["id"])
    done = bob.wait_status(job["id"], "completed", timeout_s=60)
    assert done["attempts"] >= 1
    check_artifact("key.stl", artifact(alice, job["id"], "key.stl"))
    starts = [a for a in alice.audit(job["id"]) if a["action"].endswith("->reconstructing")]
    assert len(starts) >= 1


def test_restarting_the_api_mid_flow_loses_nothing(farm, synthetic_key):
    photo, annotations = synthetic_key
    farm.env["KEYPRINT_PRINTER_STALE_S"] = "20"  # an API restart takes a few seconds
    farm.start_api()
    farm.start_worker()
    farm.start_printer("p1", "--time-scale", "150", "--baud", "0")
    farm.wait_printer("p1", "operational")
    alice = farm.client("submitter")
    bob = farm.client("operator")
    first = alice.submit(photo, annotations)
    second = alice.submit(photo, annotations)
    alice.wait_status(first["id"], {"reconstructing", "review", "slicing", "ready"}, timeout_s=60)

    farm.kill_api()  # while the worker is busy: it writes to Postgres, not through the API
    farm.start_api()
    for j in (first, second):  # the owner confirms a job held in review
        alice.wait_ready(j["id"], timeout_s=120)

    bob.approve(first["id"], printer="p1")
    bob.wait_status(first["id"], "printing", timeout_s=30)
    wait_until(lambda: (bob.printer("p1").get("progress") or {}).get("lines_sent", 0) > 5, 30, "the print to run")
    farm.kill_api()  # mid-print, for less than the staleness limit: the daemon carries on
    time.sleep(1.0)
    farm.start_api()
    assert bob.job(first["id"])["status"] in ("printing", "completed")
    done = bob.wait_status(first["id"], "completed", timeout_s=120)
    assert done["error"] is None

    listing = bob.http.get("/api/jobs", params={"limit": 50}).json()
    assert listing["total"] == 2
    assert {j["id"] for j in listing["items"]} == {first["id"], second["id"]}
    assert alice.job(second["id"])["status"] == "ready"
    for name in ARTIFACTS:
        check_artifact(name, artifact(alice, first["id"], name))
    actions = [a["action"] for a in alice.audit(first["id"])]
    assert actions[0] == "submit" and "approve" in actions and "claim" in actions


def test_a_daemon_killed_mid_print_interrupts_the_job_and_the_printer_comes_back(farm, synthetic_key):
    photo, annotations = synthetic_key
    farm.start_api()
    farm.start_worker()
    daemon = farm.start_printer("p1", "--time-scale", "5")  # slow enough to be mid-print
    farm.wait_printer("p1", "operational")
    alice = farm.client("submitter")
    bob = farm.client("operator")
    job = alice.submit(photo, annotations)
    spare = alice.submit(photo, annotations)  # sliced meanwhile, for after the recovery
    bob.wait_ready(job["id"], timeout_s=90)
    bob.approve(job["id"], printer="p1")
    bob.wait_status(job["id"], "printing", timeout_s=30)
    wait_until(lambda: (bob.printer("p1").get("progress") or {}).get("lines_sent", 0) > 5, 30, "the print to run")

    daemon.kill9()
    ended = bob.wait_status(job["id"], "interrupted", timeout_s=20)  # the API's staleness rule
    assert ended["error"] == "printer daemon stopped reporting"
    assert bob.printer("p1")["state"] == "offline"

    farm.start_daemon("p1")  # the host comes back up on the same printer
    p = farm.wait_printer("p1", "operational", timeout_s=30)
    assert p["error"] is None and p["job_id"] is None

    # the recovered printer takes the next job, and the interrupted one can be retried by its owner
    bob.wait_ready(spare["id"], timeout_s=90)
    bob.approve(spare["id"], printer="p1")
    again = bob.wait_status(spare["id"], "printing", timeout_s=30)
    assert again["printer"] == "p1"
    wait_until(lambda: (bob.printer("p1").get("progress") or {}).get("lines_sent", 0) > 5, 30, "the next print to run")
    r = alice.http.post(f"/api/jobs/{job['id']}/retry")
    assert r.status_code == 200 and r.json()["status"] == "submitted", r.text
