"""The host state machine without a port: scripted firmware replies on an injected clock, and the
protocol coupled to the simulator's pure core on a virtual clock (deterministic fault scenarios)."""

from __future__ import annotations

import re

import pytest

from services.printer.protocol import (
    Command,
    Connected,
    FirmwareHalted,
    FirmwareReset,
    HostProtocol,
    JobFinished,
    Mode,
    NotResponding,
    Phase,
    ProtocolConfig,
    ProtocolFailure,
    ResendRequested,
    TemperatureReport,
)
from services.printer.simulator import MarlinCore, SimConfig, parse_faults


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def drain(p: HostProtocol) -> list[str]:
    out = []
    while (data := p.next_to_send()) is not None:
        out.append(data.decode().strip())
    return out


def numbers(lines: list[str]) -> list[int]:
    return [int(re.match(r"N(\d+)", s).group(1)) for s in lines]


def connected(mode: Mode = Mode.window, autoreport: bool = True, **cfg) -> tuple[HostProtocol, Clock]:
    clock = Clock()
    p = HostProtocol(ProtocolConfig(mode=mode, **cfg), clock=clock)
    p.connect()
    assert drain(p) == ["N0 M110 N0*125"]
    assert p.feed("ok") == []
    assert drain(p) == ["N1 M115*39"]
    p.feed("FIRMWARE_NAME:Marlin 2.1.2.1 PROTOCOL_VERSION:1.0 MACHINE_TYPE:D300")
    p.feed(f"Cap:AUTOREPORT_TEMP:{int(autoreport)}")
    p.feed("Cap:EMERGENCY_PARSER:1")
    events = p.feed("ok")
    assert events == [Connected("Marlin 2.1.2.1", {"AUTOREPORT_TEMP": autoreport, "EMERGENCY_PARSER": True})]
    assert p.phase is Phase.ready
    if autoreport:
        assert drain(p) == ["N2 M155 S2*97"]
        p.feed("ok")
    return p, clock


def job(n: int) -> list[Command]:
    return [Command(f"G1 X{i}", tag=i, kind="job") for i in range(n)]


def test_hello_is_repeated_until_answered_and_a_reset_restarts_it():
    clock = Clock()
    p = HostProtocol(ProtocolConfig(hello_interval_s=1.0), clock=clock)
    p.connect()
    assert drain(p) == ["N0 M110 N0*125"]
    clock.t += 0.5
    assert drain(p) == []
    clock.t += 0.6  # a booting board loses what it gets
    assert drain(p) == ["N0 M110 N0*125"]
    p.feed("start")  # the bootloader finished: say hello again at once
    assert drain(p) == ["N0 M110 N0*125"]


def test_no_autoreport_means_m105_every_two_seconds_interleaved_with_the_job():
    p, clock = connected(autoreport=False)
    p.start_job(job(100))
    p.tick()
    sent = drain(p)
    assert sent[0].startswith("N2 M105*")  # the first poll is due at once
    for _ in range(10):
        clock.t += 0.5
        p.tick()
        p.feed("ok")
        sent += drain(p)
    polls = [s for s in sent if " M105*" in s]
    assert len(polls) == 3  # t = 0, 2 s, 4 s
    events = p.feed("ok T:210.0 /210.0 B:60.0 /60.0 @:127 B@:0")
    assert isinstance(events[0], TemperatureReport)


def test_window_keeps_bufsize_in_flight_and_pingpong_one():
    p, _ = connected(Mode.window)
    p.start_job(job(20))
    assert numbers(drain(p)) == [3, 4, 5, 6]
    p.feed("ok")
    assert numbers(drain(p)) == [7]
    q, _ = connected(Mode.pingpong)
    q.start_job(job(20))
    assert numbers(drain(q)) == [3]
    q.feed("ok")
    assert numbers(drain(q)) == [4]


def test_advanced_ok_buffer_free_sets_the_window():
    p, _ = connected(Mode.window, bufsize=4)
    p.start_job(job(40))
    drain(p)
    p.feed("ok N3 P15 B7")  # BUFSIZE 8 firmware: B never reaches BUFSIZE
    assert p.window == 8
    assert len(drain(p)) == 5  # 3 in flight + 5 = 8


def test_resend_rewinds_waits_for_the_junk_then_resends_alone():
    p, clock = connected(Mode.window, resend_quiet_s=0.03)
    p.start_job(job(20))
    assert numbers(drain(p)) == [3, 4, 5, 6]
    p.feed("ok")  # N3 done
    assert numbers(drain(p)) == [7]
    # N4 was corrupted: Marlin flushes its buffer; N5..N7 were behind it on the wire.
    p.feed("Error:checksum mismatch, Last Line: 3")
    events = p.feed("Resend: 4")
    assert events == [ResendRequested(4, 1)]
    p.feed("ok")  # the ok after Resend belongs to the rejected line
    assert drain(p) == []  # junk still expected: sending now would be flushed with it
    for _ in range(2):  # two of the three lines behind it bring their own error (one was flushed)
        p.feed("Error:Line Number is not Last Line Number+1, Last Line: 3")
        assert p.feed("Resend: 4") == []  # duplicates for lines in flight: not counted
        p.feed("ok")
    assert drain(p) == []
    clock.t += 0.031  # quiet: the junk has drained
    assert numbers(drain(p)) == [4]  # alone
    p.feed("ok")  # N4 accepted and processed
    assert numbers(drain(p)) == [5, 6, 7, 8]  # the window reopens from there
    assert p.resends == 4


def test_resend_with_nothing_behind_is_sent_at_once():
    p, _ = connected(Mode.pingpong)
    p.start_job(job(5))
    assert numbers(drain(p)) == [3]
    p.feed("Error:checksum mismatch, Last Line: 2")
    p.feed("Resend: 3")
    assert drain(p) == []  # its ok first
    p.feed("ok")
    assert numbers(drain(p)) == [3]


def test_resend_without_ok_is_tolerated():
    p, clock = connected(Mode.pingpong, resend_quiet_s=0.03)
    p.start_job(job(5))
    assert numbers(drain(p)) == [3]
    p.feed("Error:checksum mismatch, Last Line: 2")
    p.feed("Resend: 3")  # this build sends no ok after Resend
    assert drain(p) == []  # the ok may still come: a copy sent now would be taken for its answer
    clock.t += 0.031
    assert numbers(drain(p)) == [3]
    p.feed("ok")
    assert numbers(drain(p)) == [4]
    p.feed("Error:checksum mismatch, Last Line: 3")
    p.feed("Resend: 4")
    p.feed("Error:checksum mismatch, Last Line: 3")  # a non-ok right after Resend: learnt
    assert p._resend_sends_ok is False


def test_ten_requests_for_the_same_line_give_up():
    p, _ = connected(Mode.pingpong)
    p.start_job(job(5))
    drain(p)
    events = []
    for _ in range(11):
        events += p.feed("Error:checksum mismatch, Last Line: 2")
        events += p.feed("Resend: 3")
        p.feed("ok")
        drain(p)
    assert [e.count for e in events if isinstance(e, ResendRequested)] == list(range(1, 11))
    failure = [e for e in events if isinstance(e, ProtocolFailure)]
    assert len(failure) == 1 and "line 3 was requested 11 times" in failure[0].reason
    assert "checksum mismatch" in failure[0].reason
    assert p.phase is Phase.halted and drain(p) == []


def test_resend_beyond_history_is_a_protocol_failure():
    p, _ = connected(Mode.pingpong, history=8)
    p.start_job(job(30))
    for _ in range(20):
        drain(p)
        p.feed("ok")
    events = p.feed("Resend: 3")
    assert isinstance(events[0], ProtocolFailure) and "history" in events[0].reason


def test_error_with_neither_resend_nor_ok_recovers_by_timeout_with_a_numbered_poke():
    p, clock = connected(Mode.pingpong, reply_timeout_s=2.0)
    p.start_job(job(5))
    assert numbers(drain(p)) == [3]
    p.feed("Error:checksum mismatch, Last Line: 2")  # and nothing else
    clock.t += 1.9
    assert p.tick() == [] and drain(p) == []
    clock.t += 0.2
    p.tick()
    poke = drain(p)
    assert poke == ["N4 M105*35"]  # numbered: Marlin will say where it stands
    p.feed("Error:Line Number is not Last Line Number+1, Last Line: 2")
    p.feed("Resend: 3")
    p.feed("ok")
    assert numbers(drain(p)) == [3]  # the lost line, once


def test_busy_keeps_the_link_alive_and_long_commands_wait_longer():
    p, clock = connected(Mode.pingpong, reply_timeout_s=2.0, long_timeout_s=60.0)
    p.start_job([Command("G28", kind="job"), Command("G1 X1", kind="job")])
    assert drain(p)[0].startswith("N3 G28")
    for _ in range(5):
        clock.t += 1.5
        p.feed("echo:busy: processing")
        assert p.tick() == [] and drain(p) == []
    clock.t += 30  # silent, but G28 may take long
    assert p.tick() == [] and drain(p) == []
    clock.t += 31
    p.tick()
    assert drain(p)[0].startswith("N4 M105")


def test_not_responding_after_max_pokes():
    p, clock = connected(Mode.pingpong, reply_timeout_s=1.0, max_pokes=3)
    p.start_job(job(3))
    drain(p)
    events = []
    for _ in range(5):
        clock.t += 1.1
        events += p.tick()
        drain(p)
    assert any(isinstance(e, NotResponding) for e in events)
    assert p.phase is Phase.halted


def test_fatal_error_halts_and_reset_mid_job_is_reported():
    p, _ = connected()
    p.start_job(job(10))
    drain(p)
    events = p.feed("Error:Thermal Runaway, system stopped! Heater_ID: 0")
    assert events == [FirmwareHalted("Thermal Runaway, system stopped! Heater_ID: 0")]
    assert drain(p) == []
    q, _ = connected()
    q.start_job(job(10))
    drain(q)
    assert q.feed("start") == [FirmwareReset(during_job=True)]
    assert not q.job_active and drain(q) == ["N0 M110 N0*125"]


def test_wait_with_lines_outstanding_pokes():
    p, _ = connected(Mode.pingpong)
    p.start_job(job(3))
    assert numbers(drain(p)) == [3]
    p.feed("wait")  # Repetier/NO_TIMEOUTS: the buffer is empty, so N3 was lost
    assert drain(p) == ["N4 M105*35"]


def test_pause_resume_and_cancel_with_end_script():
    p, _ = connected(Mode.pingpong)
    p.start_job(job(10))
    drain(p)
    p.pause_job()
    p.feed("ok")
    assert drain(p) == []
    p.resume_job()
    assert numbers(drain(p)) == [4]
    p.cancel_job(["M104 S0", "M140 S0"])
    p.feed("ok")
    assert drain(p)[0].endswith("M104 S0*" + drain_checksum(5, "M104 S0"))
    p.feed("ok")
    assert " M140 S0*" in drain(p)[0]
    assert p.feed("ok")[-1] == JobFinished()
    assert not p.job_active


def drain_checksum(n: int, cmd: str) -> str:
    from services.printer.protocol import frame

    return frame(n, cmd).decode().strip().split("*")[1]


def test_emergency_stop_is_unnumbered_and_final():
    p, _ = connected()
    p.start_job(job(10))
    drain(p)
    assert p.emergency_stop() == b"M112\n"
    p.feed("ok")
    assert drain(p) == []


# ---- the protocol against the simulator's pure core, on a virtual clock ------------------------
def couple(mode: Mode, sim_config: SimConfig, commands: list[str], limit_s: float = 600.0, **cfg):
    """Run host and simulated firmware until the job is done; returns (events, executed, host)."""
    clock = Clock()
    executed: list[str] = []
    core = MarlinCore(sim_config, clock.t, log=executed.append)
    host = HostProtocol(ProtocolConfig(mode=mode, **cfg), clock=clock)
    host.connect()
    events: list = []
    buf = b""
    started = False
    end = clock.t + limit_s
    while clock.t < end:
        while (data := host.next_to_send()) is not None:
            core.receive(data, clock.t)
        core.step(clock.t)
        buf += core.take_output(clock.t)
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            evs = host.feed(line.decode("latin-1"))
            events += evs
            if any(isinstance(e, Connected) for e in evs) and not started:
                started = True
                host.start_job(Command(c, kind="job") for c in commands)
        events += host.tick()
        if started and not host.job_active:
            break
        if host.phase is Phase.halted:
            break
        cands = [t for t in (core.next_wakeup(), host.next_deadline()) if t is not None]
        if host.next_to_send.__self__ and any(True for _ in ()):  # pragma: no cover
            pass
        nxt = min(cands) if cands else clock.t + 0.01
        clock.t = max(clock.t + 1e-5, min(nxt, clock.t + 0.05))
    return events, executed, host


def file_commands(n: int) -> list[str]:
    return [f"G1 X{10 + i % 50}.{i % 10} Y{20 + i % 7}.25 E0.0{i % 9 + 1} F1800" for i in range(n)]


HOST = {"M110 N0", "M115", "M155 S2", "M105"}


@pytest.mark.parametrize("mode", [Mode.window, Mode.pingpong])
@pytest.mark.parametrize(("faults", "sim_kw"), [
    ("", {}),
    ("corrupt:0.01,seed:3", {}),
    ("corrupt:0.02,seed:5", {"ok_after_resend": False}),
    ("corrupt:0.01,seed:7", {"dialect": "repetier"}),
    ("corrupt:0.01,seed:9", {"advanced_ok": True}),
    ("drop-ok:40,drop-ok:41,drop-ok:300", {}),
    ("mute-error:50,mute-error:51", {}),
    ("mute-error:60", {"dialect": "repetier"}),
])
def test_every_command_runs_exactly_once_in_order(mode, faults, sim_kw):
    commands = file_commands(400)
    sim = SimConfig(baud=115200, instant=True, faults=parse_faults(faults), **sim_kw)
    events, executed, host = couple(mode, sim, commands, reply_timeout_s=2.0)
    assert not any(isinstance(e, (ProtocolFailure, NotResponding)) for e in events), events[-3:]
    assert not host.job_active
    assert [c for c in executed if c not in HOST] == commands


def test_resend_storm_is_damped():
    """A very noisy line (1.5% of bytes, about every other line hit): resends stay proportional to the errors, no endless loop."""
    commands = file_commands(300)
    sim = SimConfig(baud=250000, instant=True, faults=parse_faults("corrupt:0.015,seed:11"))
    events, executed, host = couple(Mode.window, sim, commands, reply_timeout_s=2.0)
    requests = [e for e in events if isinstance(e, ResendRequested)]
    assert [c for c in executed if c not in HOST] == commands
    assert max(e.count for e in requests) < 10
    assert host.resends <= 4 * len(requests)  # at most a window per request: no storm


def test_wait_lines_of_an_idle_repetier_firmware_do_not_disturb():
    events, executed, host = couple(Mode.window, SimConfig(instant=True, dialect="repetier"),
                                    ["G4 P10", *file_commands(20)])
    assert [c for c in executed if c not in HOST] == ["G4 P10", *file_commands(20)]
    assert any(isinstance(e, JobFinished) for e in events)
