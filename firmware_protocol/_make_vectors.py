"""Regenerate firmware_protocol/vectors.json from the codec: ``python -m firmware_protocol._make_vectors``.

The vectors are golden: tests check the codec against the committed file in both directions,
so regenerating is a deliberate act after a reviewed schema change (and a protocol version or
schema-hash bump), never a way to make a failing test pass.
"""

from __future__ import annotations

import json
import math
import pathlib
import sys

from cobs import cobs

from firmware_protocol import (
    CRC_CHECK_INPUT,
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    Ball,
    Boot,
    Heartbeat,
    Hello,
    Identify,
    Level,
    ResetCause,
    Servo,
    Status,
    crc16,
    encode,
    encode_raw,
)
from firmware_protocol.messages import SPEC_BY_CLASS, Flags

VECTORS_PATH = pathlib.Path(__file__).with_name("vectors.json")

REFERENCE_IDENTIFY = Identify(
    protocol_version=PROTOCOL_VERSION,
    schema_hash=SCHEMA_HASH,
    firmware_build=0x00010203,
    grid_pitch_m=0.0025,
    grid_beams_x=40,
    grid_beams_y=40,
    servo_angle_max_rad=0.6,
    servo_slew_max_rad_s=6.0,
    watchdog_s=0.1,
    scan_rate_hz=200.0,
    seq=0,
)

VALID = [
    ("boot_power_on", Boot(reset_cause=ResetCause.POWER_ON, firmware_build=0x00010203, seq=0)),
    ("boot_dtr_reset", Boot(reset_cause=ResetCause.EXTERNAL_PIN, firmware_build=0xDEADBEEF, seq=0)),
    ("identify_reference_rig", REFERENCE_IDENTIFY),
    ("ball_present", Ball(sensor_time_us=1_234_567, x_m=0.012345, y_m=-0.0005,
                          ball_present=True, beam_count=3, seq=42)),
    ("ball_absent", Ball(sensor_time_us=1_239_567, x_m=0.0, y_m=0.0,
                         ball_present=False, beam_count=0, seq=43)),
    ("ball_clock_and_seq_wrap", Ball(sensor_time_us=0xFFFF_FFFF, x_m=-0.049999, y_m=0.05,
                                     ball_present=True, beam_count=255, seq=0xFFFF)),
    ("status_level_idle", Status(watchdog_tripped=False, servo_fault=False, level_active=True,
                                 bad_frames_rx=0, commands_rejected=0, seq=1)),
    ("status_watchdog_tripped", Status(watchdog_tripped=True, servo_fault=False,
                                       level_active=True, bad_frames_rx=17,
                                       commands_rejected=0x1_0000, seq=2)),
    ("status_servo_fault", Status(watchdog_tripped=False, servo_fault=True, level_active=False,
                                  bad_frames_rx=0xFFFF_FFFF, commands_rejected=1, seq=3)),
    ("hello", Hello(seq=0)),
    ("servo", Servo(phi_x_rad=0.1, phi_y_rad=-0.05, seq=0x0102)),
    ("servo_zero", Servo(phi_x_rad=0.0, phi_y_rad=0.0, seq=0)),
    ("servo_extremes", Servo(phi_x_rad=-1.570796, phi_y_rad=1.570796, seq=0xFFFF)),
    ("level", Level(seq=7)),
    ("heartbeat", Heartbeat(seq=0x1234)),
]


def _frame_from_raw(raw: bytes) -> bytes:
    return cobs.encode(raw) + b"\x00"


def _with_crc(body: bytes) -> bytes:
    return body + crc16(body).to_bytes(2, "little")


def _invalid() -> list[dict]:
    """Frames a receiver must drop, each with the reason our decoder counts it under."""
    servo_raw = encode_raw(Servo(0.1, -0.05, seq=0x0102))
    ball_raw = encode_raw(Ball(1_234_567, 0.012345, -0.0005, True, 3, seq=42))
    bad_crc = bytearray(servo_raw)
    bad_crc[-1] ^= 0x01
    flipped_payload = bytearray(servo_raw)
    flipped_payload[6] ^= 0x10
    reserved_flag = bytearray(ball_raw[:-2])
    reserved_flag[5 + 12] |= 0x80  # BALL flags byte, bit 7 reserved
    too_far = bytearray(servo_raw[:-2])
    too_far[5:9] = (1_570_797).to_bytes(4, "little", signed=True)
    return [
        dict(name="crc_wrong", reason="crc", frame_hex=_frame_from_raw(bytes(bad_crc)).hex(),
             note="SERVO frame with the CRC's high byte changed"),
        dict(name="payload_bit_flip", reason="crc",
             frame_hex=_frame_from_raw(bytes(flipped_payload)).hex(),
             note="SERVO frame with one payload bit flipped after the CRC was computed"),
        dict(name="other_protocol_version", reason="version",
             frame_hex=_frame_from_raw(_with_crc(bytes([2, 0x81, 0, 0, 0]))).hex(),
             note="HELLO with header version 2 and a correct CRC (firmware still answers it)"),
        dict(name="unknown_type", reason="unknown_type",
             frame_hex=_frame_from_raw(_with_crc(bytes([PROTOCOL_VERSION, 0x7F, 0, 0, 0]))).hex(),
             note="type 0x7F is not assigned"),
        dict(name="length_field_wrong", reason="length",
             frame_hex=_frame_from_raw(_with_crc(bytes([PROTOCOL_VERSION, 0x82, 0, 0, 7])
                                                 + servo_raw[5:12])).hex(),
             note="SERVO declaring and carrying 7 payload bytes instead of 8"),
        dict(name="too_short", reason="length", frame_hex=_frame_from_raw(b"\x01\x81\x00").hex(),
             note="shorter than header plus CRC"),
        dict(name="reserved_flag_bit", reason="malformed",
             frame_hex=_frame_from_raw(_with_crc(bytes(reserved_flag))).hex(),
             note="BALL with reserved flag bit 7 set, CRC correct"),
        dict(name="angle_out_of_range", reason="malformed",
             frame_hex=_frame_from_raw(_with_crc(bytes(too_far))).hex(),
             note="SERVO phi_x = 1570797 urad, one count beyond the valid range"),
        dict(name="bad_cobs", reason="cobs", frame_hex="0511223300",
             note="COBS code 0x05 promises 4 bytes but 3 follow"),
        dict(name="oversize", reason="oversize", frame_hex="01" * 256 + "00",
             note="256 encoded bytes before the delimiter: longer than any frame (255)"),
        dict(name="final_block_extra_code", reason="oversize",
             frame_hex="ff" + "11" * 254 + "01" + "00",
             note="254 non-zero raw bytes encoded with a trailing code byte 0x01 after the full "
                  "block: 256 bytes, beyond the 255-byte bound (the encoder must leave it out)"),
    ]


def _cobs_cases() -> list[tuple[str, bytes]]:
    """Raw inputs around COBS's block boundary (a block holds at most 254 non-zero bytes)."""
    ramp = bytes((i % 255) + 1 for i in range(255))  # 1..255: never zero
    return [
        ("empty", b""),
        ("one_zero", b"\x00"),
        ("two_zeros", b"\x00\x00"),
        ("zero_in_the_middle", b"\x11\x22\x00\x33"),
        ("final_zero", b"\x11\x22\x33\x44\x00"),
        ("block_253", ramp[:253]),
        ("final_full_block_254", ramp[:254]),
        ("full_block_then_zero", ramp[:254] + b"\x00"),
        ("full_block_then_one_byte", ramp[:255]),
    ]


def _cobs_vectors() -> list[dict]:
    """COBS alone: raw -> encoded (no delimiter); the encoder leaves out the code byte after
    a final full 254-byte block, which keeps a 254-byte raw frame within 255 bytes."""
    return [dict(name=name, raw_hex=raw.hex(), encoded_hex=cobs.encode(raw).hex())
            for name, raw in _cobs_cases()]


def _wire_counts(message) -> dict:
    """The integer wire value of every payload field, by field name (flags as one byte)."""
    spec = SPEC_BY_CLASS[type(message)]
    owner = type(message).__name__
    counts = {}
    for field in spec.fields:
        key = "flags" if isinstance(field, Flags) else f"{field.attr}"
        counts[key] = field.encoder(owner)(message)
    return counts


def _fields(message) -> dict:
    out = {}
    for name in type(message).__dataclass_fields__:
        value = getattr(message, name)
        assert not isinstance(value, float) or math.isfinite(value)
        out[name] = value
    return out


def build() -> dict:
    """The whole vectors document, as written to vectors.json."""
    vectors = []
    for name, message in VALID:
        raw = encode_raw(message)
        vectors.append(dict(
            name=name,
            type=type(message).NAME,
            type_id=f"0x{type(message).TYPE_ID:02X}",
            direction=type(message).DIRECTION,
            fields=_fields(message),
            wire=_wire_counts(message),
            raw_hex=raw.hex(),
            frame_hex=encode(message).hex(),
        ))
    return dict(
        description=("Golden vectors of the balancer wire protocol (see PROTOCOL.md). "
                     "raw_hex = header|payload|crc16 before COBS; frame_hex = the bytes on the "
                     "wire including the trailing 0x00. fields are the decoded SI values; wire "
                     "are the integer counts in the payload."),
        protocol_version=PROTOCOL_VERSION,
        schema_hash=f"0x{SCHEMA_HASH:08X}",
        crc=dict(name="CRC-16/CCITT-FALSE", width=16, poly="0x1021", init="0xFFFF",
                 refin=False, refout=False, xorout="0x0000", byte_order="little-endian",
                 check_input=CRC_CHECK_INPUT.decode("ascii"),
                 check=f"0x{crc16(CRC_CHECK_INPUT):04X}"),
        vectors=vectors,
        invalid=_invalid(),
        cobs=_cobs_vectors(),
    )


def render() -> str:
    return json.dumps(build(), indent=2) + "\n"


def main(argv: list[str]) -> int:
    text = render()
    if "--check" in argv:
        same = VECTORS_PATH.exists() and VECTORS_PATH.read_text() == text
        print("vectors.json is up to date" if same else "vectors.json differs from the codec")
        return 0 if same else 1
    VECTORS_PATH.write_text(text)
    print(f"wrote {VECTORS_PATH} ({len(VALID)} valid, {len(_invalid())} invalid vectors)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
