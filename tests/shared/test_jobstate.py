"""The pure job state machine, table-driven."""

from __future__ import annotations

import pytest

from shared.errors import Conflict
from shared.jobstate import ACTIONS, TRANSITIONS, action_target, can_transition, check_transition
from shared.schemas.job import TERMINAL, JobStatus

S = JobStatus

HAPPY_PATH = [S.submitted, S.reconstructing, S.slicing, S.ready, S.queued, S.printing, S.paused,
              S.printing, S.completed]


def test_every_status_has_a_row():
    assert set(TRANSITIONS) == set(JobStatus)


def test_the_happy_path_is_allowed():
    for a, b in zip(HAPPY_PATH, HAPPY_PATH[1:], strict=False):
        check_transition(a, b)


@pytest.mark.parametrize(
    ("current", "target"),
    [
        (S.submitted, S.slicing),  # no skipping stages
        (S.submitted, S.ready),
        (S.reconstructing, S.ready),
        (S.ready, S.printing),  # needs approval first
        (S.queued, S.completed),
        (S.completed, S.submitted),  # a completed key is not retried
        (S.completed, S.cancelled),
        (S.cancelled, S.queued),
        (S.interrupted, S.printing),  # never resumed silently
        (S.paused, S.queued),
        (S.submitted, S.review),  # review follows a reconstruction
        (S.review, S.ready),  # a confirmed job is still sliced
        (S.review, S.failed),  # nothing runs in review, so nothing can fail there
        (S.slicing, S.review),  # only the reconstruction's result is reviewed
        (S.ready, S.review),
    ],
)
def test_forbidden_moves_raise_conflict(current, target):
    assert not can_transition(current, target)
    with pytest.raises(Conflict, match=f"job is {current.value}; it cannot become {target.value}"):
        check_transition(current, target)


def test_completed_is_final_and_other_ends_may_be_retried():
    assert TRANSITIONS[S.completed] == frozenset()
    for end in TERMINAL - {S.completed}:
        assert TRANSITIONS[end] == {S.submitted}


@pytest.mark.parametrize("status", [s for s in S if s not in TERMINAL])
def test_every_live_job_can_be_cancelled(status):
    assert action_target("cancel", status) == S.cancelled
    assert can_transition(status, S.cancelled)


@pytest.mark.parametrize(
    ("action", "status", "target"),
    [("approve", S.ready, S.queued), ("retry", S.failed, S.submitted),
     ("retry", S.interrupted, S.submitted), ("retry", S.cancelled, S.submitted),
     ("confirm", S.review, S.slicing), ("correct", S.review, S.submitted)],
)
def test_actions_that_fit(action, status, target):
    assert action_target(action, status) == target


@pytest.mark.parametrize(
    ("action", "status", "needs"),
    [("approve", S.submitted, "needs ready"), ("approve", S.queued, "needs ready"),
     ("retry", S.printing, "needs cancelled or failed or interrupted"),
     ("cancel", S.completed, "cannot cancel a job that is completed"),
     ("confirm", S.ready, "cannot confirm a job that is ready \\(needs review\\)"),
     ("correct", S.slicing, "needs review"), ("retry", S.review, "needs cancelled")],
)
def test_actions_that_do_not_fit_say_what_they_need(action, status, needs):
    with pytest.raises(Conflict, match=needs):
        action_target(action, status)


def test_every_action_target_is_a_legal_transition_from_each_fitting_state():
    for fits, target in ACTIONS.values():
        for status in fits:
            assert can_transition(status, target), (status, target)


def test_review_waits_for_a_person_between_reconstruction_and_slicing():
    assert TRANSITIONS[S.reconstructing] == {S.review, S.slicing, S.failed, S.cancelled}
    assert TRANSITIONS[S.review] == {S.slicing, S.submitted, S.cancelled}
    check_transition(S.reconstructing, S.review)
    check_transition(S.review, S.slicing)  # confirmed as suggested
    check_transition(S.review, S.submitted)  # corrected: the whole pipeline again


def test_review_is_neither_a_workers_nor_terminal():
    from shared.jobstate import IN_PIPELINE

    assert S.review not in IN_PIPELINE and S.review not in TERMINAL
    assert action_target("cancel", S.review) == S.cancelled
