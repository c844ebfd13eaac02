"""The runner: link state -> loop calls, commands sent only when ready, one tick per frame."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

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


class FramedLink(FakeLink):
    """A ready link whose BALL frames arrive at given virtual times; ``wait_until`` moves
    the clock to the next arrival or the deadline (what select on a port does)."""

    def __init__(self, clock, arrivals, oversleep=None):
        super().__init__()
        self.clock, self.arrivals = clock, sorted(arrivals)
        self.state = LinkState.READY
        self.seq = 0
        self.oversleep = oversleep or {}        # {deadline: extra s}: a stolen CPU

    def wait_until(self, deadline):
        nxt = self.arrivals[0] if self.arrivals else math.inf
        wake = min(deadline, nxt)
        self.clock.sleep_until(wake + self.oversleep.pop(round(wake, 6), 0.0))
        return nxt <= deadline

    def poll(self, now):
        out = []
        while self.arrivals and self.arrivals[0] <= now:
            self.arrivals.pop(0)
            self.seq += 1
            out.append(_ball(self.seq))
        return out


def test_run_ticks_once_per_frame_as_soon_as_it_arrives(clock):
    arrivals = [0.0013 + 0.005 * k for k in range(20)]
    link, loop = FramedLink(clock, arrivals), FakeLoop()
    records = []
    stats = Runner(loop, link, clock, 0.005, on_record=records.append).run(duration_s=0.1)
    ticked = [rec.t for rec in records]
    assert ticked[0] == 0.0 and loop.frames[0] is None            # the start: at once
    assert ticked[1:21] == pytest.approx(arrivals, abs=1e-12)     # then no wait, no drift
    assert [f.seq for f in loop.frames[1:21]] == list(range(1, 21))
    assert stats.frame_ticks == 20 and stats.missed_frames == 0 and stats.deadline_misses == 0


def test_a_missing_frame_ticks_anyway_one_and_a_half_periods_later(clock):
    arrivals = [0.001 + 0.005 * k for k in range(10) if k != 4]     # frame 4 lost
    link, loop = FramedLink(clock, arrivals), FakeLoop()
    records = []
    stats = Runner(loop, link, clock, 0.005, on_record=records.append).run(duration_s=0.05)
    ticked = [rec.t for rec in records][1:]         # after the start tick at 0
    assert ticked[3:6] == pytest.approx([0.016, 0.016 + 0.0075, 0.026])
    assert loop.frames[1:][4] is None               # predict and command without a frame
    assert stats.missed_frames == 1 and stats.timeout_ticks == 1 + 1     # + the start tick
    assert stats.deadline_misses == 0


def test_a_host_stall_coalesces_frames_and_a_late_timeout_is_a_deadline_miss(clock):
    arrivals = [0.001 + 0.005 * k for k in range(8)]
    # the wait for frame 3 (due at 11 ms) oversleeps by 12 ms: frames 3-5 pile up; after the
    # last frame the timeout tick due at 0.036 + 0.0075 starts 3 ms late
    link = FramedLink(clock, arrivals, oversleep={0.011: 0.012, 0.0435: 0.003})
    loop = FakeLoop()
    stats = Runner(loop, link, clock, 0.005).run(duration_s=0.05)
    assert stats.coalesced == 2                     # frames 3 and 4: history by then
    assert [f.seq for f in loop.frames[1:5]] == [1, 2, 5, 6]
    assert stats.deadline_misses == 1 and stats.max_late_s == pytest.approx(0.003)


def test_a_closed_link_still_ticks_on_the_timeout_to_run_its_timers(clock):
    link, loop = FramedLink(clock, []), FakeLoop()
    link.state = LinkState.CLOSED
    stats = Runner(loop, link, clock, 0.005).run(duration_s=0.1)
    assert stats.ticks == stats.timeout_ticks == 14 and stats.missed_frames == 0
    assert link.sent == []


def test_run_stops_when_asked(clock):
    link, loop = FramedLink(clock, [0.005 * k for k in range(1, 50)]), FakeLoop()
    r = Runner(loop, link, clock, 0.005)
    stops = iter([False, False, False, True])
    stats = r.run(should_stop=lambda: next(stops))
    assert stats.ticks == 3 and stats.deadline_misses == 0


def test_service_ticks_on_a_frame_or_on_the_timeout_only(clock):
    link, loop = FakeLink(), FakeLoop()
    r = Runner(loop, link, clock, 0.005)
    link.state = LinkState.READY
    assert r.service(0.0) is not None               # nothing due yet: the first tick
    assert r.due_s == pytest.approx(0.0075)
    link.inbox = [Status(watchdog_tripped=False, servo_fault=False, level_active=False,
                         bad_frames_rx=0, commands_rejected=0)]
    assert r.service(0.003) is None                 # STATUS only: no tick
    link.inbox = [_ball(1)]
    assert r.service(0.004).t == 0.004 and r.due_s == pytest.approx(0.0115)
    assert r.service(0.0116).t == 0.0116            # the timeout
    assert r.stats.frame_ticks == 1 and r.stats.missed_frames == 1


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


def test_response_histogram_quantiles_in_constant_memory():
    from balancer_daemon.runner import ResponseHistogram

    h = ResponseHistogram()
    assert h.quantile(0.5) is None
    for d in [0.0001] * 98 + [0.0005, 0.05]:
        h.add(d)
    assert h.n == 100 and len(h.counts) == ResponseHistogram.BINS + 1
    assert h.quantile(0.5) == pytest.approx(0.00011)     # the bin's upper edge
    assert h.quantile(0.99) == pytest.approx(0.00051) and h.max_s == 0.05
    assert h.quantile(1.0) == 0.05                       # beyond the bins: the largest seen


def test_run_measures_the_hosts_part_of_each_frame_tick(clock):
    link, loop = FramedLink(clock, [0.001 + 0.005 * k for k in range(10)]), FakeLoop()
    stats = Runner(loop, link, clock, 0.005).run(duration_s=0.05)
    assert stats.response.n == stats.frame_ticks == 10   # virtual time: no time passes
    assert stats.response.max_s == 0.0


def test_the_runner_keeps_only_the_newest_events():
    """A service that runs for months must not grow its event list without bound."""
    from balancer_daemon.link import MAX_EVENTS
    from balancer_daemon.runner import Runner

    class _Sup:
        on_transition = None

    class _Loop:
        supervisor = _Sup()

    r = Runner(_Loop(), link=None, clock=None, period_s=0.005)
    for k in range(MAX_EVENTS + 10):
        r.events.append((float(k), f"event {k}"))
    assert len(r.events) == MAX_EVENTS and r.events[0] == (10.0, "event 10")


def test_frame_grid_follows_early_frames_at_once_and_late_sightings_slowly():
    from balancer_daemon.runner import FrameGrid

    g = FrameGrid(0.005, follow=0.1)
    assert g.window(0.0, 0.0005) is None            # no frame seen yet: nothing expected
    g.observe(0.0010)
    assert g.next_s == pytest.approx(0.0060)
    g.observe(0.0070)                               # seen 1 ms late: the host woke late
    assert g.next_s == pytest.approx(0.0061 + 0.005)
    g.observe(0.0105)                               # before the grid: the grid is there
    assert g.next_s == pytest.approx(0.0155)
    g.observe(0.0255)                               # a frame lost in between: same grid
    assert g.next_s == pytest.approx(0.0305)


def test_frame_grid_window_skips_to_the_first_frame_still_ahead():
    from balancer_daemon.runner import FrameGrid

    g = FrameGrid(0.005)
    g.observe(0.001)
    assert g.window(0.002, 0.0005) == pytest.approx((0.0055, 0.0065))
    assert g.window(0.0064, 0.0005) == pytest.approx((0.0055, 0.0065))   # still inside
    assert g.window(0.0070, 0.0005) == pytest.approx((0.0105, 0.0115))   # that one is lost
    # a longer wait after the expected time: for a frame sent late
    assert g.window(0.0070, 0.0005, 0.0015) == pytest.approx((0.0055, 0.0075))
    assert g.window(0.0076, 0.0005, 0.0015) == pytest.approx((0.0105, 0.0125))


class SpinLink(FramedLink):
    """Records the spin window of every wait; a wait that blocks (bytes outside any window)
    oversleeps by the next of ``wakes_s`` (cycled), as a process woken from an idle CPU
    does; bytes that come within the window are seen at once."""

    def __init__(self, clock, arrivals, wakes_s):
        super().__init__(clock, arrivals)
        self.wakes_s, self.spins, self._k = list(wakes_s), [], 0

    def wait_until(self, deadline, spin=None):
        self.spins.append(spin)
        nxt = self.arrivals[0] if self.arrivals else math.inf
        wake = min(deadline, nxt)
        if wake < deadline and not (spin is not None and spin[0] <= wake <= spin[1]):
            wake += self.wakes_s[self._k % len(self.wakes_s)]
            self._k += 1
        self.clock.sleep_until(wake)
        return nxt <= deadline


def test_run_spins_around_the_expected_frame_and_so_sees_it_on_time(clock):
    arrivals = [0.0013 + 0.005 * k for k in range(20)]
    # blocking waits wake 0.8 ms late, but now and then (every third) only 0.1 ms
    link, loop = SpinLink(clock, arrivals, wakes_s=[0.0008, 0.0008, 0.0001]), FakeLoop()
    records = []
    Runner(loop, link, clock, 0.005, on_record=records.append, spin_s=0.0003).run(0.1)
    ticked = [rec.t for rec in records][1:21]
    assert ticked[0] == pytest.approx(arrivals[0] + 0.0008)     # no grid yet: a slow wake
    # one quick wake puts the window over the frames: from then on each is seen on time
    late = [round(t - a, 6) for t, a in zip(ticked, arrivals)]
    assert late[:3] == [0.0008, 0.0008, 0.0001] and set(late[3:]) == {0.0}
    windows = [w for w in link.spins if w is not None]
    assert all(hi - lo == pytest.approx(0.0006) for lo, hi in windows)
    assert all(any(lo <= a <= hi for lo, hi in windows) for a in arrivals[3:])


def test_run_without_spin_always_blocks(clock):
    arrivals = [0.0013 + 0.005 * k for k in range(10)]
    link, loop = SpinLink(clock, arrivals, wakes_s=[0.0008]), FakeLoop()
    records = []
    Runner(loop, link, clock, 0.005, on_record=records.append).run(0.05)
    assert set(link.spins) == {None}
    assert [rec.t for rec in records][1:11] == pytest.approx([a + 0.0008 for a in arrivals])


def test_run_calls_idle_after_every_tick_once_its_command_is_out(clock):
    link, loop = FramedLink(clock, [0.001 + 0.005 * k for k in range(10)]), FakeLoop()
    seen = []
    r = Runner(loop, link, clock, 0.005, idle=lambda: seen.append(len(link.sent)))
    stats = r.run(duration_s=0.05)
    assert len(seen) == stats.ticks and seen == sorted(seen) and seen[-1] == len(link.sent)


def test_run_does_not_spin_for_frames_a_link_that_is_not_ready_cannot_bring(clock):
    link, loop = SpinLink(clock, [0.0013 + 0.005 * k for k in range(10)], [0.0008]), FakeLoop()
    r = Runner(loop, link, clock, 0.005, spin_s=0.0003)
    r.run(0.03)
    assert any(w is not None for w in link.spins)
    link.state, link.spins = LinkState.HANDSHAKING, []
    r.run(0.03)
    assert link.spins and set(link.spins) == {None}


def test_wait_options_spin_only_under_a_real_time_policy(cfg):
    from balancer_daemon.runner import wait_options

    c = cfg.replace(**{"daemon.spin_before_frame_s": 0.0003})
    assert wait_options(c, realtime=True)["spin_s"] == 0.0003
    assert wait_options(c, realtime=False)["spin_s"] == 0.0
    assert wait_options(c, realtime=True)["frame_period_s"] == 1.0 / c.sensor.scan_rate_hz
