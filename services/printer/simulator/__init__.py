"""A simulated Marlin 2.x printer: ``core`` (bytes in, replies out, on a clock), ``shell`` (pty)."""

from .core import MarlinCore, SimConfig
from .faults import Faults, parse_faults
from .shell import SimulatedPrinter

__all__ = ["Faults", "MarlinCore", "SimConfig", "SimulatedPrinter", "parse_faults"]
