"""The runner: link state -> loop calls, commands sent only when ready, deadline pacing."""

from __future__ import annotations

from dataclasses import dataclass

from balancer_daemon.clock import VirtualClock
from balancer_daemon.link import LinkEvent, LinkState
from balancer_daemon.runner import Runner
from firmware_protocol import Ball, Servo, Status


class FakeLink:
    def __init__(self):
        self.state = LinkState.CLOSED
        self.inbox: list = []
        self.sent: list = []
        self.events: list = []

    def poll(self, now):
        msgs, self.inbox = self.inbox, []
        return msgs

    def drain_events(self):
        ev, self.events = self.events, []
        return ev

    def send(self, msg):
        self.sent.append(msg)
        return True


@dataclass
class Rec:
    t: float


class FakeLoop:
    def __init__(self):
        self.calls: list = []
        self.frames: list = []

    def step(self, now, frame):
        self.frames.append(frame)
        return Servo(0.01, 0.0), Rec(now)

    def __getattr__(self, name):          # link_up, link_down, firmware_reset, fault ...
        def record(now, *args):
            self.calls.append((name, now) + args)
        return record


def _ball(seq):
    return Ball(sensor_time_us=seq * 5000, x_m=0.0, y_m=0.0, ball_present=True, beam_count=16, seq=seq)


def test_link_states_reach_the_loop_and_servo_goes_out_only_when_ready(clock):
    link, loop = FakeLink(), FakeLoop()
    records = []
    r = Runner(loop, link, clock, 0.005, on_record=records.append)
    r.tick(0.0)                                   # closed: nothing to tell, nothing sent
    link.state = LinkState.HANDSHAKING
    r.tick(0.005)
    link.state = LinkState.READY
    link.inbox = [_ball(1), _ball(2)]
    r.tick(0.010)
    link.events = [LinkEvent(0.015, "firmware_reset", "firmware reset while ready")]
    link.state = LinkState.HANDSHAKING
    r.tick(0.015)
    link.state = LinkState.CLOSED
    r.tick(0.020)
    assert [c[:2] for c in loop.calls] == [("link_handshaking", 0.005), ("link_up", 0.010),
                                          ("firmware_reset", 0.015), ("link_handshaking", 0.015),
                                          ("link_down", 0.020)]
    assert loop.frames[2].seq == 2                # the newest BALL of the tick
    assert loop.frames[0] is None and loop.frames[1] is None
    assert len(link.sent) == 1                    # only the READY tick sent its SERVO
    assert [rec.t for rec in records] == [0.0, 0.005, 0.010, 0.015, 0.020]


def test_servo_fault_in_status_faults_the_loop_once(clock):
    link, loop = FakeLink(), FakeLoop()
    r = Runner(loop, link, clock, 0.005)
    link.state = LinkState.READY
    st = Status(watchdog_tripped=False, servo_fault=True, level_active=False, bad_frames_rx=0,
                commands_rejected=0)
    link.inbox = [st]
    r.tick(0.0)
    link.inbox = [st]
    r.tick(0.005)
    faults = [c for c in loop.calls if c[0] == "fault"]
    assert len(faults) == 1 and "servo fault" in faults[0][2]


class StallingClock(VirtualClock):
    """Virtual time; sleeping to a chosen deadline oversleeps by ``stall`` (a stolen CPU)."""

    def __init__(self, stall_at: float, stall: float, late: float = 0.0):
        super().__init__(0.0)
        self.stall_at, self.stall, self.late = stall_at, stall, late

    def sleep_until(self, t):
        super().sleep_until(t)
        self.advance(self.late)
        if self.stall_at is not None and t >= self.stall_at:
            self.advance(self.stall)
            self.stall_at = None


def test_run_paces_on_deadlines_counts_misses_and_resyncs_after_a_stall():
    link, loop = FakeLink(), FakeLoop()
    clock = StallingClock(stall_at=0.050, stall=0.030, late=0.0002)
    r = Runner(loop, link, clock, 0.005)
    stats = r.run(duration_s=0.2)
    ticks = [f for f in loop.frames]
    # one stall of 30 ms: one late tick, then a fresh schedule instead of a burst of six
    assert stats.deadline_misses == 1 and stats.resyncs == 1
    assert 0.0302 - 1e-9 <= stats.max_late_s <= 0.0302 + 1e-9
    assert stats.ticks == len(ticks)
    assert 33 <= stats.ticks <= 35                # 40 deadlines minus the ~6 skipped


def test_run_stops_when_asked():
    link, loop = FakeLink(), FakeLoop()
    r = Runner(loop, link, VirtualClock(), 0.005)
    stops = iter([False, False, False, True])
    stats = r.run(should_stop=lambda: next(stops))
    assert stats.ticks == 3 and stats.deadline_misses == 0


def test_a_fault_that_persists_across_a_reconnect_is_reported_again():
    link, loop = FakeLink(), FakeLoop()
    r = Runner(loop, link, VirtualClock(), 0.005)
    st = Status(watchdog_tripped=False, servo_fault=True, level_active=False, bad_frames_rx=0,
                commands_rejected=0)
    link.state = LinkState.READY
    link.inbox = [st]
    r.tick(0.0)
    link.state = LinkState.HANDSHAKING
    r.tick(0.005)
    link.state = LinkState.READY
    link.inbox = [st]
    r.tick(0.010)
    assert [c[1] for c in loop.calls if c[0] == "fault"] == [0.0, 0.010]


def test_supervisor_transitions_are_logged_with_their_reason(caplog, cfg, clock):
    from balancer_daemon.loop import ControlLoop

    link = FakeLink()
    loop = ControlLoop(cfg)
    r = Runner(loop, link, clock, 0.005)
    caplog.set_level("INFO", logger="balancer.runner")
    link.state = LinkState.HANDSHAKING
    r.tick(0.0)
    link.state = LinkState.READY
    r.tick(0.005)
    lines = [rec.getMessage() for rec in caplog.records if rec.getMessage().startswith("state ")]
    assert lines[0].startswith("state DISCONNECTED -> HANDSHAKE at 0.000 s: ")
    assert lines[1].startswith("state HANDSHAKE -> LEVEL at 0.005 s: ")
