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
"""

from __future__ import annotations

import random

from ..model import RigParams
from .ir_grid import IRGrid
from .plant import Plant
from .servo import Servo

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
        self.servo_x = Servo.from_config(cfg.servo)
        self.servo_y = Servo.from_config(cfg.servo)
        self.plant = Plant(self.params, x0, y0, vx0, vy0)
        self.grid = IRGrid.from_config(cfg, random.Random(self.seed))
        self.t = 0.0
        self._n = 0                      # steps taken; the plant is at n / rate
        # servo input (phi_x, phi_y, phidot_x, phidot_y) at the plant's time, rates after it
        self._u = (self.servo_x.phi, self.servo_y.phi, 0.0, 0.0)
        self.ball_lifted = False         # a hand holds the ball off the plate (a fault)
        self._stalled = {"x": False, "y": False}

    # ------------------------------------------------------------------ inputs

    def command_servos(self, phi_x: float, phi_y: float) -> None:
        """The firmware's servo command (rad); each servo latches it at its next PWM edge.
        A stalled servo ignores it."""
        if not self._stalled["x"]:
            self.servo_x.command(phi_x, self.t)
        if not self._stalled["y"]:
            self.servo_y.command(phi_y, self.t)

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
            pmx, rmx = sx.advance_mid(t1)
            pmy, rmy = sy.advance_mid(t1)
            phx, phy = sx.phi, sy.phi
            # the step ends with the rates before a PWM edge on t1, the next starts after it
            step(h, ua, (pmx, pmy, rmx, rmy), (phx, phy, sx.phidot_before, sy.phidot_before))
            ua = (phx, phy, sx.phidot, sy.phidot)
        self._n = n
        self._u = ua
        self.t = t_s

    def _split_step(self, t0: float, t1: float, ua: tuple) -> tuple:
        """The step ``[t0, t1]`` in pieces that end where a servo's rate jumps or bends
        (a PWM edge inside the step, the end of a slew segment): RK4 needs a smooth input
        inside each piece.  Returns the input at ``t1``."""
        sx, sy, step = self.servo_x, self.servo_y, self._plant_step()
        ta = t0
        while ta < t1:
            kink = min(sx.next_kink, sy.next_kink)
            tb = kink if kink < t1 else t1
            pmx, rmx = sx.advance_mid(tb)
            pmy, rmy = sy.advance_mid(tb)
            um = (pmx, pmy, rmx, rmy)
            phx, phy = sx.phi, sy.phi
            step(tb - ta, ua, um, (phx, phy, sx.phidot_before, sy.phidot_before))
            ua = (phx, phy, sx.phidot, sy.phidot)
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
        """``(x, y, vx, vy, phi_x, phi_y)`` now: ball (m, m/s, plate frame) and servo angles."""
        p = self.plant
        vx, vy = p.velocity
        return (p.x, p.y, vx, vy, self._u[0], self._u[1])

    @property
    def on_plate(self) -> bool:
        return self.plant.on_plate

    @property
    def fell_off_at(self) -> float | None:
        return self.plant.fell_off_at
