"""The whole story on a real farm: Postgres, Redis, a separate Celery worker, printer daemons on
simulated Marlin printers. A submitter sends a photo, workers reconstruct and slice it (a job the
photo does not confirm well enough waits in review until a person confirms it), an operator
approves it, a printer prints it, and everything it made can be downloaded.
"""

from __future__ import annotations

import json
from datetime import datetime

import pytest

from services.worker.vision.confidence import LOW, REVIEW_TOL_PX
from shared.schemas.job import ARTIFACTS
from tests.e2e.conftest import artifact, check_artifact
from tests.harness import wait_until

pytestmark = [pytest.mark.slow, pytest.mark.postgres, pytest.mark.redis]


def _t(s: str) -> datetime:
    return datetime.fromisoformat(s.replace("Z", "+00:00"))


def test_a_photo_becomes_a_printed_key(farm, synthetic_key):
    photo, annotations = synthetic_key
    farm.start_api()
    farm.start_worker()
    farm.start_printer("d300-1", "--instant", "--baud", "0")
    farm.wait_printer("d300-1", "operational")
    alice = farm.client("submitter")
    bob = farm.client("operator")

    # Alice submits the photo she took, with her annotations.
    job = alice.submit(photo, annotations)
    assert job["status"] == "submitted" and job["owner"].startswith("submitter")

    # The worker reconstructs it, snapping her clicks to the photo; where the photo does not
    # confirm them the job waits in review until Bob confirms the suggestion; then it is sliced
    # and waits for an operator's approval.
    held = alice.wait_status(job["id"], {"review", "ready"}, timeout_s=90)
    if held["status"] == "review":
        assert held["review"]["needs_review"] and held["suggested_annotations"]["blank"] == "KW1"
        assert bob.confirm(job["id"])["status"] == "slicing"
    job = alice.wait_status(job["id"], "ready", timeout_s=90)
    assert {"submitted", "reconstructing", "slicing", "ready"} <= set(job["stages"])
    assert job["review"] is not None and job["review"]["code"]
    m = job["metrics"]
    assert m["px_per_mm"] > 0 and m["volume_mm3"] > 0 and m["print_time_s"] > 0 and m["layers"] > 0
    assert set(ARTIFACTS) <= set(job["artifacts"])

    # Bob approves it for the D300; its daemon claims it and prints it.
    bob.approve(job["id"], printer="d300-1")
    printing = bob.wait_status(job["id"], {"printing", "completed"}, timeout_s=30)
    assert printing["printer"] == "d300-1"
    done = bob.wait_status(job["id"], "completed", timeout_s=120)
    assert done["error"] is None
    assert done["progress"]["percent"] == pytest.approx(100.0, abs=0.5)
    assert done["metrics"]["actual_print_s"] > 0

    # Everything it made can be downloaded, by its owner, and is what its name says.
    for name in ARTIFACTS:
        check_artifact(name, artifact(alice, job["id"], name))
    assert artifact(alice, job["id"], "photo") == photo

    # The audit tells the story in order, with who did what.
    audit = alice.audit(job["id"])
    actions = [a["action"] for a in audit]
    assert actions[0] == "submit"
    for step in ("approve", "claim"):
        assert step in actions, actions
    assert actions.index("approve") < actions.index("claim")
    if held["status"] == "review":
        assert actions.index("status:reconstructing->review") < actions.index("confirm") < actions.index("approve")
    by = {a["action"]: a["actor"] for a in audit}
    assert by["approve"].startswith("operator") and by["claim"] == "d300-1"
    assert audit[-1]["action"].endswith("->completed")
    assert [a["at"] for a in audit] == sorted(a["at"] for a in audit)

    # The printer printed exactly the job's G-code and is free again.
    _, _, sim_log = farm.sims["d300-1"]
    executed = [ln.split(";")[0].strip() for ln in sim_log.read_text().splitlines() if ln.strip()]
    gcode = artifact(bob, job["id"], "key.gcode").decode()
    moves = [ln.split(";")[0].strip() for ln in gcode.splitlines() if ln.startswith("G1 ")]
    it = iter(executed)
    assert all(any(e == mv for e in it) for mv in moves), "the printer executed every move of key.gcode, in order"
    wait_until(lambda: (p := bob.printer("d300-1"))["state"] == "operational" and p["job_id"] is None, 10,
               "d300-1 idle again")


def test_two_workers_and_three_printers_finish_ten_jobs_one_at_a_time_per_printer(farm, synthetic_key):
    photo, annotations = synthetic_key
    farm.start_api()
    farm.start_worker("worker-a")
    farm.start_worker("worker-b")
    names = ["p1", "p2", "p3"]
    for n in names:
        farm.start_printer(n, "--instant", "--baud", "0")
    for n in names:
        farm.wait_printer(n, "operational")
    alice = farm.client("submitter")
    bob = farm.client("operator")

    ids = [alice.submit(photo, annotations)["id"] for _ in range(10)]
    for job_id in ids:  # confirm each if it waits in review, approve it as soon as it is sliced
        bob.wait_ready(job_id, timeout_s=150)
        bob.approve(job_id)
    jobs = [bob.wait_status(j, "completed", timeout_s=120) for j in ids]

    # From the audit: when each job was on which printer.
    spans: dict[str, list[tuple[datetime, datetime, str]]] = {n: [] for n in names}
    for job in jobs:
        audit = bob.audit(job["id"])
        start = [a for a in audit if a["action"] == "claim"]
        end = [a for a in audit if a["action"].endswith("->completed")]
        assert len(start) == 1 and len(end) == 1, [a["action"] for a in audit]
        spans[start[0]["actor"]].append((_t(start[0]["at"]), _t(end[0]["at"]), job["id"]))
    for printer, s in spans.items():
        s.sort()
        for (_, end_a, a), (start_b, _, b) in zip(s, s[1:], strict=False):
            assert start_b >= end_a, f"{printer} started {b} before {a} had ended"
    assert sum(len(s) for s in spans.values()) == 10
    assert sum(1 for s in spans.values() if s) >= 2, "the queue was shared between printers"
    # both workers took part (each logs the tasks it ran)
    for w in ("worker-a", "worker-b"):
        log = next(c for c in farm.children.items if c.name == w).log_path.read_text()
        assert "keyprint.reconstruct" in log and "succeeded" in log, f"{w} ran no task"


def test_a_photo_with_only_the_blank_waits_for_a_person_then_prints(farm, synthetic_key):
    """Carol photographs a KW1 key and names the blank, nothing else: Keyprint finds the corners
    and the cut itself. Not sure enough of its own marks, it holds the job and shows her what it
    found and how sure it is; she confirms, an operator approves, the printer prints it."""
    photo, _annotations = synthetic_key
    farm.start_api()
    farm.start_worker()
    farm.start_printer("p1", "--instant", "--baud", "0")
    farm.wait_printer("p1", "operational")
    carol = farm.client("submitter")
    bob = farm.client("operator")

    job = carol.submit(photo, json.dumps({"blank": "KW1"}))
    assert job["status"] == "submitted"

    job = carol.wait_status(job["id"], {"review", "slicing", "ready"}, timeout_s=120)
    review = job["review"]
    assert review["auto"] == ["corners", "curves"]
    assert set(review["corners"]) == {"O", "P", "R", "Q"} and set(review["curves"]) == {"upper"}
    assert review["code"] and len(review["code"]) == 5  # KW1: five cuts
    if job["status"] == "review":  # today's automatic corners are rarely sure enough
        assert review["needs_review"]
        predicted_px = review["predicted_max_deviation_mm"] * job["metrics"]["px_per_mm"]
        assert review["confidence"] < LOW or predicted_px > REVIEW_TOL_PX  # why
        suggestion = job["suggested_annotations"]
        assert suggestion["blank"] == "KW1" and set(suggestion["corners"]) == {"O", "P", "R", "Q"}
        assert len(suggestion["curves"]["upper"]) >= 10  # two bends a cut at least
        assert json.loads(artifact(carol, job["id"], "suggested.json")) == suggestion
        assert bob.approve_refused(job["id"]) == 409  # nothing to approve until she has decided
        assert carol.confirm(job["id"])["status"] == "slicing"
    job = carol.wait_status(job["id"], "ready", timeout_s=90)
    assert job["confirmed"] is (job["stages"].get("review") is not None)

    bob.approve(job["id"], printer="p1")
    done = bob.wait_status(job["id"], "completed", timeout_s=120)
    assert done["error"] is None
    check_artifact("key.stl", artifact(carol, job["id"], "key.stl"))
    report = json.loads(artifact(carol, job["id"], "report.json"))
    assert set(report["vision"]["auto_corners"]["corners"]) == {"O", "P", "R", "Q"}  # the proposal
    assert report["vision"]["bitting"]["upper"]["code_string"] == review["code"]
    actions = [a["action"] for a in carol.audit(job["id"])]
    assert actions[0] == "submit" and actions[-1].endswith("->completed")
    if "confirm" in actions:
        assert actions.index("status:reconstructing->review") < actions.index("confirm") < actions.index("approve")
