"""Jobs and printers as every service sees them: the API's responses, the SSE events, the daemon's reports.

This is the contract between the API, the workers, the printer daemons and the dashboard.
"""

from __future__ import annotations

from datetime import datetime
from enum import Enum
from typing import Literal

from pydantic import BaseModel, Field


class JobStatus(str, Enum):
    submitted = "submitted"
    reconstructing = "reconstructing"
    review = "review"  # reconstructed, but the photo did not confirm the annotations: waits for a person
    slicing = "slicing"
    ready = "ready"  # sliced; awaits an operator's approval
    queued = "queued"  # approved; waits for its printer's daemon to claim it
    printing = "printing"
    paused = "paused"
    completed = "completed"
    failed = "failed"
    cancelled = "cancelled"
    interrupted = "interrupted"  # cut off by a disconnect, reset or dead daemon: never resumed silently

    @property
    def terminal(self) -> bool:
        return self in TERMINAL


TERMINAL = frozenset({JobStatus.completed, JobStatus.failed, JobStatus.cancelled, JobStatus.interrupted})

ARTIFACTS = (
    "key.stl",
    "points.ply",
    "curves.json",
    "rectified.png",
    "overlay.png",
    "key.gcode",
    "report.json",
    "suggested.json",
)


class PrinterState(str, Enum):
    offline = "offline"
    connecting = "connecting"
    operational = "operational"
    printing = "printing"
    paused = "paused"
    cancelling = "cancelling"
    error = "error"


class PrinterCommand(str, Enum):
    pause = "pause"
    resume = "resume"
    cancel = "cancel"
    emergency_stop = "emergency-stop"


class Temperature(BaseModel):
    actual: float | None = None  # °C
    target: float | None = None  # °C


class Temperatures(BaseModel):
    tool: Temperature = Field(default_factory=Temperature)
    bed: Temperature = Field(default_factory=Temperature)


class PrintProgress(BaseModel):
    lines_sent: int = 0
    lines_total: int = 0
    bytes_sent: int = 0
    bytes_total: int = 0
    percent: float = 0.0  # 0..100, by bytes of the file
    layer: int | None = None
    layers: int | None = None
    elapsed_s: float = 0.0
    eta_s: float | None = None  # from the file's time estimate, scaled by progress
    resends: int = 0


class StageTimes(BaseModel):
    started_at: datetime | None = None
    finished_at: datetime | None = None


class JobMetrics(BaseModel):
    px_per_mm: float | None = None
    volume_mm3: float | None = None
    print_time_s: float | None = None  # the slicer's estimate
    filament_mm: float | None = None
    filament_g: float | None = None
    layers: int | None = None
    actual_print_s: float | None = None
    confidence: float | None = None  # the vision step's overall (lowest) confidence, see JobReview


class JobReview(BaseModel):
    """How sure the photo made the reconstruction (issue 7): the figures a reviewer decides on.

    Heuristic confidences in 0..1 (``services.worker.vision.confidence``), not probabilities.
    """

    confidence: float | None = None  # the lowest of everything below
    needs_review: bool = False
    predicted_max_deviation_mm: float | None = None  # what the photo's scale and corners allow
    corners: dict[str, float] = Field(default_factory=dict)  # O, P, R, Q
    curves: dict[str, float] = Field(default_factory=dict)  # upper, lower
    code: str | None = None  # the decoded bitting (coded blanks), e.g. "24987"
    auto: list[Literal["corners", "curves"]] = Field(default_factory=list)  # found without clicks


class JobPublic(BaseModel):
    id: str
    status: JobStatus
    blank: str
    owner: str  # the token's name
    printer: str | None = None  # the printer asked for on approval, then the one printing it
    created_at: datetime
    updated_at: datetime
    stages: dict[str, StageTimes] = Field(default_factory=dict)  # keyed by JobStatus value
    error: str | None = None
    metrics: JobMetrics = Field(default_factory=JobMetrics)
    progress: PrintProgress | None = None
    artifacts: list[str] = Field(default_factory=list)
    attempts: int = 0
    refine: bool = True  # snap the clicks to the photo's edges (off: the paper's method)
    confirmed: bool = False  # a person confirmed or corrected the annotations: never held again
    review: JobReview | None = None  # after reconstruction, when the photo was used
    suggested_annotations: dict | None = None  # the improved annotations (Annotations JSON)


class JobList(BaseModel):
    items: list[JobPublic]
    total: int
    limit: int
    offset: int


class PrinterPublic(BaseModel):
    name: str
    state: PrinterState
    temperatures: Temperatures = Field(default_factory=Temperatures)
    job_id: str | None = None
    progress: PrintProgress | None = None
    firmware: str | None = None
    port: str | None = None
    last_seen: datetime | None = None
    error: str | None = None


class PrinterStatusReport(BaseModel):
    """What a printer daemon posts at >= 1 Hz (``POST /api/printers/{name}/status``)."""

    state: PrinterState
    temperatures: Temperatures = Field(default_factory=Temperatures)
    job_id: str | None = None
    progress: PrintProgress | None = None
    firmware: str | None = None
    error: str | None = None


class PrinterStatusReply(BaseModel):
    """The API's answer: control commands the operator issued since the last report."""

    commands: list[PrinterCommand] = Field(default_factory=list)


class PrintResult(BaseModel):
    """How a print ended (``POST /api/jobs/{id}/print-result``, printer token)."""

    result: Literal["completed", "failed", "cancelled", "interrupted"]
    reason: str | None = None
    elapsed_s: float | None = None


class Event(BaseModel):
    """One Server-Sent Event of ``GET /api/events``: ``event: <kind>``, ``id: <id>``, ``data: <data JSON>``."""

    id: int
    kind: Literal["job", "printer"]
    data: dict


# --- added by the API: request bodies and the smaller responses ------------------------------


class ApproveRequest(BaseModel):
    """``POST /api/jobs/{id}/approve``: optionally pin the job to one printer."""

    printer: str | None = Field(default=None, min_length=1, max_length=64)


class ConfirmRequest(BaseModel):
    """``POST /api/jobs/{id}/confirm``: no ``annotations`` = confirm the suggestion as it is;
    ``annotations`` = a person's correction (validated like an upload), the pipeline runs again."""

    annotations: dict | None = None


class AuditRecord(BaseModel):
    """One row of ``GET /api/jobs/{id}/audit``."""

    at: datetime
    actor: str  # the token's name, or "worker" / "system"
    action: str  # e.g. "submit", "approve", "status:reconstructing->slicing"
    detail: str | None = None


class PrinterRegistration(BaseModel):
    """``POST /api/printers/register`` (printer token): the daemon announces its printer."""

    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    port: str = Field(min_length=1, max_length=256)
    baud: int = Field(default=115200, gt=0)
    firmware: str | None = Field(default=None, max_length=256)


class ClaimResponse(BaseModel):
    """``POST /api/printers/{name}/claim``: the job now printing on that printer and its G-code."""

    job: JobPublic
    gcode_url: str


class CommandAccepted(BaseModel):
    """``202`` answer to a printer control command: queued for the daemon's next report."""

    printer: str
    command: PrinterCommand
    queued: bool = True


class TokenPublic(BaseModel):
    """An API token as ``keyprint tokens list`` shows it (never the secret)."""

    id: int
    name: str
    role: str
    created_at: datetime
    last_used_at: datetime | None = None
    revoked_at: datetime | None = None


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    database: str
    broker: str
