"""The simulated hardware: two servos, the ball on the plate, and the IR grid.

Time
----
:class:`SimulatedRig` advances the servos and the plant together in fixed plant steps of
``1 / cfg.sim.plant_rate_hz``.  Step ``n`` ends at the absolute time ``n / plant_rate_hz``
(no accumulated rounding); :meth:`SimulatedRig.advance_to` takes every step that ends at or
before the requested time (to within a millionth of a step) and keeps the remainder for the
next call, so the grid of steps never moves.  Between steps the ball state (and
:attr:`SimulatedRig.truth`, :meth:`SimulatedRig.scan`) stays at the last step, so the plant
rate should be a multiple of ``controller.rate_hz`` (and of ``servo.pwm_rate_hz``, so the
PWM edges fall on step boundaries): 400 Hz is, see below.

A servo command given between two steps is written with its time (``Servo.command(phi,
at_s)``), so a PWM edge that came before it (but after the last step) does not take it.

Servo input of the plant
------------------------
In every step the servos are sampled exactly at the RK4 stage times, angles *and* rates
(:meth:`Servo.advance_mid`), and the plant integrates with that input
(:meth:`Plant.step_sampled`); a step in which a servo's rate jumps or bends (a PWM edge
off the step grid, the end of a slew segment: :attr:`Servo.next_kink`) is split there into
pieces, each smooth.  RK4 then keeps its fourth order.  ``benchmarks/bench_sim.py`` measures
it: over 2 s of closed-loop-like commands the ball position differs from a 10 kHz run by at
most ~6 um at 200 Hz, ~1 um at 400 Hz and ~0.004 um at 1 kHz; feeding the plant angles
linear in time over each step instead (:meth:`Plant.step`) costs 17-140 um at 400 Hz.

The firmware emulator owns the timing of the sensor (scan rate, latency): :meth:`scan`
just reads the grid at the ball's current true position.

How this rig differs from a perfect one (the ``servo`` and ``sensor`` keys of the config it
is built from, which need not be the daemon's): each servo has its own lag
(``servo.time_constant_s`` may be ``[x, y]``); a command reaches the servo
``servo.dead_time_s`` after the firmware wrote it; the gear play ``servo.backlash_rad`` sits
between servo and plate (:class:`~.servo.Backlash`); the plate is level at the servo angles
``servo.zero_offset_rad``, so the plant sees ``servo angle - offset``; and the grid reports
its axes as ``sensor.axes`` says, with ``sensor.outlier_prob`` spurious readings.
"""

from __future__ import annotations

import random

from ..model import RigParams, per_axis
from .ir_grid import IRGrid
from .plant import Plant
from .servo import Backlash, Servo

__all__ = ["SimulatedRig"]


def _hold_still(h, ua, um, ub) -> None:
    """The plant step of a ball that is not on the plate."""


class SimulatedRig:
    """Two servos + plant + IR grid in lock-step fixed plant steps.

    Parameters
    ----------
    cfg : Config
        Uses ``rig``, ``friction``, ``servo``, ``sensor`` and ``sim``.
    x0, y0 : float
        Initial ball position from the plate centre, m.
    vx0, vy0 : float
        Initial ball velocity relative to the (level, still) plate, m/s.
    seed : int, optional
        Seed of the grid's noise and dropouts; ``cfg.sim.seed`` by default.

    Attributes
    ----------
    t : float
        Current simulation time, s (starts at 0).
    params : RigParams
    servo_x, servo_y : Servo
    backlash_x, backlash_y : Backlash or None
        The gear play of each axis (None without play).
    zero_offset : tuple of 2 floats
        Servo angles at which the plate is level, rad.
    dead_time_s : float
        Delay from a firmware command to the servo's duty register, s.
    plant : Plant
    grid : IRGrid
    """

    def __init__(self, cfg, x0: float = 0.0, y0: float = 0.0, vx0: float = 0.0, vy0: float = 0.0,
                 seed: int | None = None):
        self.cfg = cfg
        self.params = RigParams.from_config(cfg)
        self.rate_hz = float(cfg.sim.plant_rate_hz)
        self.h = 1.0 / self.rate_hz
        self.seed = cfg.sim.seed if seed is None else int(seed)
        sc = cfg.servo
        self.servo_x = Servo.from_config(sc, axis=0)
        self.servo_y = Servo.from_config(sc, axis=1)
        self.zero_offset = per_axis(sc.zero_offset_rad)
        self.dead_time_s = float(sc.dead_time_s)
        self.backlash_x = Backlash(sc.backlash_rad) if sc.backlash_rad > 0.0 else None
        self.backlash_y = Backlash(sc.backlash_rad) if sc.backlash_rad > 0.0 else None
        self.plant = Plant(self.params, x0, y0, vx0, vy0)
        self.grid = IRGrid.from_config(cfg, random.Random(self.seed))
        self.t = 0.0
        self._n = 0                      # steps taken; the plant is at n / rate
        # plant input (phi_x, phi_y, phidot_x, phidot_y) at the plant's time, rates after it:
        # the plate's angles as servo angles from level (after the play, minus the offset)
        self._u = (self.servo_x.phi - self.zero_offset[0], self.servo_y.phi - self.zero_offset[1],
                   0.0, 0.0)
        self.ball_lifted = False         # a hand holds the ball off the plate (a fault)
        self._stalled = {"x": False, "y": False}

    # ------------------------------------------------------------------ inputs

    def command_servos(self, phi_x: float, phi_y: float) -> None:
        """The firmware's servo command (rad); it reaches the servos ``dead_time_s`` later and
        each latches it at its next PWM edge after that.  A stalled servo ignores it."""
        at = self.t + self.dead_time_s
        if not self._stalled["x"]:
            self.servo_x.command(phi_x, at)
        if not self._stalled["y"]:
            self.servo_y.command(phi_y, at)

    def stall_servo(self, axis: str, stalled: bool) -> None:
        """Jam servo ``axis`` (``"x"``/``"y"``) at its present angle, or free it (a fault)."""
        servo = self.servo_x if axis == "x" else self.servo_y
        if stalled and not self._stalled[axis]:
            servo.command(servo.phi, self.t)
        self._stalled[axis] = bool(stalled)

    def lift_ball(self) -> None:
        """A hand takes the ball off the plate: the grid sees nothing, the ball stays put."""
        self.ball_lifted = True

    def put_ball(self, x: float, y: float) -> None:
        """The hand puts the ball back at ``(x, y)`` (m), at rest relative to the plate."""
        plant = Plant(self.params, x, y)
        plant.t = self.plant.t
        self.plant = plant
        self.ball_lifted = False

    def kick(self, dvx: float, dvy: float) -> None:
        """Instantaneous change of the ball's velocity relative to the plate, m/s."""
        self.plant.kick(dvx, dvy)

    # ------------------------------------------------------------------ time

    def advance_to(self, t_s: float) -> None:
        """Integrate servos and plant in fixed steps up to the absolute time ``t_s`` (s)."""
        if t_s < self.t:
            raise ValueError(f"rig time cannot go back: at {self.t!r}, asked for {t_s!r}")
        rate, h = self.rate_hz, self.h
        sx, sy, step = self.servo_x, self.servo_y, self._plant_step()
        n = self._n
        ua = self._u
        # steps ending at or before t_s (a millionth of a step of slack absorbs rounding)
        n_end = int(t_s * rate + 1e-6)
        while n < n_end:
            t0 = n / rate
            n += 1
            t1 = n / rate
            if sx.next_kink < t1 or sy.next_kink < t1:
                ua = self._split_step(t0, t1, ua)
                continue
            um = self._mid(t1)
            ub, ua_next = self._end()
            # the step ends with the rates before a PWM edge on t1, the next starts after it
            step(h, ua, um, ub)
            ua = ua_next
        self._n = n
        self._u = ua
        self.t = t_s

    def _mid(self, tb: float) -> tuple:
        """Advance both servos to ``tb``; the plant input at the midpoint of the way."""
        pmx, rmx = self.servo_x.advance_mid(tb)
        pmy, rmy = self.servo_y.advance_mid(tb)
        ox, oy = self.zero_offset
        bx, by = self.backlash_x, self.backlash_y
        if bx is not None:
            pmx, rmx = bx.follow(pmx), bx.rate(rmx)
            pmy, rmy = by.follow(pmy), by.rate(rmy)
        return (pmx - ox, pmy - oy, rmx, rmy)

    def _end(self) -> tuple[tuple, tuple]:
        """The plant input where the servos now are: with the rates just before (the step's
        end) and just after (the next step's start) a PWM edge at this instant."""
        sx, sy = self.servo_x, self.servo_y
        ox, oy = self.zero_offset
        bx, by = self.backlash_x, self.backlash_y
        if bx is None:
            phx, phy = sx.phi - ox, sy.phi - oy
            return ((phx, phy, sx.phidot_before, sy.phidot_before),
                    (phx, phy, sx.phidot, sy.phidot))
        phx, phy = bx.follow(sx.phi) - ox, by.follow(sy.phi) - oy
        return ((phx, phy, bx.rate(sx.phidot_before), by.rate(sy.phidot_before)),
                (phx, phy, bx.rate(sx.phidot), by.rate(sy.phidot)))

    def _split_step(self, t0: float, t1: float, ua: tuple) -> tuple:
        """The step ``[t0, t1]`` in pieces that end where a servo's rate jumps or bends
        (a PWM edge inside the step, the end of a slew segment): RK4 needs a smooth input
        inside each piece.  Returns the input at ``t1``."""
        sx, sy, step = self.servo_x, self.servo_y, self._plant_step()
        ta = t0
        while ta < t1:
            kink = min(sx.next_kink, sy.next_kink)
            tb = kink if kink < t1 else t1
            um = self._mid(tb)
            ub, ua_next = self._end()
            step(tb - ta, ua, um, ub)
            ua = ua_next
            ta = tb
        return ua

    def _plant_step(self):
        # a lifted ball is in the hand: the servos move, the ball does not
        return self.plant.step_sampled if not self.ball_lifted else _hold_still

    # ------------------------------------------------------------------ outputs

    def scan(self) -> tuple[float, float, bool, int] | None:
        """One IR grid scan of the ball where it truly is now (see :class:`IRGrid`)."""
        p = self.plant
        return self.grid.scan(p.x, p.y, p.on_plate and not self.ball_lifted)

    @property
    def truth(self) -> tuple[float, float, float, float, float, float]:
        """``(x, y, vx, vy, phi_x, phi_y)`` now: ball (m, m/s, plate frame) and the plate's
        angles as servo angles from level (rad: after the play, minus the zero offset)."""
        p = self.plant
        vx, vy = p.velocity
        return (p.x, p.y, vx, vy, self._u[0], self._u[1])

    @property
    def on_plate(self) -> bool:
        return self.plant.on_plate

    @property
    def fell_off_at(self) -> float | None:
        return self.plant.fell_off_at
