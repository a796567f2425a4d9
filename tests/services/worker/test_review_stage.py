"""The reconstruction stage with the vision step (issue 7): suggestions, confidence, review.

Real photos (``keyprint synth``, 1600 x 1200), the real vision core and pipeline, on SQLite and
Postgres. A job whose photo does not confirm its annotations waits in ``review`` with the
suggested annotations; a person's confirmation moves it on to ready, a correction runs it again
and it is never held twice.
"""

from __future__ import annotations

import json

import pytest

from services.worker.jobs import Outcome, get_database, reconstruct_job, review_summary, slice_job
from shared.db.models import Job
from shared.jobs import confirm_job, create_job, get_job, job_public, new_job_id
from shared.schemas.annotations import parse_annotations
from shared.schemas.job import JobStatus


@pytest.fixture(scope="module")
def kw1():
    from services.worker.synth.scene import synthesize
    from shared.schemas.blank import BlankSpec
    from tests.services.api.conftest import SEED

    blank = next(BlankSpec.model_validate(b) for b in json.loads(SEED.read_text()) if b["name"] == "KW1")
    return synthesize(blank, seed=3, size=(1600, 1200))


def new_job(settings, syn, annotations: dict, refine: bool = True, confirmed: bool = False) -> str:  # noqa: ANN001
    job_id = new_job_id()
    d = settings.data_dir / "jobs" / job_id
    d.mkdir(parents=True)
    (d / "photo.jpg").write_bytes(syn.jpeg)
    with get_database(settings).session() as s:
        create_job(s, job_id=job_id, owner="alice", annotations=parse_annotations(annotations),
                   photo="photo.jpg", refine=refine, confirmed=confirmed)
    return job_id


def public(settings, job_id):  # noqa: ANN001
    with get_database(settings).session() as s:
        return job_public(get_job(s, job_id), suggestion=True)


@pytest.mark.slow
def test_automatic_curves_with_low_confidence_wait_for_review_then_a_confirm_leads_to_ready(any_settings, kw1):
    db = get_database(any_settings)
    job_id = new_job(any_settings, kw1, {"blank": "KW1", "corners": kw1.annotations["corners"]})
    assert reconstruct_job(db, any_settings, job_id) == Outcome.done
    j = public(any_settings, job_id)
    assert j.status == JobStatus.review and not j.confirmed
    r = j.review
    assert r.needs_review and r.auto == ["curves"]
    assert set(r.corners) == {"O", "P", "R", "Q"} and set(r.curves) == {"upper"}
    assert all(0 <= v <= 1 for v in [*r.corners.values(), *r.curves.values()])
    assert r.confidence <= min([*r.corners.values(), *r.curves.values()])  # the lowest of all (and the code)
    assert r.predicted_max_deviation_mm > 0 and r.code is not None and len(r.code) == 5
    # the suggestion: the corners and the curve found in the photo, as ordinary annotations
    s = parse_annotations(j.suggested_annotations)
    assert s.blank == "KW1" and len(s.curves.upper) >= 2 * len(r.code)  # two bends a cut at least
    for name, (x, y) in s.corners.model_dump().items():
        tx, ty = kw1.annotations["corners"][name]
        assert abs(x - tx) < 6 and abs(y - ty) < 6, name
    directory = any_settings.data_dir / "jobs" / job_id
    assert json.loads((directory / "suggested.json").read_text()) == j.suggested_annotations
    report = json.loads((directory / "report.json").read_text())
    assert report["vision"]["needs_review"] is True and report["vision"]["auto_curves"] is True
    assert "suggested.json" in j.artifacts and "key.stl" in j.artifacts
    assert j.metrics.confidence == r.confidence

    assert slice_job(db, any_settings, job_id) == Outcome.skipped  # nothing runs in review
    with db.session() as session:
        confirm_job(session, job_id, actor="olga")
    assert slice_job(db, any_settings, job_id) == Outcome.done
    j = public(any_settings, job_id)
    assert j.status == JobStatus.ready and j.confirmed and "key.gcode" in j.artifacts


@pytest.mark.slow
def test_a_corrected_job_runs_again_and_is_never_held_twice(sqlite_settings, kw1):
    db = get_database(sqlite_settings)
    job_id = new_job(sqlite_settings, kw1, {"blank": "KW1", "corners": kw1.annotations["corners"]})
    assert reconstruct_job(db, sqlite_settings, job_id) == Outcome.done
    assert public(sqlite_settings, job_id).status == JobStatus.review
    with db.session() as s:  # the person clicks the curve themselves
        confirm_job(s, job_id, actor="alice", annotations=parse_annotations(kw1.annotations))
    assert reconstruct_job(db, sqlite_settings, job_id) == Outcome.done
    j = public(sqlite_settings, job_id)
    assert j.review.needs_review and j.review.auto == []  # still unsure, but a person has decided
    assert j.status == JobStatus.slicing and j.confirmed and j.attempts == 2


@pytest.mark.slow
def test_a_job_confirmed_at_submission_goes_on_to_slicing_however_unsure(sqlite_settings, kw1):
    db = get_database(sqlite_settings)
    job_id = new_job(sqlite_settings, kw1, {"blank": "KW1", "corners": kw1.annotations["corners"]},
                     confirmed=True)
    assert reconstruct_job(db, sqlite_settings, job_id) == Outcome.done
    j = public(sqlite_settings, job_id)
    assert j.review.needs_review and j.review.auto == ["curves"]  # unsure, and still reported
    assert j.status == JobStatus.slicing and j.confirmed and j.suggested_annotations is not None
    assert slice_job(db, sqlite_settings, job_id) == Outcome.done
    assert public(sqlite_settings, job_id).status == JobStatus.ready


@pytest.mark.slow
def test_refinement_off_reconstructs_the_clicks_as_given(sqlite_settings, kw1):
    db = get_database(sqlite_settings)
    job_id = new_job(sqlite_settings, kw1, kw1.annotations, refine=False)
    assert reconstruct_job(db, sqlite_settings, job_id) == Outcome.done
    j = public(sqlite_settings, job_id)
    assert j.review.corners == {} and j.review.curves == {} and j.review.auto == []
    assert j.review.code is not None  # the code is still read from the clicked curve
    assert j.suggested_annotations["corners"] == {k: [round(c, 3) for c in v]
                                                  for k, v in kw1.annotations["corners"].items()}
    report = json.loads((sqlite_settings.data_dir / "jobs" / job_id / "report.json").read_text())
    assert report["vision"]["refine"] is False


def test_a_blank_the_automatic_modes_cannot_serve_fails_the_job_with_the_message(sqlite_settings, kw1):
    """The upload refuses it; a job that reaches the worker anyway (an old row, a changed blank)
    fails with the vision core's message instead of reconstructing without curves."""
    from shared.blanks import add_blank
    from shared.schemas.blank import BlankSpec
    from tests.harness import NARROW_TRACK

    db = get_database(sqlite_settings)
    with db.session() as s:
        add_blank(s, sqlite_settings, BlankSpec.model_validate(NARROW_TRACK))
        s.commit()
    job_id = new_job(sqlite_settings, kw1, {"blank": "NARROW", "corners": kw1.annotations["corners"]})
    assert reconstruct_job(db, sqlite_settings, job_id) == Outcome.failed
    with db.session() as s:
        job = s.get(Job, job_id)
        assert job.status == "failed"
        assert job.error.startswith("reconstructing: annotations without curves: blank NARROW")
        assert "too narrow to search" in job.error


def test_the_review_block_takes_the_lowest_of_refinement_and_proposal():
    vision = {
        "confidence": 0.2, "needs_review": True, "predicted_max_deviation_mm": 0.3,
        "corners": {n: {"confidence": 0.9} for n in "OPRQ"},
        "auto_corners": {"confidence": {"O": 0.2, "P": 0.95, "R": 0.5, "Q": 0.9}},
        "curves": {"upper": {"confidence": 0.8}},
        "auto": {"upper": {"confidence": 0.4}},
        "bitting": {"upper": {"code_string": "24987"}},
    }
    r = review_summary(vision, ["corners", "curves"])
    assert r == {"confidence": 0.2, "needs_review": True, "predicted_max_deviation_mm": 0.3,
                 "corners": {"O": 0.2, "P": 0.9, "R": 0.5, "Q": 0.9}, "curves": {"upper": 0.4},
                 "code": "24987", "auto": ["corners", "curves"]}
    plain = review_summary({"confidence": None, "needs_review": False, "bitting": None}, [])
    assert plain["corners"] == {} and plain["code"] is None and plain["needs_review"] is False


def test_a_suggested_curve_keeps_its_bends_within_a_quarter_pixel_and_drops_the_dense_samples():
    import numpy as np
    from shapely.geometry import LineString, Point

    from services.worker.jobs import SUGGESTION_TOLERANCE_PX, suggestion
    from shared.schemas.annotations import Annotations

    bends = np.array([[100.0, 500.0], [300.0, 500.0], [340.0, 440.0], [380.0, 500.0], [900.0, 480.0]])
    dense = np.concatenate([np.linspace(a, b, int(np.hypot(*(b - a)) * 2), endpoint=False)
                            for a, b in zip(bends[:-1], bends[1:], strict=True)] + [bends[-1:]])
    dense[:, 1] += 0.05 * np.sin(dense[:, 0])  # the refinement's sub-pixel wobble
    corners = {"O": [100.0, 520.0], "P": [900.0, 500.0], "R": [900.0, 470.0], "Q": [100.0, 490.0]}
    out = suggestion(Annotations(blank="KW1", corners=corners, curves={"upper": dense.tolist()}))
    pts = out["curves"]["upper"]
    assert 5 <= len(pts) <= 12 < len(dense)
    line = LineString(pts)
    assert max(line.distance(Point(p)) for p in dense) <= SUGGESTION_TOLERANCE_PX + 0.01
    ends = [[round(float(v), 2) for v in dense[i]] for i in (0, -1)]
    assert [pts[0], pts[-1]] == ends  # the ends stay where they were
    assert out["corners"] == corners
