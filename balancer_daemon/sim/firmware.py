"""Firmware emulator: the executable reference of the firmware side of PROTOCOL.md.

It owns a :class:`~balancer_daemon.sim.rig.SimulatedRig` (servos, plate, ball, IR grid) and
speaks bytes: :meth:`receive` takes what the host wrote, :meth:`advance` runs the firmware
up to a time and hands every frame it sends to ``send``.  Time is given, never read, so the
same emulator runs in lock-step virtual time and, driven by the real clock, behind a pty.

Behaviour (each rule is PROTOCOL.md's):

* boot: level pose, one BOOT frame, then quiet until a HELLO;
* HELLO: answer IDENTIFY, open a session: a BALL frame per IR scan at the scan rate and a
  STATUS frame periodically and at once on any flag change;
* SERVO: clamp to the servo angle limit, limit the slew, apply; feeds the watchdog;
  a command beyond the wire's sane range is refused and counted;
* servo outputs: slew-limited toward the target from the instant a command arrives; the servo
  reads its pulse width at its PWM frame edges (``k / servo.pwm_rate_hz`` on the firmware
  clock), so the firmware writes each frame's pulse width, the output at that instant,
  PWM_LEAD_US before the frame begins (an event of its own, as a scan is);
* LEVEL: go to the level pose now (slew-limited) and hold it until the next SERVO;
* watchdog: no valid SERVO for ``watchdog_s`` while commanded -> level by itself, report;
* session: no valid frame from the host for SESSION_TIMEOUT_S -> stop streaming;
* bad frames: counted (``bad_frames_rx``), never acted upon.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Callable

from firmware_protocol import (
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    SESSION_TIMEOUT_S,
    Ball,
    Boot,
    FrameDecoder,
    Heartbeat,
    Hello,
    Identify,
    Level,
    ResetCause,
    Servo,
    Status,
    encode,
)

from .wire import LatencyMeter

__all__ = ["FirmwareEmulator", "FIRMWARE_BUILD", "WATCHDOG_S", "STATUS_PERIOD_S", "PWM_LEAD_US"]

#: Build number the emulator reports (IDENTIFY, BOOT).
FIRMWARE_BUILD = 0x51D0_0001
#: Watchdog: levels the plate when no SERVO arrived for this long (PROTOCOL.md default).
WATCHDOG_S = 0.100
#: Periodic STATUS while a session is open.
STATUS_PERIOD_S = 0.100
#: Commands beyond this are nonsense rather than aggressive: refused, not clamped.
SANE_ANGLE_RAD = math.pi / 2
_LEVEL_POSE = (0.0, 0.0)
#: The pulse width of a PWM frame is written this long before the frame begins, us: a frame
#: takes what was written before its edge (a double-buffered compare register), so a value
#: written at the edge itself would wait a whole frame.  bal_fw.h BAL_FW_PWM_LEAD_US.
PWM_LEAD_US = 1
# The firmware's clock counts whole microseconds (PROTOCOL.md 7.0): every time the emulator
# is given is rounded to one, and every timing rule compares integer microseconds, so the
# emulator and a C firmware fed the same times take the same decisions to the microsecond.
_WATCHDOG_US = round(WATCHDOG_S * 1e6)
_STATUS_PERIOD_US = round(STATUS_PERIOD_S * 1e6)
_SESSION_TIMEOUT_US = round(SESSION_TIMEOUT_S * 1e6)


def _us(t: float) -> int:
    """Seconds -> whole microseconds of the firmware clock."""
    return round(t * 1e6)


def _on_us_grid(t: float) -> float:
    """``t`` rounded to the firmware clock's microsecond, as seconds."""
    return round(t * 1e6) / 1e6


class FirmwareEmulator:
    """The rig's microcontroller, emulated.

    Parameters
    ----------
    cfg : Config
        ``sensor`` (scan rate, latency), ``servo`` (limits) and ``rig`` sections are used.
    rig : SimulatedRig
        The simulated hardware the firmware drives and reads.
    send : callable(bytes)
        Where frames go (a pty master, a loopback cable end).
    """

    def __init__(self, cfg, rig, send: Callable[[bytes], None]):
        self.cfg = cfg
        self.rig = rig
        self.send = send
        self.scan_period_us = round(1e6 / cfg.sensor.scan_rate_hz)  # whole us (7.0)
        self.scan_period_s = self.scan_period_us / 1e6
        self.pwm_period_us = round(1e6 / cfg.servo.pwm_rate_hz)      # whole us (7.0)
        self.latency_scans = cfg.sensor.latency_scans
        self.angle_max_rad = cfg.servo.angle_max_rad
        self.slew_max_rad_s = cfg.servo.slew_max_rad_s
        self.decoder = FrameDecoder(on_drop=self._on_drop)
        self.seq = 0
        self.commands_rejected = 0
        self.frames_sent = 0
        self.t = 0.0
        #: BALL sent -> command arrived, as the rig sees it (survives reboots)
        self.latency = LatencyMeter()
        self._last_command_t = -math.inf
        self._booted = False
        self.boot_time = 0.0
        # host messages by type; any other type (a firmware->host one) is refused
        self._handlers: dict[type, Callable[[object, float], None]] = {
            Hello: self._hello, Servo: self._servo, Level: self._level,
            Heartbeat: self._heartbeat}
        self._reset_state()

    # ------------------------------------------------------------------ lifecycle
    def _reset_state(self) -> None:
        self.session_open = False
        self.last_host_frame_t = -math.inf
        self.last_servo_t = -math.inf
        self.armed = False               # a SERVO has been received: the watchdog watches
        self.watchdog_tripped = False
        self.level_active = True         # boot pose is level
        self.servo_fault = False
        self.target = [0.0, 0.0]         # what the host asked for (clamped)
        self.output = [0.0, 0.0]         # what the firmware gives the servos (slew-limited)
        self._last_output_t = self.t
        self._scans: deque = deque()
        self._next_scan_t = (_us(self.t) + self.scan_period_us) / 1e6
        self._next_status_t = math.inf
        # PWM frames begin at k * pwm period after the reset (the timer restarts with the MCU)
        self._next_pwm_t = (_us(self.t) + self.pwm_period_us - PWM_LEAD_US) / 1e6
        self._last_flags = None

    def boot(self, t: float, cause: int = ResetCause.POWER_ON) -> None:
        """Reset: level pose, forget the session and the counters, send BOOT."""
        self.t = max(self.t, _on_us_grid(t))
        self.boot_time = self.t
        self.decoder = FrameDecoder(on_drop=self._on_drop)  # counts are "since boot"
        self.commands_rejected = 0
        self._reset_state()
        self.rig.command_servos(0.0, 0.0)
        self._booted = True
        self.seq = 0
        self.send(b"\x00")  # ends whatever partial frame the host holds (7.1)
        self._send(Boot(reset_cause=cause, firmware_build=FIRMWARE_BUILD))

    def _send(self, msg) -> None:
        if msg.__class__ is Ball:
            self.latency.ball_sent(self.t, self.t - self._last_command_t <= WATCHDOG_S)
        self.send(encode(msg, seq=self.seq))
        self.seq = (self.seq + 1) & 0xFFFF
        self.frames_sent += 1

    @property
    def bad_frames_rx(self) -> int:
        return self.decoder.dropped_total

    # ------------------------------------------------------------------ host -> firmware
    def receive(self, data: bytes, t: float) -> None:
        """Bytes from the host arrived at time ``t`` (call :meth:`advance` to ``t`` first)."""
        if not data:
            return
        t = _on_us_grid(t)
        for msg in self.decoder.feed(data):
            self._handle(msg, t)

    def _handle(self, msg, t: float) -> None:
        self.last_host_frame_t = t
        self._handlers.get(type(msg), self._refuse)(msg, t)

    def _refuse(self, msg, t: float) -> None:
        self.commands_rejected += 1  # a firmware->host type sent to us: refuse (7.5)

    def _hello(self, msg: Hello, t: float) -> None:
        self._send(self._identify())
        if not self.session_open:
            self.session_open = True
            self._next_scan_t = self._first_scan_after(t)
        self._next_status_t = t  # STATUS right after IDENTIFY (7.3)

    def _level(self, msg: Level, t: float) -> None:
        self._command_arrived(t)
        self._update_output(t)
        self.level_active = True
        self.armed = False    # LEVEL disarms the watchdog (7.6)

    def _heartbeat(self, msg: Heartbeat, t: float) -> None:
        pass  # keeps the session alive only (last_host_frame_t above), not the watchdog

    def _command_arrived(self, t: float) -> None:
        self.latency.command_arrived(t)
        self._last_command_t = t

    def _on_drop(self, reason: str, frame: bytes) -> None:
        # HELLO is frozen across versions: answer one of another version with our own
        # IDENTIFY so a mismatched host can say what it found (7.3); act on nothing else.
        # Only a HELLO's exact shape qualifies: 7 raw bytes, type 0x81, length 0 (2.4).
        if reason == "version" and len(frame) == 7 and frame[1] == Hello.TYPE_ID and not frame[4]:
            self._send(self._identify())

    def _servo(self, msg: Servo, t: float) -> None:
        self._command_arrived(t)
        phis = (msg.phi_x_rad, msg.phi_y_rad)
        if not self.session_open or not all(math.isfinite(p) and abs(p) <= SANE_ANGLE_RAD
                                            for p in phis):
            self.commands_rejected += 1   # refused: nothing changes, watchdog not fed (7.4)
            return
        self._update_output(t)            # outputs so far moved toward the old target
        lim = self.angle_max_rad
        self.target = [max(-lim, min(lim, p)) for p in phis]
        self.last_servo_t = t
        self.armed = True
        self.level_active = False
        self.watchdog_tripped = False
        # from here the outputs move toward the new target; the servo reads them at the next
        # PWM event (advance)

    def _identify(self) -> Identify:
        grid = self.rig.grid
        return Identify(protocol_version=PROTOCOL_VERSION, schema_hash=SCHEMA_HASH,
                        firmware_build=FIRMWARE_BUILD, grid_pitch_m=self.cfg.sensor.pitch_m,
                        grid_beams_x=grid.beams_x, grid_beams_y=grid.beams_y,
                        servo_angle_max_rad=round(self.angle_max_rad, 6),
                        servo_slew_max_rad_s=self.slew_max_rad_s, watchdog_s=WATCHDOG_S,
                        scan_rate_hz=self.cfg.sensor.scan_rate_hz)

    # ------------------------------------------------------------------ time
    def _first_scan_after(self, t: float) -> float:
        boot_us, p = _us(self.boot_time), self.scan_period_us
        k = (_us(t) - boot_us) // p + 1
        return (boot_us + k * p) / 1e6

    def _update_output(self, t: float) -> None:
        """Move the servo outputs toward the target, at most slew_max * elapsed."""
        last = self._last_output_t
        if t <= last:
            return
        self._last_output_t = t
        goal = _LEVEL_POSE if self.level_active else self.target
        out = self.output
        if goal[0] == out[0] and goal[1] == out[1]:
            return  # nothing to move (the common case between commands)
        step = self.slew_max_rad_s * (t - last)
        for i in (0, 1):
            out[i] += max(-step, min(step, goal[i] - out[i]))
        self.rig.command_servos(out[0], out[1])

    @property
    def next_event_s(self) -> float:
        """When the firmware next does something of its own (a scan, a STATUS, a PWM frame's
        pulse width), s."""
        return min(self._next_scan_t, self._next_status_t, self._next_pwm_t)

    def advance(self, t: float) -> None:
        """Run the firmware (scans, watchdog, session, STATUS, PWM frames) and the rig up to
        time ``t``."""
        if not self._booted:
            self.boot(self.t)
        t = _on_us_grid(t)
        while True:
            t_event = min(self._next_scan_t, self._next_status_t, self._next_pwm_t, t)
            self.rig.advance_to(t_event)
            self.t = t_event
            # the output now: at a PWM event, the pulse width the servo reads at the next edge
            self._update_output(t_event)
            if t_event == self._next_pwm_t:
                self._next_pwm_t = (_us(t_event) + self.pwm_period_us) / 1e6
            self._check_timeouts(t_event)
            if t_event == self._next_scan_t:
                self._scan(t_event)
            if t_event == self._next_status_t:
                self._status(t_event)
            if t_event >= t:
                break

    def _check_timeouts(self, t: float) -> None:
        if self.armed and _us(t) - _us(self.last_servo_t) > _WATCHDOG_US:
            self._update_output(t)
            self.watchdog_tripped = True  # level by itself, report, disarm (7.6)
            self.level_active = True
            self.armed = False
        if self.session_open and _us(t) - _us(self.last_host_frame_t) > _SESSION_TIMEOUT_US:
            self.session_open = False
            self._next_status_t = math.inf
        if self.session_open:
            flags = (self.watchdog_tripped, self.servo_fault, self.level_active)
            if flags != self._last_flags:
                self._next_status_t = t  # at once on any flag change

    def _scan(self, t: float) -> None:
        self._next_scan_t = (_us(t) + self.scan_period_us) / 1e6
        reading = self.rig.scan()
        self._scans.append((t, reading))
        while len(self._scans) > self.latency_scans:
            t_scan, r = self._scans.popleft()
            if r is None or not self.session_open:
                continue  # a lost scan (dropout) sends nothing
            x, y, present, beams = r
            us = int(round((t_scan - self.boot_time) * 1e6)) & 0xFFFF_FFFF
            self._send(Ball(sensor_time_us=us, x_m=x, y_m=y, ball_present=present,
                            beam_count=min(beams, 255)))

    def _status(self, t: float) -> None:
        flags = (self.watchdog_tripped, self.servo_fault, self.level_active)
        self._last_flags = flags
        self._next_status_t = (_us(t) + _STATUS_PERIOD_US) / 1e6
        self._send(Status(watchdog_tripped=flags[0], servo_fault=flags[1], level_active=flags[2],
                          bad_frames_rx=self.bad_frames_rx, commands_rejected=self.commands_rejected))
