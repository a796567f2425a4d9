"""What the protocol tells its shell, one dataclass per kind of news."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .replies import TemperatureReading


@dataclass(frozen=True)
class Connected:
    firmware: str | None
    capabilities: dict[str, bool]


@dataclass(frozen=True)
class TemperatureReport:
    reading: TemperatureReading


@dataclass(frozen=True)
class Acknowledged:
    """An ``ok`` was counted against a job or end-script line (``command.tag`` is the caller's)."""

    line_no: int
    command: Any


@dataclass(frozen=True)
class ResendRequested:
    line_no: int
    count: int  # how many times this line has been requested


@dataclass(frozen=True)
class JobFinished:
    """Every job (or end-script) line has been sent and acknowledged."""


@dataclass(frozen=True)
class FirmwareReset:
    """``start`` arrived while connected: the firmware rebooted and forgot everything."""

    during_job: bool


@dataclass(frozen=True)
class FirmwareHalted:
    """A fatal firmware error (``kill() called``, thermal runaway, MINTEMP…): it executes nothing more."""

    reason: str


@dataclass(frozen=True)
class ProtocolFailure:
    """The host gives up on the link: the resend limit was hit or history cannot serve a resend."""

    reason: str


@dataclass(frozen=True)
class NotResponding:
    pokes: int
    last_error: str | None


@dataclass(frozen=True)
class Message:
    """Anything else worth logging (``echo:`` lines, unknown ``Error:`` texts)."""

    text: str


Event = (Connected | TemperatureReport | Acknowledged | ResendRequested | JobFinished
         | FirmwareReset | FirmwareHalted | ProtocolFailure | NotResponding | Message)
