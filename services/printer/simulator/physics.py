"""The simulated printer's physics: first-order heaters and trapezoidal move times.

Units: °C, seconds (of simulated printer time), mm, mm/s, mm/s².
"""

from __future__ import annotations

import math
from dataclasses import dataclass

AMBIENT_C = 22.0


@dataclass
class Heater:
    """First-order plant with a proportional controller plus feed-forward.

    dT/dt = (ambient + power * (max_c - ambient) - T) / tau_s, power in [0, 1]. With the hotend's
    defaults (max 300 °C, tau 55 s) 22 → 210 °C takes about a minute; the bed (max 130 °C,
    tau 150 s) 22 → 60 °C about 70 s: the rates of a typical 40 W cartridge and 24 V bed.
    """

    name: str
    max_c: float
    tau_s: float
    actual: float = AMBIENT_C
    target: float = 0.0
    power: float = 0.0
    kp: float = 0.08  # power per °C of error
    broken: bool = False  # thermal-runaway fault: the heater no longer heats

    def step(self, dt: float) -> None:
        if dt <= 0:
            return
        if self.target <= 0 or self.broken:
            self.power = 0.0
        else:
            hold = (self.target - AMBIENT_C) / (self.max_c - AMBIENT_C)
            self.power = min(1.0, max(0.0, hold + self.kp * (self.target - self.actual)))
        eq = AMBIENT_C + self.power * (self.max_c - AMBIENT_C)
        self.actual = eq + (self.actual - eq) * math.exp(-dt / self.tau_s)

    def settle(self) -> None:
        """--instant: reach the target (or ambient) at once."""
        self.actual = self.target if self.target > 0 and not self.broken else AMBIENT_C
        self.power = 0.0 if self.target <= 0 else (self.target - AMBIENT_C) / (self.max_c - AMBIENT_C)

    @property
    def pwm(self) -> int:
        return round(self.power * 127)


def move_time(distance_mm: float, feed_mm_s: float, accel_mm_s2: float) -> float:
    """Seconds for a rest-to-rest trapezoidal move (triangular when too short to cruise)."""
    if distance_mm <= 0:
        return 0.0
    v, a = max(feed_mm_s, 0.1), max(accel_mm_s2, 1.0)
    if distance_mm >= v * v / a:
        return distance_mm / v + v / a
    return 2.0 * math.sqrt(distance_mm / a)


@dataclass
class Kinematics:
    """Modal position/feedrate state, so G0/G1 words turn into distances."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    e: float = 0.0
    feed_mm_min: float = 1500.0
    relative: bool = False
    relative_e: bool = False
    accel: float = 1000.0

    def move(self, words: dict[str, float]) -> float:
        """Apply one G0/G1 and return its duration in seconds."""
        if "F" in words and words["F"] > 0:
            self.feed_mm_min = words["F"]
        old = (self.x, self.y, self.z, self.e)
        for axis in "XYZ":
            if axis in words:
                v = words[axis]
                cur = getattr(self, axis.lower())
                setattr(self, axis.lower(), cur + v if self.relative else v)
        if "E" in words:
            self.e = self.e + words["E"] if (self.relative or self.relative_e) else words["E"]
        dx, dy, dz = self.x - old[0], self.y - old[1], self.z - old[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if d == 0:
            d = abs(self.e - old[3])
        return move_time(d, self.feed_mm_min / 60.0, self.accel)

    def set_position(self, words: dict[str, float]) -> None:
        for axis in "XYZE":
            if axis in words:
                setattr(self, axis.lower(), words[axis])
