"""The Marlin host protocol, pure: framing, reply parsing and the host state machine (no I/O)."""

from .events import (
    Acknowledged,
    Connected,
    Event,
    FirmwareHalted,
    FirmwareReset,
    JobFinished,
    Message,
    NotResponding,
    ProtocolFailure,
    ResendRequested,
    TemperatureReport,
)
from .framing import checksum, clean, command_code, frame, is_long_running
from .host import Command, HostProtocol, Mode, Phase, ProtocolConfig
from .replies import Heater, Reply, ReplyKind, TemperatureReading, classify

__all__ = [
    "Acknowledged", "Command", "Connected", "Event", "FirmwareHalted", "FirmwareReset", "Heater",
    "HostProtocol", "JobFinished", "Message", "Mode", "NotResponding", "Phase", "ProtocolConfig",
    "ProtocolFailure", "Reply", "ReplyKind", "ResendRequested", "TemperatureReading",
    "TemperatureReport", "checksum", "classify", "clean", "command_code", "frame",
    "is_long_running",
]
