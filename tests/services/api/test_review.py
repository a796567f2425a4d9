"""Issue 7 at the API: uploads without curves or corners, and a person's verdict on a job in review.

The worker tests run the real vision step; here a job is put in review as the worker would leave
it (its ``review`` block and suggested annotations on the row), so the API's rules are tested on
their own: who may confirm, from which status, what a correction must be, and what it changes.
"""

from __future__ import annotations

import json

import pytest

from shared.db.models import AuditEntry, EventRow, Job
from tests.harness import NARROW_TRACK
from tests.services.api.conftest import advance, submit, table_count


@pytest.fixture(scope="module")
def kw1():
    """A rendered KW1 key (an edge-cut blank with a bitting specification), small: no worker here."""
    from services.worker.synth.scene import synthesize
    from shared.schemas.blank import BlankSpec
    from tests.services.api.conftest import SEED

    blank = next(BlankSpec.model_validate(b) for b in json.loads(SEED.read_text()) if b["name"] == "KW1")
    return synthesize(blank, seed=3, size=(640, 480))


def _only(synthetic, *keep: str) -> dict:
    return {k: v for k, v in synthetic.annotations.items() if k in ("blank", *keep)}


@pytest.mark.parametrize("keep", [("corners",), ()], ids=["corners-only", "blank-only"])
def test_a_coded_edge_blank_may_leave_the_curves_or_everything_to_keyprint(api, kw1, keep):
    r = submit(api, kw1, annotations=_only(kw1, *keep))
    assert r.status_code == 201, r.text
    job = r.json()
    assert job["status"] == "submitted" and job["blank"] == "KW1"
    assert job["refine"] is True and job["confirmed"] is False
    assert job["review"] is None and job["suggested_annotations"] is None
    with api.db.session() as s:
        stored = s.get(Job, job["id"]).annotations
    assert "curves" not in stored and (("corners" in stored) == bool(keep))


def test_a_track_key_may_leave_its_curves_to_keyprint_too(api, synthetic):
    r = submit(api, synthetic, annotations=_only(synthetic, "corners"))  # TRK-A: a track key
    assert r.status_code == 201, r.text
    assert r.json()["blank"] == "TRK-A"


@pytest.mark.parametrize("keep", [("corners",), ()], ids=["corners-only", "blank-only"])
def test_a_blank_the_automatic_modes_cannot_serve_is_422_naming_it_and_leaves_nothing(api, synthetic, keep):
    r = api.client.post("/api/blanks", headers=api.h("olga"), data={"blank": json.dumps(NARROW_TRACK)})
    assert r.status_code == 201, r.text
    r = submit(api, synthetic, annotations={**_only(synthetic, *keep), "blank": "NARROW"})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert "NARROW" in detail and "too narrow to search" in detail
    assert table_count(api, Job) == 0
    jobs = api.settings.data_dir / "jobs"
    assert not jobs.exists() or not any(jobs.iterdir())


def test_curves_without_corners_are_422(sqlite_api, kw1):
    r = submit(sqlite_api, kw1, annotations=_only(kw1, "curves"))
    assert r.status_code == 422 and "without the corners" in r.json()["detail"]


def test_refinement_can_be_turned_off_at_upload(sqlite_api, synthetic):
    r = sqlite_api.client.post(
        "/api/jobs", headers=sqlite_api.h("alice"),
        files={"photo": ("k.jpg", synthetic.jpeg, "image/jpeg")},
        data={"annotations": json.dumps(synthetic.annotations), "refine": "false"},
    )
    assert r.status_code == 201, r.text
    assert r.json()["refine"] is False
    audit = sqlite_api.client.get(f"/api/jobs/{r.json()['id']}/audit", headers=sqlite_api.h("alice")).json()
    assert audit[0]["detail"] == "blank TRK-A, refinement off"
    bad = sqlite_api.client.post(
        "/api/jobs", headers=sqlite_api.h("alice"),
        files={"photo": ("k.jpg", synthetic.jpeg, "image/jpeg")},
        data={"annotations": json.dumps(synthetic.annotations), "refine": "maybe"},
    )
    assert bad.status_code == 422 and "refine" in bad.json()["detail"]


def test_an_operator_may_submit_a_job_confirmed_and_a_submitter_may_not(api, synthetic):
    def post(who: str, confirmed: str):  # noqa: ANN202
        return api.client.post(
            "/api/jobs", headers=api.h(who), files={"photo": ("k.jpg", synthetic.jpeg, "image/jpeg")},
            data={"annotations": json.dumps(synthetic.annotations), "confirmed": confirmed})

    refused = post("alice", "true")
    assert refused.status_code == 403
    assert "only operators and admins may submit a job as confirmed" in refused.json()["detail"]
    assert table_count(api, Job) == 0  # refused before anything was stored
    jobs = api.settings.data_dir / "jobs"
    assert not jobs.exists() or not any(jobs.iterdir())
    for who in ("olga", "ada"):
        r = post(who, "true")
        assert r.status_code == 201, r.text
        assert r.json()["confirmed"] is True and r.json()["status"] == "submitted"
        audit = api.client.get(f"/api/jobs/{r.json()['id']}/audit", headers=api.h(who)).json()
        assert audit[0]["detail"] == "blank TRK-A, confirmed at submission"
    plain = post("alice", "false")
    assert plain.status_code == 201 and plain.json()["confirmed"] is False


REVIEW = {"confidence": 0.42, "needs_review": True, "predicted_max_deviation_mm": 0.17,
          "corners": {"O": 0.5, "P": 0.98, "R": 0.97, "Q": 0.5}, "curves": {"upper": 0.42},
          "code": "54122", "auto": ["curves"]}


def review_job(api, synthetic, who: str = "alice") -> str:  # noqa: ANN001
    """A job in review with a suggestion, as the worker leaves it."""
    from shared.jobs import get_job, transition
    from shared.schemas.job import JobStatus

    job_id = submit(api, synthetic, who).json()["id"]
    advance(api, job_id, "reconstructing")
    with api.db.session() as s:
        transition(s, get_job(s, job_id), JobStatus.review, actor="worker",
                   changes={"review": REVIEW, "suggested": synthetic.annotations,
                            "artifacts": ["report.json", "suggested.json"]})
    return job_id


def test_a_job_in_review_shows_why_and_its_suggestion(api, synthetic):
    job_id = review_job(api, synthetic)
    job = api.client.get(f"/api/jobs/{job_id}", headers=api.h("alice")).json()
    assert job["status"] == "review" and job["review"] == REVIEW
    assert job["suggested_annotations"]["corners"] == {k: list(v) for k, v in synthetic.annotations["corners"].items()}
    listed = api.client.get("/api/jobs?status=review", headers=api.h("olga")).json()
    assert [j["id"] for j in listed["items"]] == [job_id]
    assert listed["items"][0]["review"] == REVIEW
    assert listed["items"][0]["suggested_annotations"] is None  # lists and events stay small


@pytest.mark.parametrize("body", [None, {}], ids=["no-body", "empty-object"])
def test_confirm_moves_review_on_to_slicing_with_audit_and_event(api, synthetic, body):
    job_id = review_job(api, synthetic)
    events = table_count(api, EventRow)
    kwargs = {} if body is None else {"json": body}
    r = api.client.post(f"/api/jobs/{job_id}/confirm", headers=api.h("alice"), **kwargs)
    assert r.status_code == 200, r.text
    job = r.json()
    assert job["status"] == "slicing" and job["confirmed"] is True
    assert job["review"] == REVIEW  # the figures stay for the record
    assert job["stages"]["review"]["finished_at"] is not None
    actions = [(a["actor"], a["action"], a["detail"]) for a in
               api.client.get(f"/api/jobs/{job_id}/audit", headers=api.h("olga")).json()]
    assert actions[-1] == ("alice", "confirm", "suggestion confirmed (confidence 0.42)")
    assert table_count(api, EventRow) > events
    with api.db.session() as s:
        assert s.get(Job, job_id).enqueued_at is not None  # the slicing stage was sent


def test_correct_runs_the_pipeline_again_with_the_persons_annotations(api, synthetic):
    job_id = review_job(api, synthetic)
    corrected = json.loads(json.dumps(synthetic.annotations))
    corrected["corners"]["O"] = [corrected["corners"]["O"][0] + 1.5, corrected["corners"]["O"][1]]
    r = api.client.post(f"/api/jobs/{job_id}/confirm", headers=api.h("olga"), json={"annotations": corrected})
    assert r.status_code == 200, r.text
    job = r.json()
    assert job["status"] == "submitted" and job["confirmed"] is True
    assert job["review"] is None and job["suggested_annotations"] is None and job["artifacts"] == []
    with api.db.session() as s:
        assert s.get(Job, job_id).annotations["corners"]["O"] == corrected["corners"]["O"]
    actions = [(a["actor"], a["action"]) for a in
               api.client.get(f"/api/jobs/{job_id}/audit", headers=api.h("olga")).json()]
    assert actions[-1] == ("olga", "correct")


@pytest.mark.parametrize(
    ("mangle", "words"),
    [
        (lambda a: a["corners"].update(P=[5000.0, 10.0]), "outside the photo"),
        (lambda a: a["curves"].pop("upper"), "curves.upper is required"),
        (lambda a: a.update(blank="NOPE-9"), "NOPE-9"),
        (lambda a: a.update(colour="red"), "colour"),
    ],
    ids=["outside", "missing-curve", "unknown-blank", "extra-field"],
)
def test_a_bad_correction_is_refused_naming_the_problem_and_changes_nothing(api, synthetic, mangle, words):
    job_id = review_job(api, synthetic)
    before = api.client.get(f"/api/jobs/{job_id}", headers=api.h("olga")).json()
    audits, events = table_count(api, AuditEntry), table_count(api, EventRow)
    bad = json.loads(json.dumps(synthetic.annotations))
    mangle(bad)
    r = api.client.post(f"/api/jobs/{job_id}/confirm", headers=api.h("alice"), json={"annotations": bad})
    assert r.status_code in (404, 422), r.text
    assert words in r.json()["detail"]
    assert api.client.get(f"/api/jobs/{job_id}", headers=api.h("olga")).json() == before
    assert table_count(api, AuditEntry) == audits and table_count(api, EventRow) == events


@pytest.mark.parametrize("body", [None, "correction"])
def test_confirm_from_any_other_status_is_409_and_changes_nothing(api, synthetic, body):
    job_id = submit(api, synthetic).json()["id"]
    advance(api, job_id, "reconstructing", "slicing", "ready")
    before = api.client.get(f"/api/jobs/{job_id}", headers=api.h("olga")).json()
    kwargs = {} if body is None else {"json": {"annotations": synthetic.annotations}}
    r = api.client.post(f"/api/jobs/{job_id}/confirm", headers=api.h("olga"), **kwargs)
    assert r.status_code == 409 and "needs review" in r.json()["detail"]
    assert api.client.get(f"/api/jobs/{job_id}", headers=api.h("olga")).json() == before


def test_only_the_owner_and_operators_may_confirm(api, synthetic):
    job_id = review_job(api, synthetic, who="alice")
    assert api.client.post(f"/api/jobs/{job_id}/confirm", headers=api.h("bob")).status_code == 404
    r = api.client.post(f"/api/jobs/{job_id}/confirm", headers=api.h("printer"))
    assert r.status_code == 403
    assert api.client.get(f"/api/jobs/{job_id}", headers=api.h("olga")).json()["status"] == "review"
    assert api.client.post(f"/api/jobs/{job_id}/confirm", headers=api.h("ada")).json()["status"] == "slicing"


def test_cancel_works_in_review_and_retry_forgets_the_review(api, synthetic):
    job_id = review_job(api, synthetic)
    r = api.client.post(f"/api/jobs/{job_id}/cancel", headers=api.h("alice"))
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    r = api.client.post(f"/api/jobs/{job_id}/retry", headers=api.h("alice"))
    assert r.status_code == 200 and r.json()["status"] == "submitted"
    assert r.json()["review"] is None and r.json()["suggested_annotations"] is None
