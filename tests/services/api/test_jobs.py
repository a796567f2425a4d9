"""The job API as submitters and operators use it, on SQLite and Postgres."""

from __future__ import annotations

import pytest

from shared.db.models import AuditEntry, EventRow, Job
from tests.services.api.conftest import advance, ready_job, submit, table_count


def test_submit_stores_the_photo_under_a_generated_name_and_records_it(api, synthetic):
    r = submit(api, synthetic, filename="../../etc/passwd.jpg")
    assert r.status_code == 201, r.text
    job = r.json()
    assert job["status"] == "submitted"
    assert job["owner"] == "alice" and job["blank"] == "TRK-A"
    assert job["stages"]["submitted"]["started_at"] is not None
    files = sorted(p.name for p in (api.settings.data_dir / "jobs" / job["id"]).iterdir())
    assert files == ["photo.jpg"]
    assert (api.settings.data_dir / "jobs" / job["id"] / "photo.jpg").read_bytes() == synthetic.jpeg
    audit = api.client.get(f"/api/jobs/{job['id']}/audit", headers=api.h("alice")).json()
    assert [(a["actor"], a["action"]) for a in audit] == [("alice", "submit")]
    assert table_count(api, EventRow) >= 1
    photo = api.client.get(f"/api/jobs/{job['id']}/artifacts/photo", headers=api.h("alice"))
    assert photo.status_code == 200 and photo.content == synthetic.jpeg


def test_submitters_see_only_their_own_jobs(api, synthetic):
    mine = submit(api, synthetic, "alice").json()["id"]
    theirs = submit(api, synthetic, "bob").json()["id"]
    alice = api.client.get("/api/jobs", headers=api.h("alice")).json()
    assert [j["id"] for j in alice["items"]] == [mine] and alice["total"] == 1
    assert api.client.get(f"/api/jobs/{theirs}", headers=api.h("alice")).status_code == 404
    assert api.client.get(f"/api/jobs/{theirs}/audit", headers=api.h("alice")).status_code == 404
    assert api.client.post(f"/api/jobs/{theirs}/cancel", headers=api.h("alice")).status_code == 404
    everyone = api.client.get("/api/jobs", headers=api.h("olga")).json()
    assert {j["id"] for j in everyone["items"]} == {mine, theirs}


def test_list_filters_by_status_and_paginates(api, synthetic):
    ids = [submit(api, synthetic).json()["id"] for _ in range(3)]
    advance(api, ids[0], "reconstructing")
    r = api.client.get("/api/jobs?status=reconstructing", headers=api.h("olga")).json()
    assert [j["id"] for j in r["items"]] == [ids[0]]
    page = api.client.get("/api/jobs?limit=2&offset=0", headers=api.h("olga")).json()
    rest = api.client.get("/api/jobs?limit=2&offset=2", headers=api.h("olga")).json()
    assert page["total"] == 3 and len(page["items"]) == 2 and len(rest["items"]) == 1
    assert {j["id"] for j in page["items"] + rest["items"]} == set(ids)
    bad = api.client.get("/api/jobs?status=nonsense", headers=api.h("olga"))
    assert bad.status_code == 422 and "status" in bad.json()["detail"]


def test_approve_cancel_retry_follow_the_state_machine_with_audit(api, synthetic):
    job_id = ready_job(api, synthetic)
    r = api.client.post(f"/api/jobs/{job_id}/approve", headers=api.h("olga"))
    assert r.status_code == 200 and r.json()["status"] == "queued"
    r = api.client.post(f"/api/jobs/{job_id}/cancel", headers=api.h("alice"))
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    assert r.json()["stages"]["cancelled"]["finished_at"] is not None
    r = api.client.post(f"/api/jobs/{job_id}/retry", headers=api.h("alice"))
    assert r.status_code == 200 and r.json()["status"] == "submitted" and r.json()["error"] is None
    actions = [(a["actor"], a["action"]) for a in
               api.client.get(f"/api/jobs/{job_id}/audit", headers=api.h("olga")).json()]
    assert actions[-3:] == [("olga", "approve"), ("alice", "cancel"), ("alice", "retry")]


def test_approve_for_a_named_printer_needs_that_printer(api, synthetic):
    job_id = ready_job(api, synthetic)
    r = api.client.post(f"/api/jobs/{job_id}/approve", headers=api.h("olga"), json={"printer": "ghost"})
    assert r.status_code == 404 and "ghost" in r.json()["detail"]
    api.client.post("/api/printers/register", headers=api.h("printer"),
                    json={"name": "p1", "port": "/dev/null"})
    r = api.client.post(f"/api/jobs/{job_id}/approve", headers=api.h("olga"), json={"printer": "p1"})
    assert r.status_code == 200 and r.json()["printer"] == "p1"


@pytest.mark.parametrize("action", ["approve", "retry"])
def test_out_of_state_action_is_409_and_changes_nothing(api, synthetic, action):
    job_id = submit(api, synthetic).json()["id"]
    before = api.client.get(f"/api/jobs/{job_id}", headers=api.h("olga")).json()
    audits = table_count(api, AuditEntry)
    events = table_count(api, EventRow)
    r = api.client.post(f"/api/jobs/{job_id}/{action}", headers=api.h("olga"))
    assert r.status_code == 409
    assert "submitted" in r.json()["detail"]
    assert api.client.get(f"/api/jobs/{job_id}", headers=api.h("olga")).json() == before
    assert table_count(api, AuditEntry) == audits and table_count(api, EventRow) == events


def test_cancel_of_a_finished_job_is_409(api, synthetic):
    job_id = ready_job(api, synthetic)
    api.client.post(f"/api/jobs/{job_id}/cancel", headers=api.h("olga"))
    r = api.client.post(f"/api/jobs/{job_id}/cancel", headers=api.h("olga"))
    assert r.status_code == 409 and "cancelled" in r.json()["detail"]


def test_artifacts_are_404_until_produced_and_names_are_checked(api, synthetic):
    job_id = submit(api, synthetic).json()["id"]
    r = api.client.get(f"/api/jobs/{job_id}/artifacts/key.stl", headers=api.h("alice"))
    assert r.status_code == 404 and "key.stl" in r.json()["detail"]
    r = api.client.get(f"/api/jobs/{job_id}/artifacts/..%2F..%2Fkeyprint.db", headers=api.h("alice"))
    assert r.status_code == 404
    r = api.client.get(f"/api/jobs/{job_id}/artifacts/photo", headers=api.h("printer"))
    assert r.status_code == 403


def test_a_job_row_and_its_photo_exist_together(api, synthetic):
    for _ in range(2):
        submit(api, synthetic)
    with api.db.session() as s:
        ids = {j.id for j in s.query(Job)}
    assert {p.name for p in (api.settings.data_dir / "jobs").iterdir()} == ids
