"""The C firmware core and the Python emulator send the same bytes for the same input.

Both are driven with one seeded random sequence of host bytes (valid, corrupted, foreign,
overlong, chunked anywhere) and clock steps (to the microsecond, onto scan instants, past the
watchdog and the session timeout), with the same simulated ball under the same grid, and
their outgoing byte streams must be equal.  The C core runs through ctypes
(:mod:`balancer_daemon.sim.native_firmware`), built once per session with the host's gcc.
"""

from __future__ import annotations

import random
import shutil

import pytest

from balancer_daemon.sim.firmware import FIRMWARE_BUILD, FirmwareEmulator
from balancer_daemon.sim.ir_grid import IRGrid
from balancer_daemon.sim.rig import SimulatedRig
from firmware_protocol import (Ball, Boot, Heartbeat, Hello, Identify, Level, ResetCause, Servo,
                               Status, crc16, encode)
from cobs import cobs

native_firmware = pytest.importorskip("balancer_daemon.sim.native_firmware")

CASES = 48            # seeds of the fast run (make test); the slow run takes 40 times more
STEPS = 400           # host calls per case


@pytest.fixture(scope="session")
def library(tmp_path_factory):
    if not (shutil.which("gcc") or shutil.which("cc")):
        pytest.skip("no C compiler (gcc or cc) on PATH: the C core cannot be built")
    return native_firmware.build_library(tmp_path_factory.mktemp("fwlib"))


class BallPath:
    """A ball that moves on every scan, sometimes off the grid or off the plate, and scans
    that are sometimes lost: a deterministic function of the scan index."""

    def __init__(self, seed: int):
        self.seed = seed
        self._cache: dict[int, tuple] = {}

    def at(self, t: float) -> tuple[float, float, bool, bool]:
        k = round(t * 1e6) // 1000          # changes every millisecond
        if k not in self._cache:
            r = random.Random(self.seed * 1_000_003 + k)
            x, y = r.uniform(-0.056, 0.056), r.uniform(-0.056, 0.056)
            self._cache[k] = (x, y, r.random() > 0.05, r.random() < 0.05)
        return self._cache[k]


class _Plant:
    x = y = 0.0
    on_plate = True


class FakeRig:
    """What the firmware sees of a rig: the grid, the ball, time; servo commands recorded."""

    def __init__(self, cfg, path: BallPath):
        self.grid = IRGrid(cfg.rig.L, cfg.sensor.pitch_m, cfg.rig.r_ball)
        self.path = path
        self.plant = _Plant()
        self.t = 0.0
        self.commands = 0

    def advance_to(self, t: float) -> None:
        self.t = t
        self.plant.x, self.plant.y, self.plant.on_plate, self._lost = self.path.at(t)

    def scan(self):
        if self._lost:
            return None
        p = self.plant
        return self.grid.scan(p.x, p.y, p.on_plate)

    def command_servos(self, phi_x: float, phi_y: float) -> None:
        self.commands += 1


def _raw_frame(body: bytes) -> bytes:
    return cobs.encode(body + crc16(body).to_bytes(2, "little")) + b"\x00"


def random_bytes(r: random.Random) -> bytes:
    """One piece of what a host (or a noisy line) might send."""
    kind = r.random()
    if kind < 0.25:
        return encode(Servo(r.uniform(-0.5, 0.5), r.uniform(-0.5, 0.5)), seq=r.randrange(65536))
    if kind < 0.32:
        return encode(Hello(), seq=r.randrange(65536))
    if kind < 0.38:
        return encode(Level(), seq=r.randrange(65536))
    if kind < 0.46:
        return encode(Heartbeat(), seq=r.randrange(65536))
    if kind < 0.50:      # firmware -> host types: valid, refused, keep the session alive
        return encode(r.choice([
            Boot(ResetCause.SOFTWARE, 7), Status(True, False, True, 3, 4),
            Ball(5, 0.01, -0.02, True, 12),
            Identify(1, 0x1C8E8F3C, 1, 0.0025, 41, 41, 0.3, 5.0, 0.1, 200.0)]))
    if kind < 0.53:      # a HELLO of another version; sometimes not quite a HELLO
        extra = b"" if r.random() < 0.7 else b"\x55"
        return _raw_frame(bytes([r.choice([0, 2, 255]), 0x81, 0, 0, len(extra)]) + extra)
    if kind < 0.56:      # beyond +-pi/2: a malformed SERVO
        body = bytes([1, 0x82, 0, 0, 8]) + (1_570_797 * r.choice([1, -1])).to_bytes(
            4, "little", signed=True) + bytes(4)
        return _raw_frame(body)
    if kind < 0.72:      # a valid frame with bits flipped or bytes dropped
        frame = bytearray(encode(Servo(r.uniform(-0.3, 0.3), 0.0)) if r.random() < 0.6
                          else encode(Hello()))
        for _ in range(r.randint(1, 3)):
            i = r.randrange(len(frame))
            if r.random() < 0.7:
                frame[i] ^= 1 << r.randrange(8)
            else:
                del frame[i]
        return bytes(frame)
    if kind < 0.84:      # garbage with some zeros
        return bytes(0 if r.random() < 0.1 else r.randrange(1, 256) for _ in range(r.randint(1, 60)))
    if kind < 0.90:      # overlong runs: beyond the firmware's buffer, or beyond any frame
        return bytes(r.randrange(1, 256) for _ in range(r.choice([45, 60, 200, 255, 256, 300, 700])))
    if kind < 0.95:
        return b"\x00" * r.randint(1, 3)
    return b""


def drive(firmware, rig, r: random.Random, steps: int) -> None:
    """The host side: clock steps and byte chunks, in any split, all from ``r``."""
    t_us = 0
    pending = bytearray()
    firmware.boot(0.0)
    for _ in range(steps):
        step = r.random()
        if step < 0.15:
            dt = 0
        elif step < 0.40:
            dt = r.randint(1, 300)
        elif step < 0.55:
            dt = 5000 - t_us % 5000                 # onto the next scan instant
        elif step < 0.90:
            dt = r.randint(300, 20_000)
        elif step < 0.97:
            dt = r.choice([99_999, 100_000, 100_001, 150_000])
        else:
            dt = r.randint(1_000_000, 1_300_000)    # past the session timeout
        t_us += dt
        t = t_us / 1e6
        firmware.advance(t)
        while len(pending) < 64 and r.random() < 0.8:
            pending += random_bytes(r)
        n = r.randint(0, min(len(pending), 96))
        chunk, pending[:n] = bytes(pending[:n]), b""
        firmware.receive(chunk, t)
        if r.random() < 0.004:                      # a reset now and then
            firmware.boot(t, cause=r.choice([ResetCause.POWER_ON, ResetCause.EXTERNAL_PIN]))
    firmware.advance(t_us / 1e6 + 0.3)


def run_both(cfg, library, seed: int, steps: int):
    outs = []
    for make in (lambda rig, send: FirmwareEmulator(cfg, rig, send),
                 lambda rig, send: native_firmware.NativeFirmware(
                     cfg, rig, send, firmware_build=FIRMWARE_BUILD, library=library)):
        wire = bytearray()
        rig = FakeRig(cfg, BallPath(seed))
        fw = make(rig, wire.extend)
        drive(fw, rig, random.Random(seed), steps)
        outs.append((bytes(wire), fw))
    return outs


def _first_difference(a: bytes, b: bytes) -> str:
    i = next((k for k in range(min(len(a), len(b))) if a[k] != b[k]), min(len(a), len(b)))
    return f"first difference at byte {i} of {len(a)}/{len(b)}: {a[max(0, i - 30):i + 30].hex()} vs {b[max(0, i - 30):i + 30].hex()}"


def check_seed(cfg, library, seed: int, steps: int) -> int:
    (py_out, py), (c_out, c) = run_both(cfg, library, seed, steps)
    assert py_out == c_out, f"seed {seed}: " + _first_difference(py_out, c_out)
    assert (py.bad_frames_rx, py.commands_rejected, py.session_open) == \
        (c.bad_frames_rx, c.commands_rejected, c.session_open)
    assert (py.watchdog_tripped, py.level_active) == (c.watchdog_tripped, c.level_active)
    assert c.tx_dropped == 0
    for a, b in zip(py.output, c.output):
        assert a == pytest.approx(b, abs=5e-6)   # floats vs whole micro-radians
    return len(py_out)


@pytest.mark.parametrize("block", range(4))
def test_c_core_and_emulator_send_the_same_bytes(cfg, library, block):
    total = 0
    for seed in range(block * CASES // 4, (block + 1) * CASES // 4):
        total += check_seed(cfg, library, seed, STEPS)
    assert total > 50_000        # the cases really exchange frames (BALL, STATUS, IDENTIFY...)


def test_the_random_input_reaches_every_rule(cfg, library):
    """The input is rich enough to matter: sessions open and time out, the watchdog trips,
    frames are refused and dropped, foreign HELLOs are answered."""
    (py_out, py), _ = run_both(cfg, library, 12345, 1500)
    from firmware_protocol import FrameDecoder
    msgs = FrameDecoder().feed(py_out)
    kinds = {type(m).__name__ for m in msgs}
    assert kinds == {"Boot", "Identify", "Ball", "Status"}
    statuses = [m for m in msgs if isinstance(m, Status)]
    assert any(s.watchdog_tripped for s in statuses) and any(not s.level_active for s in statuses)
    assert any(not m.ball_present for m in msgs if isinstance(m, Ball))
    assert max(s.bad_frames_rx for s in statuses) > 50
    assert max(s.commands_rejected for s in statuses) > 10
    assert sum(isinstance(m, Identify) for m in msgs) > 20


@pytest.mark.slow
def test_c_core_and_emulator_agree_on_many_more_cases(cfg, library):
    for seed in range(1000, 1000 + 40 * CASES):
        check_seed(cfg, library, seed, STEPS)


@pytest.mark.parametrize("kind", ["python", "native"])
def test_a_servo_between_scans_reaches_the_servo_at_the_next_pwm_frame(cfg, library, kind):
    """PROTOCOL.md 7.0: a SERVO that arrives between two scans reaches the servo at the next
    PWM frame edge, not at the next scan (which falls on that edge here, too late for it:
    the command would wait a whole frame more)."""
    rig = SimulatedRig(cfg, 0.0, 0.0, seed=1)
    fw = (FirmwareEmulator(cfg, rig, send=lambda b: None) if kind == "python"
          else native_firmware.NativeFirmware(cfg, rig, send=lambda b: None, library=library))
    frame_s = 1.0 / cfg.servo.pwm_rate_hz              # edges at k frames after boot
    fw.boot(0.0)
    fw.receive(encode(Hello()), 0.0)
    # 3 ms before the first edge (between the scans at 15 and 20 ms), well within the slew
    t_cmd = frame_s - 0.003
    fw.advance(t_cmd)
    fw.receive(encode(Servo(0.010, -0.005)), t_cmd)
    assert (rig.servo_x.target, rig.servo_y.target) == (0.0, 0.0)
    # one call across the scan and the edge, as lock-step advances a firmware (scan to scan)
    fw.advance(frame_s + 0.0005)
    assert rig.servo_x.target == pytest.approx(0.010, abs=1e-6)
    assert rig.servo_y.target == pytest.approx(-0.005, abs=1e-6)
