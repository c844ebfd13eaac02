"""Handshake: HELLO schedule, retry log lines, and the IDENTIFY check."""

from __future__ import annotations

import math

from balancer_daemon.handshake import Handshake, ProtocolMismatch
from firmware_protocol import PROTOCOL_VERSION, SCHEMA_HASH, Identify, encode


def _identify(**kw):
    base = dict(protocol_version=PROTOCOL_VERSION, schema_hash=SCHEMA_HASH, firmware_build=7,
                grid_pitch_m=0.0025, grid_beams_x=41, grid_beams_y=41, servo_angle_max_rad=0.3,
                servo_slew_max_rad_s=5.0, watchdog_s=0.1, scan_rate_hz=200.0)
    base.update(kw)
    return Identify(**base)


def test_hellos_are_due_every_timeout_and_only_powers_of_two_are_logged():
    h = Handshake(0.5)
    assert not h.due(1e9)                     # nothing due before the first HELLO
    logged = [h.hello_sent(0.5 * k) for k in range(9)]
    assert logged == [False, True, False, True, False, False, False, True, False]
    assert not h.due(4.49) and h.due(4.5)
    h.answered()
    assert not h.due(1e9) and h.due_s == math.inf
    h.restart()
    assert h.hello_sent(10.0) is False and h.hellos == 1


def test_identify_of_our_protocol_passes_and_another_is_a_mismatch():
    assert Handshake.mismatch(_identify()) is None
    bad = Handshake.mismatch(_identify(schema_hash=SCHEMA_HASH ^ 1))
    assert isinstance(bad, ProtocolMismatch) and bad.got_schema_hash == SCHEMA_HASH ^ 1
    assert "expected protocol version" in str(bad)


def test_a_dropped_identify_of_another_version_is_a_mismatch():
    frame = bytes([PROTOCOL_VERSION + 1, Identify.TYPE_ID]) + b"\x00" * 8
    m = Handshake.mismatch_in_drop("version", frame)
    assert m is not None and m.got_version == PROTOCOL_VERSION + 1 and m.got_schema_hash is None
    assert Handshake.mismatch_in_drop("crc", frame) is None
    assert Handshake.mismatch_in_drop("version", bytes([9, Identify.TYPE_ID + 1])) is None
    assert encode(_identify())                # the helper builds a valid message
