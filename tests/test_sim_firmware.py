"""The firmware emulator keeps PROTOCOL.md's rules (section numbers are the spec's)."""

from __future__ import annotations

import math

import pytest

from balancer_daemon.sim.firmware import WATCHDOG_S, FirmwareEmulator
from balancer_daemon.sim.rig import SimulatedRig
from firmware_protocol import (PROTOCOL_VERSION, SCHEMA_HASH, SESSION_TIMEOUT_S, Ball, Boot,
                               FrameDecoder, Heartbeat, Hello, Identify, Level, Servo, Status,
                               encode)
from firmware_protocol.frames import encode_raw
from cobs import cobs


class Bench:
    """Firmware + rig with a host side that collects decoded frames."""

    def __init__(self, cfg, x0=0.0, y0=0.0):
        self.rig = SimulatedRig(cfg, x0, y0, seed=1)
        self.wire = bytearray()
        self.fw = FirmwareEmulator(cfg, self.rig, send=self.wire.extend)
        self.decoder = FrameDecoder()

    def take(self) -> list:
        msgs = self.decoder.feed(bytes(self.wire))
        self.wire.clear()
        return msgs

    def host(self, msg, t: float) -> None:
        self.fw.advance(t)
        self.fw.receive(encode(msg), t)

    def run(self, t_end: float, servo=None, period=0.005, t_start=None) -> list:
        """Advance to t_end; with ``servo`` send it every ``period`` like a host would."""
        t = self.fw.t if t_start is None else t_start
        out = []
        while t < t_end - 1e-12:
            t = min(t_end, t + period)
            self.fw.advance(t)
            if servo is not None:
                self.fw.receive(encode(servo), t)
            out += self.take()
        return out


def test_boot_sends_delimiter_then_boot_seq0_then_stays_quiet(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    assert bytes(b.wire[:1]) == b"\x00"
    msgs = b.take()
    assert len(msgs) == 1 and isinstance(msgs[0], Boot) and msgs[0].seq == 0
    assert b.run(2.0) == []          # no host: no BALL, no STATUS
    assert b.rig.servo_x.target == 0.0 and b.rig.servo_y.target == 0.0


def test_hello_answers_identify_then_status_then_ball_at_the_scan_rate(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    b.take()
    b.host(Hello(), 0.0101)
    msgs = b.take()
    assert isinstance(msgs[0], Identify)
    ident = msgs[0]
    assert (ident.protocol_version, ident.schema_hash) == (PROTOCOL_VERSION, SCHEMA_HASH)
    assert ident.scan_rate_hz == cfg.sensor.scan_rate_hz and ident.watchdog_s == WATCHDOG_S
    assert ident.grid_pitch_m == cfg.sensor.pitch_m and ident.grid_beams_x == 41
    msgs += b.run(0.2101, servo=None)
    assert isinstance(msgs[1], Status)
    balls = [m for m in msgs if isinstance(m, Ball)]
    assert len(balls) == 40          # 200 Hz for 0.2 s
    dts = {(b2.sensor_time_us - b1.sensor_time_us) for b1, b2 in zip(balls, balls[1:])}
    assert dts == {5000}
    seqs = [m.seq for m in msgs]
    assert seqs == list(range(1, 1 + len(msgs)))   # one counter for all frames, BOOT was 0


def test_ball_reports_quantised_position_with_one_scan_latency(cfg):
    b = Bench(cfg, x0=0.0111, y0=-0.0049)
    b.fw.boot(0.0)
    b.host(Hello(), 0.001)
    balls = [m for m in b.run(0.05) if isinstance(m, Ball)]
    first = balls[0]
    assert first.ball_present and first.beam_count == 16
    assert first.x_m == pytest.approx(0.01125) and first.y_m == pytest.approx(-0.00375)
    # the first BALL describes the scan at 5 ms, sent with the scan at 10 ms (latency 1 scan)
    assert first.sensor_time_us == 5000


def test_servo_before_hello_is_refused(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    b.host(Servo(0.1, 0.1), 0.01)
    b.fw.advance(0.1)
    assert b.fw.commands_rejected == 1
    assert b.rig.servo_x.target == 0.0


def test_servo_is_clamped_and_slew_limited(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    b.host(Hello(), 0.0)
    b.host(Servo(1.0, -0.02), 0.010)          # far beyond the 0.30 rad servo limit
    assert b.fw.target == [cfg.servo.angle_max_rad, -0.02]
    # outputs move at no more than the slew limit: 5 rad/s for 10 ms = 0.05 rad
    b.run(0.020, servo=Servo(1.0, -0.02), t_start=0.010)
    assert b.fw.output[0] == pytest.approx(0.05)
    assert b.fw.output[1] == pytest.approx(-0.02)
    assert not b.fw.level_active


def test_watchdog_levels_the_plate_when_commands_stop(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    b.host(Hello(), 0.0)
    b.take()
    msgs = b.run(0.2, servo=Servo(0.1, 0.05))
    assert b.fw.output == pytest.approx([0.1, 0.05])
    assert not any(isinstance(m, Status) and m.watchdog_tripped for m in msgs)
    # silence (heartbeats keep the session but must not feed the watchdog)
    msgs = b.run(0.2 + WATCHDOG_S - 0.01, servo=Heartbeat())
    assert not b.fw.watchdog_tripped
    msgs = b.run(0.2 + WATCHDOG_S + 0.006, servo=Heartbeat())
    trips = [m for m in msgs if isinstance(m, Status) and m.watchdog_tripped]
    assert trips and trips[0].level_active
    msgs = b.run(0.6, servo=Heartbeat())
    assert b.fw.output == [0.0, 0.0]                      # levelled by itself
    b.run(0.8, servo=Heartbeat())
    assert b.rig.truth[4] == pytest.approx(0.0, abs=1e-9) and b.rig.truth[5] == pytest.approx(0.0, abs=1e-9)
    # a new SERVO resumes control and clears the flag
    b.run(0.9, servo=Servo(0.02, 0.0))
    assert not b.fw.watchdog_tripped and b.fw.output[0] == pytest.approx(0.02)


def test_level_goes_to_level_and_holds_until_next_servo(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    b.host(Hello(), 0.0)
    b.run(0.1, servo=Servo(0.1, 0.1))
    b.host(Level(), 0.1)
    assert b.fw.level_active
    b.run(0.3)
    assert b.fw.output == [0.0, 0.0]
    assert not b.fw.watchdog_tripped                       # LEVEL disarms the watchdog


def test_session_ends_after_silence(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    b.host(Hello(), 0.0)
    b.run(SESSION_TIMEOUT_S + 0.1)
    assert not b.fw.session_open
    assert b.run(SESSION_TIMEOUT_S + 0.5) == []


def test_bad_frames_are_counted_and_never_acted_on(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    b.host(Hello(), 0.0)
    frame = bytearray(encode(Servo(0.2, 0.2)))
    frame[3] ^= 0x40                                       # a bit flip: CRC fails
    b.fw.receive(bytes(frame) + b"\x17\x99garbage\x00", 0.01)
    b.fw.advance(0.05)
    assert b.fw.bad_frames_rx == 2
    assert b.fw.target == [0.0, 0.0] and not b.fw.armed
    statuses = [m for m in b.run(0.3) if isinstance(m, Status)]
    assert statuses[-1].bad_frames_rx == 2


def test_hello_of_another_version_gets_our_identify(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    b.take()
    raw = bytearray(encode_raw(Hello()))
    raw[0] = PROTOCOL_VERSION + 1
    from firmware_protocol import crc16
    body = bytes(raw[:-2])
    raw = body + crc16(body).to_bytes(2, "little")
    b.fw.receive(cobs.encode(raw) + b"\x00", 0.01)
    msgs = b.take()
    assert len(msgs) == 1 and isinstance(msgs[0], Identify)
    assert not b.fw.session_open                          # but nothing else happens


def test_ball_absent_after_it_falls_off(cfg):
    b = Bench(cfg, x0=0.045)
    b.fw.boot(0.0)
    b.host(Hello(), 0.0)
    balls = [m for m in b.run(2.0, servo=Servo(0.25, 0.0)) if isinstance(m, Ball)]
    assert b.rig.fell_off_at is not None
    assert balls[0].ball_present
    after = [m for m in balls if m.sensor_time_us > (b.rig.fell_off_at + 0.02) * 1e6]
    assert after and not any(m.ball_present for m in after)
    assert all(m.x_m == 0.0 and m.beam_count == 0 for m in after)
    assert math.isfinite(b.rig.fell_off_at)


def test_hello_of_another_version_counts_as_a_bad_frame_and_keeps_no_session(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    b.host(Hello(), 0.0)
    body = bytes([PROTOCOL_VERSION + 1, Hello.TYPE_ID, 0, 0, 0])
    from firmware_protocol import crc16
    frame = cobs.encode(body + crc16(body).to_bytes(2, "little")) + b"\x00"
    t = 0.0
    while t < SESSION_TIMEOUT_S + 0.2:          # only foreign HELLOs for longer than the timeout
        t += 0.1
        b.fw.advance(t)
        b.fw.receive(frame, t)
    assert b.fw.bad_frames_rx >= 11
    assert not b.fw.session_open                 # they neither opened nor kept the session


def test_a_foreign_frame_longer_than_a_hello_is_not_answered(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    b.take()
    body = bytes([PROTOCOL_VERSION + 1, Hello.TYPE_ID, 0, 0, 1, 0x55])   # 1 payload byte
    from firmware_protocol import crc16
    b.fw.receive(cobs.encode(body + crc16(body).to_bytes(2, "little")) + b"\x00", 0.01)
    assert b.take() == [] and b.fw.bad_frames_rx == 1


def test_watchdog_fires_after_more_than_100000_us_exactly(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    b.host(Hello(), 0.0)
    b.host(Servo(0.1, 0.0), 0.000123)
    b.fw.advance(0.100123)                       # exactly 100 000 us later: not yet
    assert not b.fw.watchdog_tripped
    b.fw.advance(0.100124)                       # one microsecond more
    assert b.fw.watchdog_tripped and b.fw.level_active


def test_every_status_restarts_the_period(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    b.host(Hello(), 0.0)
    b.take()
    t, stamped = 0.0301, []
    while t < 0.5:
        b.fw.advance(t)
        b.fw.receive(encode(Servo(0.01, 0.0)), t)    # the first one clears level_active
        stamped += [(m, b.fw.t) for m in b.take() if isinstance(m, Status)]
        t = round(t + 0.0007, 7)
    (hello_status, t0), (event_status, t1) = stamped[:2]
    assert hello_status.level_active and t0 == pytest.approx(0.0301, abs=1e-9)
    assert not event_status.level_active and t1 == pytest.approx(0.0308, abs=1e-9)
    times = [tt for _, tt in stamped[1:]]
    # periodic ones come 100 ms after the previous STATUS (at the driver's next event)
    assert len(times) >= 4
    assert all(0.1 <= t2 - t1 < 0.1 + 0.0008 for t1, t2 in zip(times, times[1:]))


def test_a_reboot_clears_the_counters(cfg):
    b = Bench(cfg)
    b.fw.boot(0.0)
    b.fw.receive(b"\x17\x99garbage\x00" + encode(Servo(0.1, 0.1)), 0.01)
    assert b.fw.bad_frames_rx == 1 and b.fw.commands_rejected == 1
    b.fw.boot(0.5)
    assert b.fw.bad_frames_rx == 0 and b.fw.commands_rejected == 0
    b.take()
    b.host(Hello(), 0.6)
    status = [m for m in b.run(0.7) if isinstance(m, Status)][0]
    assert (status.bad_frames_rx, status.commands_rejected) == (0, 0)
