"""The job state machine, pure: which status may follow which, and which actions fit which status.

    submitted -> reconstructing -> slicing -> ready -> queued -> printing <-> paused
                      |              ^                                    -> completed | failed | cancelled | interrupted
                      v              | confirm
                    review ----------+
                      | correct (new annotations)
                      v
                  submitted

``review``: reconstructed, but the photo did not confirm the annotations well enough (low
confidence, automatic corners or curves unsure): a person confirms the suggestion (on to
slicing) or corrects it (back to submitted, the whole pipeline again with their annotations).
Any non-terminal job may be cancelled; any a worker owns may fail; failed, cancelled and
interrupted jobs may be retried (back to submitted, the whole pipeline again). Nothing here touches a database: the repository in
``shared.jobs`` asks ``check_transition`` first and only then writes.
"""

from __future__ import annotations

from shared.errors import Conflict
from shared.schemas.job import TERMINAL, JobStatus

S = JobStatus

TRANSITIONS: dict[JobStatus, frozenset[JobStatus]] = {
    S.submitted: frozenset({S.reconstructing, S.failed, S.cancelled}),
    S.reconstructing: frozenset({S.review, S.slicing, S.failed, S.cancelled}),
    S.review: frozenset({S.slicing, S.submitted, S.cancelled}),
    S.slicing: frozenset({S.ready, S.failed, S.cancelled}),
    S.ready: frozenset({S.queued, S.cancelled}),
    S.queued: frozenset({S.printing, S.cancelled}),
    S.printing: frozenset({S.paused, S.completed, S.failed, S.cancelled, S.interrupted}),
    S.paused: frozenset({S.printing, S.completed, S.failed, S.cancelled, S.interrupted}),
    S.completed: frozenset(),
    S.failed: frozenset({S.submitted}),
    S.cancelled: frozenset({S.submitted}),
    S.interrupted: frozenset({S.submitted}),
}

# A user's action -> (the statuses it fits, the status it leads to).
ACTIONS: dict[str, tuple[frozenset[JobStatus], JobStatus]] = {
    "approve": (frozenset({S.ready}), S.queued),
    "cancel": (frozenset(s for s in S if s not in TERMINAL), S.cancelled),
    "retry": (frozenset({S.failed, S.cancelled, S.interrupted}), S.submitted),
    "confirm": (frozenset({S.review}), S.slicing),  # the suggestion as it is
    "correct": (frozenset({S.review}), S.submitted),  # a person's own annotations: run again
}

# Statuses in which the job is on a printer (one at a time per printer).
ON_PRINTER = frozenset({S.printing, S.paused})
# Statuses a worker owns (a stage is running or about to run).
IN_PIPELINE = frozenset({S.submitted, S.reconstructing, S.slicing})


def can_transition(current: JobStatus, target: JobStatus) -> bool:
    return target in TRANSITIONS[current]


def check_transition(current: JobStatus, target: JobStatus) -> None:
    """Raise ``Conflict`` when ``target`` may not follow ``current``."""
    if not can_transition(current, target):
        raise Conflict(f"job is {current.value}; it cannot become {target.value}")


def action_target(action: str, current: JobStatus) -> JobStatus:
    """The status ``action`` leads to from ``current``, or ``Conflict`` naming what it needs."""
    if action not in ACTIONS:
        raise ValueError(f"unknown job action {action!r}")
    fits, target = ACTIONS[action]
    if current not in fits:
        needs = " or ".join(sorted(s.value for s in fits))
        raise Conflict(f"cannot {action} a job that is {current.value} (needs {needs})")
    return target
