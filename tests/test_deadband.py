"""Servo deadband compensation: the target the servo takes stays centred on the wanted angle."""

import math

from balancer_daemon.deadband import STEP_MARGIN, DeadbandCompensator

DB = 0.002
STEP = DB * (1.0 + STEP_MARGIN)


class DeadbandServo:
    """The deadband rule of sim/servo.py: a command moves the target only if at least DB away."""

    def __init__(self, target=0.0):
        self.target = target

    def take(self, cmd):
        if abs(cmd - self.target) >= DB:
            self.target = cmd
        return self.target


def test_first_command_passes_and_a_big_change_is_sent_as_it_is():
    c = DeadbandCompensator(DB)
    assert c.command(0.01, -0.02, 0.25) == (0.01, -0.02)
    assert c.command(0.013, -0.02, 0.25) == (0.013, -0.02)
    assert (c.tx, c.ty) == (0.013, -0.02)


def test_a_change_between_half_and_one_deadband_steps_just_beyond_it():
    c = DeadbandCompensator(DB)
    c.command(0.0, 0.0, 0.25)
    assert c.command(0.0012, -0.0011, 0.25) == (STEP, -STEP)
    # then it holds until the wanted angle is half a deadband from the new target
    assert c.command(0.0015, -0.0015, 0.25) == (STEP, -STEP)
    assert c.command(STEP + 0.0004, -STEP - 0.0004, 0.25) == (STEP, -STEP)


def test_below_half_a_deadband_the_target_is_kept():
    c = DeadbandCompensator(DB)
    c.command(0.0, 0.0, 0.25)
    assert c.command(0.0009, -0.0009, 0.25) == (0.0, 0.0)


def test_a_slow_ramp_is_followed_centred_not_trailing():
    # phi = 0.04 rad/s * t, one command per 5 ms: the plain servo trails by db/2 on average,
    # the compensated one by ~0, never more than STEP - db/2 off
    c, plain, comp = DeadbandCompensator(DB), DeadbandServo(), DeadbandServo()
    err_plain, err_comp = [], []
    for k in range(1000):
        phi = 0.04 * k * 0.005
        err_plain.append(phi - plain.take(phi))
        err_comp.append(phi - comp.take(c.command(phi, 0.0, 0.25)[0]))
    assert abs(sum(err_plain) / len(err_plain) - DB / 2) < 1e-4
    assert abs(sum(err_comp) / len(err_comp)) < 1.5e-4
    assert max(abs(e) for e in err_comp) <= STEP - DB / 2 + 1e-12


def test_the_angle_limit_holds_and_off_only_follows():
    c = DeadbandCompensator(DB)
    c.command(0.249, 0.0, 0.25)
    assert c.command(0.2502, 0.0, 0.25)[0] == 0.25          # 0.249 + STEP clamped
    c = DeadbandCompensator(DB)
    assert c.command(0.0, 0.0, 0.25, on=False) == (0.0, 0.0)
    assert c.command(0.0015, 0.0025, 0.25, on=False) == (0.0015, 0.0025)
    assert (c.tx, c.ty) == (0.0, 0.0025)                    # only the big change moved
    assert DeadbandCompensator(0.0).command(0.1, 0.2, 0.25) == (0.1, 0.2)
    c.reset()
    assert math.isnan(c.tx)


def test_follow_tracks_the_targets_like_command_off():
    # the loop's tick at rest: the same beliefs as command(..., on=False), nothing returned
    seq = [(0.0, 0.0), (0.0015, 0.0025), (0.0031, 0.0026), (-0.001, math.nan), (-0.0005, 0.0)]
    a, b = DeadbandCompensator(DB), DeadbandCompensator(DB)
    for px, py in seq:
        a.command(px, py, 0.25, on=False)
        assert b.follow(px, py) is None
        assert (repr(a.tx), repr(a.ty)) == (repr(b.tx), repr(b.ty))
    b.reset()
    b.follow(0.0012, -0.0011)              # unknown targets: the first commands become them
    assert (b.tx, b.ty) == (0.0012, -0.0011)
