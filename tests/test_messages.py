"""Message schema: the API others code against, fixed-point rules, refusal of bad values."""

import binascii
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import firmware_protocol as fp
from firmware_protocol import (
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    Ball,
    Boot,
    FrameDecoder,
    Heartbeat,
    Hello,
    Identify,
    Level,
    Message,
    Servo,
    Status,
    encode,
)
from firmware_protocol.messages import MESSAGE_SPECS, SCHEMA_TEXT, _schema_text

QUICK = settings(max_examples=300, derandomize=True, database=None, deadline=None)
ALL_CLASSES = (Boot, Identify, Ball, Status, Hello, Servo, Level, Heartbeat)


def roundtrip(message):
    decoder = FrameDecoder()
    out = decoder.feed(encode(message))
    assert decoder.frames_ok == 1, decoder.dropped
    (decoded,) = out
    return decoded


# --- the API other engineers code against -----------------------------------------------


def test_public_names_importable_from_package():
    for name in ("encode", "FrameDecoder", "PROTOCOL_VERSION", "SCHEMA_HASH", "Boot", "Identify",
                 "Ball", "Status", "Hello", "Servo", "Level", "Heartbeat", "Message"):
        assert hasattr(fp, name), name


@pytest.mark.parametrize("cls", ALL_CLASSES)
def test_every_message_is_frozen_and_ends_with_seq_default_zero(cls):
    fields = dataclasses.fields(cls)
    assert fields[-1].name == "seq" and fields[-1].default == 0
    assert issubclass(cls, Message)
    kwargs = {f.name: 0 for f in fields if f.default is dataclasses.MISSING}
    message = cls(**kwargs)
    with pytest.raises(dataclasses.FrozenInstanceError):
        message.seq = 1


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True))
@QUICK
def test_servo_command_is_the_servo_the_constructor_builds(phx, phy):
    fast, slow = fp.servo_command(phx, phy), Servo(phx, phy)
    assert type(fast) is Servo
    assert (fast.phi_x_rad, fast.phi_y_rad, fast.seq) == (slow.phi_x_rad, slow.phi_y_rad, 0)
    if phx == phx and phy == phy:            # NaN != NaN: equality only without NaN
        assert fast == slow and hash(fast) == hash(slow)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.phi_x_rad = 0.0
    if all(abs(v) <= 1.5 for v in (phx, phy)):
        assert encode(fast, seq=7) == encode(slow, seq=7)


def test_field_names_match_the_agreed_api():
    names = {cls: tuple(f.name for f in dataclasses.fields(cls)) for cls in ALL_CLASSES}
    assert names[Boot] == ("reset_cause", "firmware_build", "seq")
    assert names[Identify] == ("protocol_version", "schema_hash", "firmware_build",
                               "grid_pitch_m", "grid_beams_x", "grid_beams_y",
                               "servo_angle_max_rad", "servo_slew_max_rad_s", "watchdog_s",
                               "scan_rate_hz", "seq")
    assert names[Ball] == ("sensor_time_us", "x_m", "y_m", "ball_present", "beam_count", "seq")
    assert names[Status] == ("watchdog_tripped", "servo_fault", "level_active",
                             "bad_frames_rx", "commands_rejected", "seq")
    assert names[Servo] == ("phi_x_rad", "phi_y_rad", "seq")
    for cls in (Hello, Level, Heartbeat):
        assert names[cls] == ("seq",)
    assert Boot() == Boot(0, 0, 0)


def test_type_ids_unique_and_direction_in_high_bit():
    ids = [spec.type_id for spec in MESSAGE_SPECS]
    assert len(set(ids)) == len(ids)
    for spec in MESSAGE_SPECS:
        assert (spec.type_id >= 0x80) == (spec.direction == fp.HOST_TO_FIRMWARE)
        assert spec.cls.TYPE_ID == spec.type_id


# --- fixed point ------------------------------------------------------------------------


def test_decoded_values_are_exact_multiples_of_the_lsb():
    decoded = roundtrip(Ball(5, 0.0123456789, -0.0000004, True, 2, seq=9))
    assert decoded.x_m == 12346 / 1_000_000  # rounded to the nearest micrometre
    assert decoded.y_m == 0.0  # -0.4 um rounds to 0
    assert decoded.ball_present is True
    servo = roundtrip(Servo(0.25, -0.1234565))
    assert servo.phi_x_rad == 250_000 / 1e6
    assert servo.phi_y_rad == -123_456 / 1e6  # -123456.5 ties to even


def test_rounding_is_to_nearest_ties_to_even():
    # 0.5 um and 1.5 um, exactly representable after scaling
    assert roundtrip(Ball(0, 0.0000005, 0.0000015, True, 0)).x_m == 0.0
    assert roundtrip(Ball(0, 0.0000005, 0.0000015, True, 0)).y_m == 2e-6


@QUICK
@given(st.integers(-1_570_796, 1_570_796), st.integers(-1_570_796, 1_570_796),
       st.integers(0, 0xFFFF))
def test_servo_counts_round_trip_exactly(cx, cy, seq):
    message = Servo(cx / 1e6, cy / 1e6, seq=seq)
    assert roundtrip(message) == message


@QUICK
@given(st.floats(-0.99, 0.99), st.floats(-0.99, 0.99))
def test_ball_position_error_at_most_half_an_lsb(x, y):
    decoded = roundtrip(Ball(0, x, y, True, 1))
    assert abs(decoded.x_m - x) <= 0.5e-6 + 1e-15
    assert abs(decoded.y_m - y) <= 0.5e-6 + 1e-15


def test_numpy_scalars_are_accepted():
    message = Servo(np.float64(0.1), np.float32(-0.05))
    assert roundtrip(message) == Servo(0.1, round(float(np.float32(-0.05)) * 1e6) / 1e6)
    assert roundtrip(Ball(np.uint32(7), 0.0, 0.0, np.bool_(True), np.int64(3))).beam_count == 3


def test_wrapping_fields_take_modulo():
    decoded = roundtrip(Ball(2**32 + 5, 0.0, 0.0, False, 0, seq=65536 + 3))
    assert decoded.sensor_time_us == 5 and decoded.seq == 3
    assert roundtrip(Status(False, False, False, 2**32 + 1, -1)).commands_rejected == 2**32 - 1


# --- refusal ------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_refused(bad):
    with pytest.raises(ValueError, match=r"Servo\.phi_x_rad.*not finite"):
        encode(Servo(bad, 0.0))
    with pytest.raises(ValueError, match=r"Ball\.y_m.*not finite"):
        encode(Ball(0, 0.0, bad, True, 1))


@pytest.mark.parametrize("message, pattern", [
    (Servo(1.6, 0.0), r"Servo\.phi_x_rad=1\.6: outside the wire range \[-1\.570796, 1\.570796\] rad"),
    (Servo(0.0, -1e300), r"Servo\.phi_y_rad.*outside"),
    (Ball(0, 1.0000006, 0.0, True, 1), r"Ball\.x_m.*outside the wire range \[-1, 1\] m"),
    (Ball(0, 0.0, 0.0, True, 256), r"Ball\.beam_count=256: outside \[0, 255\]"),
    (Ball(0, 0.0, 0.0, True, -1), r"Ball\.beam_count"),
    (Boot(reset_cause=300), r"Boot\.reset_cause"),
    (Identify(1, 2**32, 0, 0.0025, 40, 40, 0.5, 5.0, 0.1, 200.0), r"Identify\.schema_hash"),
    (Identify(1, 0, 0, -0.001, 40, 40, 0.5, 5.0, 0.1, 200.0), r"Identify\.grid_pitch_m"),
    (Identify(1, 0, 0, 0.0025, 40, 40, 1.6, 5.0, 0.1, 200.0), r"Identify\.servo_angle_max_rad"),
])
def test_out_of_range_values_are_refused_with_a_clear_message(message, pattern):
    with pytest.raises(ValueError, match=pattern):
        encode(message)


@pytest.mark.parametrize("message", [
    Servo("0.1", 0.0), Servo(None, 0.0), Servo(True, 0.0),
    Ball(1.5, 0.0, 0.0, True, 1), Ball(0, 0.0, 0.0, 2, 1), Ball(0, 0.0, 0.0, 1.0, 1),
    Ball(0, 0.0, 0.0, "yes", 1), Ball(0, 0.0, 0.0, np.array([1, 0]), 1),
    Boot(reset_cause=True), Hello(seq=1.0), Hello(seq="1"),
])
def test_wrong_types_are_refused_with_value_error(message):
    with pytest.raises(ValueError, match="cannot encode"):
        encode(message)


def test_non_message_is_a_type_error():
    with pytest.raises(TypeError):
        encode(object())


# --- schema hash ----------------------------------------------------------------------------


def test_schema_hash_is_crc32_of_the_canonical_text_and_deterministic():
    assert SCHEMA_TEXT == _schema_text()
    assert SCHEMA_HASH == binascii.crc32(SCHEMA_TEXT.encode("ascii"))
    assert 0 <= SCHEMA_HASH < 2**32
    assert f"balancer-wire {PROTOCOL_VERSION}\n" in SCHEMA_TEXT


def test_schema_text_names_every_field_with_format_and_scale():
    for spec in MESSAGE_SPECS:
        line = next(l for l in SCHEMA_TEXT.splitlines() if l.startswith(f"0x{spec.type_id:02X} "))
        for field in spec.fields:
            for attr in field.attrs:
                assert attr in line
    assert "x_m:i:um:/1000000:[-1000000,1000000]" in SCHEMA_TEXT


def test_any_schema_change_changes_the_hash(monkeypatch):
    from firmware_protocol import messages

    ball = messages.SPEC_BY_CLASS[Ball]
    changed = dataclasses.replace(
        ball, fields=ball.fields[:1] + (dataclasses.replace(ball.fields[1], counts_per_unit=100_000),)
        + ball.fields[2:])
    monkeypatch.setattr(messages, "MESSAGE_SPECS",
                        tuple(changed if s is ball else s for s in messages.MESSAGE_SPECS))
    assert binascii.crc32(messages._schema_text().encode()) != SCHEMA_HASH
