"""The claim is atomic: concurrent claimers never take one job twice, and a printer prints one job at a time."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

from shared.db.models import Job
from shared.errors import Conflict
from shared.jobs import claim_next, create_job, get_job, new_job_id, transition
from shared.printer_registry import register_printer
from shared.schemas.annotations import Annotations
from shared.schemas.job import JobStatus, PrinterRegistration

PRINTERS = [f"p{i}" for i in range(6)]
JOBS = 12


def queue_jobs(db, n: int) -> list[str]:  # noqa: ANN001
    ids = []
    with db.session() as s:
        for _ in range(n):
            job = create_job(s, job_id=new_job_id(), owner="alice",
                             annotations=Annotations(blank="TRK-A"), photo="photo.jpg")
            for status in ("reconstructing", "slicing", "ready", "queued"):
                job = transition(s, job, JobStatus(status), actor="worker")
            ids.append(job.id)
    return ids


def test_concurrent_claimers_never_share_a_job(api):
    db = api.db
    with db.session() as s:
        for name in PRINTERS:
            register_printer(s, PrinterRegistration(name=name, port="/dev/null"), actor="t")
    ids = queue_jobs(db, JOBS)
    claimed: list[tuple[str, str]] = []
    lock = threading.Lock()
    barrier = threading.Barrier(len(PRINTERS))

    def claimer(printer: str) -> None:
        barrier.wait()
        while True:
            try:
                with db.session() as s:
                    job = claim_next(s, printer)
                    if job is None:
                        return
                    job_id = job.id
            except Conflict:
                return  # the test never finishes prints, so a printer stops after its first
            with lock:
                claimed.append((printer, job_id))
            with db.session() as s:  # finish it, so this printer may claim again
                transition(s, get_job(s, job_id), JobStatus.completed, actor=printer)

    with ThreadPoolExecutor(len(PRINTERS)) as pool:
        list(pool.map(claimer, PRINTERS))

    jobs_claimed = [j for _, j in claimed]
    assert sorted(jobs_claimed) == sorted(ids), "every job claimed exactly once"
    with db.session() as s:
        rows = {j.id: j for j in s.query(Job)}
    for printer, job_id in claimed:
        assert rows[job_id].printer == printer and rows[job_id].status == "completed"


def test_two_claims_for_one_printer_at_once_take_one_job(api):
    db = api.db
    with db.session() as s:
        register_printer(s, PrinterRegistration(name="solo", port="/dev/null"), actor="t")
    queue_jobs(db, 4)
    results: list[str] = []
    barrier = threading.Barrier(4)

    def claim() -> None:
        barrier.wait()
        try:
            with db.session() as s:
                job = claim_next(s, "solo")
                results.append(job.id if job else "none")
        except Conflict:
            results.append("busy")

    threads = [threading.Thread(target=claim) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sum(r not in ("busy", "none") for r in results) == 1, results
    with db.session() as s:
        printing = s.query(Job).filter(Job.status == "printing").all()
    assert [j.printer for j in printing] == ["solo"]
