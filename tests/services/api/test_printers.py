"""The printer side: register, claim, 2 Hz status with commands, print results, staleness."""

from __future__ import annotations

import time

from shared.printer_registry import sweep_stale
from tests.services.api.conftest import ready_job


def register(api, name="p1"):  # noqa: ANN001
    r = api.client.post("/api/printers/register", headers=api.h("printer"),
                        json={"name": name, "port": f"/dev/pts/{name}", "baud": 250000, "firmware": "Marlin 2.1"})
    assert r.status_code == 200, r.text
    return r.json()


def report(api, name, state, job_id=None, percent=0.0):  # noqa: ANN001
    body = {"state": state, "job_id": job_id,
            "temperatures": {"tool": {"actual": 199.5, "target": 200}, "bed": {"actual": 59.8, "target": 60}},
            "progress": {"percent": percent, "lines_sent": 10, "lines_total": 100} if job_id else None}
    r = api.client.post(f"/api/printers/{name}/status", headers=api.h("printer"), json=body)
    assert r.status_code == 200, r.text
    return r.json()["commands"]


def approve(api, job_id, printer=None):  # noqa: ANN001
    r = api.client.post(f"/api/jobs/{job_id}/approve", headers=api.h("olga"),
                        json={"printer": printer} if printer else None)
    assert r.status_code == 200, r.text


def test_claim_print_and_complete(api, synthetic):
    register(api)
    report(api, "p1", "operational")
    assert api.client.post("/api/printers/p1/claim", headers=api.h("printer")).status_code == 204
    job_id = ready_job(api, synthetic)
    approve(api, job_id)
    r = api.client.post("/api/printers/p1/claim", headers=api.h("printer"))
    assert r.status_code == 200
    assert r.json()["job"]["id"] == job_id and r.json()["job"]["status"] == "printing"
    assert r.json()["gcode_url"] == f"/api/jobs/{job_id}/artifacts/key.gcode"
    busy = api.client.post("/api/printers/p1/claim", headers=api.h("printer"))
    assert busy.status_code == 409 and "already printing" in busy.json()["detail"]
    report(api, "p1", "printing", job_id, 42.0)
    p = api.client.get("/api/printers/p1", headers=api.h("alice")).json()
    assert p["state"] == "printing" and p["job_id"] == job_id
    assert p["temperatures"]["tool"] == {"actual": 199.5, "target": 200.0}
    job = api.client.get(f"/api/jobs/{job_id}", headers=api.h("alice")).json()
    assert job["progress"]["percent"] == 42.0 and job["printer"] == "p1"
    r = api.client.post(f"/api/jobs/{job_id}/print-result", headers=api.h("printer"),
                        json={"result": "completed", "elapsed_s": 61.5})
    assert r.json() == {"id": job_id, "status": "completed"}
    job = api.client.get(f"/api/jobs/{job_id}", headers=api.h("alice")).json()
    assert job["status"] == "completed" and job["metrics"]["actual_print_s"] == 61.5
    assert job["stages"]["printing"]["finished_at"] is not None


def test_a_job_pinned_to_a_printer_is_claimed_only_by_it(api, synthetic):
    register(api, "p1")
    register(api, "p2")
    job_id = ready_job(api, synthetic)
    approve(api, job_id, printer="p2")
    assert api.client.post("/api/printers/p1/claim", headers=api.h("printer")).status_code == 204
    r = api.client.post("/api/printers/p2/claim", headers=api.h("printer"))
    assert r.status_code == 200 and r.json()["job"]["id"] == job_id


def test_commands_are_delivered_once_and_follow_the_state(api, synthetic):
    register(api)
    report(api, "p1", "operational")
    r = api.client.post("/api/printers/p1/pause", headers=api.h("olga"))
    assert r.status_code == 409 and "operational" in r.json()["detail"]
    job_id = ready_job(api, synthetic)
    approve(api, job_id)
    api.client.post("/api/printers/p1/claim", headers=api.h("printer"))
    report(api, "p1", "printing", job_id, 5.0)
    r = api.client.post("/api/printers/p1/pause", headers=api.h("olga"))
    assert r.status_code == 202 and r.json() == {"printer": "p1", "command": "pause", "queued": True}
    assert report(api, "p1", "printing", job_id, 6.0) == ["pause"]
    assert report(api, "p1", "paused", job_id, 6.0) == []
    assert api.client.get(f"/api/jobs/{job_id}", headers=api.h("olga")).json()["status"] == "paused"
    assert api.client.post("/api/printers/p1/resume", headers=api.h("olga")).status_code == 202
    assert report(api, "p1", "paused", job_id, 6.0) == ["resume"]
    report(api, "p1", "printing", job_id, 7.0)
    resumed = api.client.get(f"/api/jobs/{job_id}", headers=api.h("olga")).json()
    assert resumed["status"] == "printing"
    assert resumed["stages"]["printing"]["started_at"] < resumed["stages"]["paused"]["started_at"]
    assert api.client.post("/api/printers/p1/emergency-stop", headers=api.h("olga")).status_code == 202
    assert report(api, "p1", "printing", job_id, 7.0) == ["emergency-stop"]
    job = api.client.get(f"/api/jobs/{job_id}", headers=api.h("olga")).json()
    assert job["status"] == "failed" and "emergency stop" in job["error"]
    r = api.client.post(f"/api/jobs/{job_id}/print-result", headers=api.h("printer"),
                        json={"result": "interrupted", "reason": "halted"})
    assert r.json()["status"] == "failed"  # already ended: the first word stands
    actions = [a["action"] for a in api.client.get(f"/api/jobs/{job_id}/audit", headers=api.h("olga")).json()]
    assert "claim" in actions and "status:printing->paused" in actions


def test_cancelling_a_printing_job_tells_its_printer(api, synthetic):
    register(api)
    job_id = ready_job(api, synthetic)
    approve(api, job_id)
    api.client.post("/api/printers/p1/claim", headers=api.h("printer"))
    r = api.client.post(f"/api/jobs/{job_id}/cancel", headers=api.h("alice"))
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    assert report(api, "p1", "printing", job_id, 9.0) == ["cancel"]


def test_reregistering_interrupts_the_print_it_had(api, synthetic):
    register(api)
    job_id = ready_job(api, synthetic)
    approve(api, job_id)
    api.client.post("/api/printers/p1/claim", headers=api.h("printer"))
    register(api)
    job = api.client.get(f"/api/jobs/{job_id}", headers=api.h("alice")).json()
    assert job["status"] == "interrupted"
    assert job["error"] == "printer daemon restarted during the print"


def test_a_silent_printer_goes_offline_and_its_job_is_interrupted(api, synthetic):
    register(api)
    job_id = ready_job(api, synthetic)
    approve(api, job_id)
    api.client.post("/api/printers/p1/claim", headers=api.h("printer"))
    report(api, "p1", "printing", job_id, 10.0)
    with api.db.session() as s:
        assert sweep_stale(s, stale_s=10.0) == []
    time.sleep(0.3)
    with api.db.session() as s:
        assert sweep_stale(s, stale_s=0.2) == ["p1"]
    p = api.client.get("/api/printers/p1", headers=api.h("olga")).json()
    assert p["state"] == "offline" and p["job_id"] is None
    job = api.client.get(f"/api/jobs/{job_id}", headers=api.h("olga")).json()
    assert job["status"] == "interrupted" and job["error"] == "printer daemon stopped reporting"
    # a daemon that was only cut off is told to stop the print we declared interrupted
    assert report(api, "p1", "printing", job_id, 11.0) == ["cancel"]
    assert register(api)["state"] == "connecting"  # the daemon comes back


def test_unknown_printer_is_404(api):
    assert api.client.get("/api/printers/nope", headers=api.h("olga")).status_code == 404
    assert api.client.post("/api/printers/nope/claim", headers=api.h("printer")).status_code == 404
    assert api.client.post("/api/printers/nope/pause", headers=api.h("olga")).status_code == 404
    r = api.client.post("/api/printers/nope/status", headers=api.h("printer"), json={"state": "operational"})
    assert r.status_code == 404
