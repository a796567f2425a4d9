"""The simulated Marlin's core on a virtual clock: texts, buffers, timing, faults."""

from __future__ import annotations

import pytest

from services.printer.protocol import frame
from services.printer.simulator import MarlinCore, SimConfig, parse_faults
from shared.errors import UserError


class Rig:
    def __init__(self, **kw) -> None:
        self.t = 0.0
        self.log: list[str] = []
        self.core = MarlinCore(SimConfig(**kw), self.t, log=self.log.append)
        self.lines: list[tuple[float, str]] = []
        self.run(0.05)  # the boot banner, paced at the baud rate
        self.lines.clear()

    def send(self, data: bytes) -> None:
        self.core.receive(data, self.t)

    def run(self, seconds: float) -> list[str]:
        """Advance the clock event by event; returns the lines received in that time."""
        end = self.t + seconds
        start = len(self.lines)
        buf = b""
        while True:
            self.core.step(self.t)
            buf += self.core.take_output(self.t)
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                self.lines.append((self.t, line.decode("latin-1")))
            nxt = self.core.next_wakeup()
            if nxt is None or nxt > end:
                if self.t >= end:
                    break
                self.t = end
                continue
            self.t = max(nxt, self.t + 1e-6)
        return [s for _, s in self.lines[start:]]


def test_boot_banner_and_m115_capabilities():
    core = MarlinCore(SimConfig(baud=0), 0.0)
    core.step(0.0)
    out = core.take_output(0.0).decode().splitlines()
    assert out[0] == "start" and out[1].startswith("echo:Marlin 2.")
    rig = Rig(baud=0)
    rig.send(frame(0, "M110 N0") + frame(1, "M115"))
    lines = rig.run(0.1)
    assert lines[0] == "ok"
    assert lines[1].startswith("FIRMWARE_NAME:Marlin 2.1.2.1") and "PROTOCOL_VERSION:1.0" in lines[1]
    assert "Cap:AUTOREPORT_TEMP:1" in lines and "Cap:EMERGENCY_PARSER:1" in lines
    assert lines[-1] == "ok"


@pytest.mark.parametrize(("data", "error"), [
    (b"N5 G1 X1*99\n", "Error:Line Number is not Last Line Number+1, Last Line: 0"),
    (b"N1 G1 X1*99\n", "Error:checksum mismatch, Last Line: 0"),
    (b"N1 G1 X1\n", "Error:No Checksum with line number, Last Line: 0"),
    (b"G1 X1*99\n", "Error:No Line Number with checksum, Last Line: 0"),
])
def test_marlin_error_texts_then_resend_and_ok(data, error):
    rig = Rig(baud=0)
    rig.send(data)
    assert rig.run(0.1) == [error, "Resend: 1", "ok"]
    assert rig.log == []


def test_repetier_dialect_texts():
    rig = Rig(baud=0, dialect="repetier")
    rig.send(b"N2 G1 X1*99\n")
    assert rig.run(0.1)[:3] == ["Error:expected line 1 got 2", "Resend:1", "ok"]
    rig.send(frame(1, "G1 X1"))
    assert rig.run(0.1)[0] == "ok 1"
    assert rig.run(1.5).count("wait") >= 1  # idle: the buffer is empty


def test_error_flushes_the_receive_buffer():
    rig = Rig(baud=0)
    rig.send(b"N1 G1 X1*0\n" + frame(2, "G1 X2") + frame(3, "G1 X3"))
    lines = rig.run(0.1)
    assert lines == ["Error:checksum mismatch, Last Line: 0", "Resend: 1", "ok"]  # N2, N3 flushed


def test_advanced_ok_and_no_ok_after_resend():
    rig = Rig(baud=0, advanced_ok=True)
    rig.send(frame(1, "G1 X1") + b"M105\n")
    lines = rig.run(0.1)
    assert lines[0] == "ok N1 P15 B2"  # the move took a block; M105 waits in a slot and lines[1].startswith("ok T:")
    rig2 = Rig(baud=0, ok_after_resend=False)
    rig2.send(b"N9 G1*0\n")
    assert rig2.run(0.1)[-1] == "Resend: 1"


def test_baud_rate_paces_both_directions():
    rig = Rig(baud=115200)
    data = frame(1, "G1 X10.000 Y10.000 E0.5 F1800")
    t0 = rig.t
    rig.send(data)
    rig.run(0.05)
    t_ok = next(t for t, s in rig.lines if s == "ok") - t0
    expected = (len(data) + 3) * 10 / 115200  # the line in, "ok\n" out
    assert t_ok == pytest.approx(expected, rel=0.02)


def test_full_planner_delays_ok_and_busy_every_two_seconds():
    rig = Rig(baud=115200, time_scale=1.0)
    rig.send(frame(1, "G1 X200 F600"))  # 200 mm at 10 mm/s: 20 s
    rig.run(0.1)
    for i in range(2, 18):
        rig.send(frame(i, f"G1 X{200 if i % 2 else 1} F600"))  # 199 mm each: ~20 s
    lines = rig.run(5.0)
    assert lines.count("ok") == 15  # N2..N16 fill the planner; N17 waits for a free block
    assert lines.count("echo:busy: processing") == 2  # at 2 s and 4 s
    rig.run(16.0)
    assert rig.lines[-1][1] in ("ok", "echo:busy: processing")
    assert [s for _, s in rig.lines].count("ok") == 17


def test_m109_waits_and_reports_w():
    rig = Rig(baud=0, time_scale=20.0)
    rig.send(frame(1, "M109 S210"))
    lines = rig.run(12.0)
    waits = [s for s in lines if " W:" in s]
    assert waits and waits[0].endswith("W:?")
    assert lines[-1] == "ok"
    sim_seconds = next(t for t, s in rig.lines if s == "ok") * 20.0
    assert 50 < sim_seconds < 120  # a minute or so from ambient to 210 °C, plus 10 s residency
    assert rig.core.hotend.actual == pytest.approx(210.0, abs=1.0)


def test_autoreport_and_instant_heating():
    rig = Rig(baud=0, instant=True)
    rig.send(frame(1, "M190 S60") + frame(2, "M155 S1"))
    rig.run(3.1)
    reports = [s for _, s in rig.lines if s.startswith(" T:")]
    assert len(reports) == 3 and "B:60.00 /60.00" in reports[0]


def test_emergency_parser_kills_at_receipt():
    rig = Rig(baud=0, time_scale=1.0)
    rig.send(frame(1, "G4 S30"))
    rig.run(0.5)
    rig.send(b"M112\n")
    assert rig.run(0.1) == ["Error:Printer halted. kill() called!"]
    rig.send(frame(2, "M105"))
    assert rig.run(1.0) == [] and rig.core.killed


def test_receive_buffer_overflow_loses_bytes_while_blocked():
    rig = Rig(baud=115200, time_scale=1.0, bufsize=1)
    rig.send(frame(1, "G4 S1"))
    rig.run(0.05)
    rig.send(b"".join(frame(i, "G1 X1.00000 Y1.00000 E0.00001") for i in range(2, 12)))  # ~460 bytes
    lines = rig.run(2.0)
    assert lines == ["ok"] * 4 and len(rig.log) == 4  # G4 and the three lines that fit in 128 bytes
    rig.send(frame(5, "G1 X2"))  # joins the fragment left of N5: a checksum error
    assert rig.run(0.1)[:2] == ["Error:checksum mismatch, Last Line: 4", "Resend: 5"]


def test_faults_reset_runaway_drop_ok_and_log():
    rig = Rig(baud=0, faults=parse_faults("drop-ok:2,runaway:4"))
    rig.send(frame(1, "M104 S200") + frame(2, "G1 X1") + frame(3, "G1 X2"))
    assert rig.run(0.1) == ["ok", "ok"]  # N2's ok dropped
    rig.send(frame(4, "G1 X3"))
    assert rig.run(0.1) == ["Error:Thermal Runaway, system stopped! Heater_ID: 0",
                            "Error:Printer halted. kill() called!"]
    assert rig.log == ["M104 S200", "G1 X1", "G1 X2"]
    rig2 = Rig(baud=0, faults=parse_faults("reset:0.5s"))
    assert rig2.run(1.0)[0] == "start"


@pytest.mark.parametrize("spec", ["corrupt:2", "bogus:1", "reset:x", "drop-ok", "runaway:-1"])
def test_bad_fault_spec_is_a_user_error(spec):
    with pytest.raises(UserError):
        parse_faults(spec)
