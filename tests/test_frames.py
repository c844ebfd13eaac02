"""Framing: CRC, COBS and header checked against an independent reference; decoder behaviour."""

import struct

import pytest

from firmware_protocol import (
    CRC_CHECK,
    CRC_CHECK_INPUT,
    DROP_REASONS,
    MAX_ENCODED_FRAME_BYTES,
    PROTOCOL_VERSION,
    Ball,
    Boot,
    FrameDecoder,
    Heartbeat,
    Hello,
    Identify,
    Level,
    Servo,
    Status,
    crc16,
    encode,
    encode_raw,
)

# --- an independent reference: bitwise CRC and textbook COBS, written from the spec ----------


def ref_crc16(data: bytes) -> int:
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def ref_cobs(data: bytes) -> bytes:
    out, block = bytearray(), bytearray()
    for byte in data:
        if byte == 0:
            out += bytes([len(block) + 1]) + block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out += b"\xff" + block
                block.clear()
    out += bytes([len(block) + 1]) + block
    return bytes(out)


def ref_frame(type_id: int, seq: int, payload: bytes) -> bytes:
    body = struct.pack("<BBHB", PROTOCOL_VERSION, type_id, seq, len(payload)) + payload
    return ref_cobs(body + struct.pack("<H", ref_crc16(body))) + b"\x00"


IDENTIFY = Identify(PROTOCOL_VERSION, 0xCAFEF00D, 7, 0.0025, 40, 32, 0.6, 6.0, 0.1, 200.0, seq=1)
EXAMPLES = [
    (Boot(reset_cause=1, firmware_build=0x01020304, seq=0), 0x01, struct.pack("<BI", 1, 0x01020304)),
    (IDENTIFY, 0x02, struct.pack("<BIIIHHIIII", PROTOCOL_VERSION, 0xCAFEF00D, 7, 2500, 40, 32,
                                 600_000, 6_000_000, 100_000, 200_000)),
    (Ball(1_000_000, 0.0125, -0.02, True, 4, seq=300), 0x03,
     struct.pack("<IiiBB", 1_000_000, 12_500, -20_000, 1, 4)),
    (Ball(0, 0.0, 0.0, False, 0, seq=65535), 0x03, struct.pack("<IiiBB", 0, 0, 0, 0, 0)),
    (Status(True, False, True, 12, 3, seq=9), 0x04, struct.pack("<BII", 0b101, 12, 3)),
    (Status(False, True, False, 0, 0), 0x04, struct.pack("<BII", 0b010, 0, 0)),
    (Hello(seq=2), 0x81, b""),
    (Servo(0.1, -0.05, seq=0x0102), 0x82, struct.pack("<ii", 100_000, -50_000)),
    (Level(seq=3), 0x83, b""),
    (Heartbeat(seq=4), 0x84, b""),
]


def test_crc_is_ccitt_false_with_the_catalogue_check_value():
    assert crc16(CRC_CHECK_INPUT) == CRC_CHECK == 0x29B1 == ref_crc16(b"123456789")
    assert crc16(b"") == 0xFFFF


@pytest.mark.parametrize("message, type_id, payload", EXAMPLES,
                         ids=[type(m).__name__ for m, _, _ in EXAMPLES])
def test_exact_wire_bytes_match_the_reference(message, type_id, payload):
    assert encode(message) == ref_frame(type_id, message.seq, payload)
    raw = encode_raw(message)
    assert raw[:5] == bytes([PROTOCOL_VERSION, type_id, message.seq & 0xFF, message.seq >> 8,
                             len(payload)])
    assert raw[-2:] == ref_crc16(raw[:-2]).to_bytes(2, "little")


@pytest.mark.parametrize("message", [m for m, _, _ in EXAMPLES],
                         ids=[type(m).__name__ for m, _, _ in EXAMPLES])
def test_round_trip(message):
    decoder = FrameDecoder()
    assert decoder.feed(encode(message)) == [message]
    assert decoder.frames_ok == 1 and sum(decoder.dropped.values()) == 0


def test_hello_frame_spelled_out():
    # header 01 81 0000 00, CRC over it little-endian, COBS: no zeros survive
    assert encode(Hello()).hex() == ref_frame(0x81, 0, b"").hex()
    assert encode(Hello()).count(0) == 1 and encode(Hello()).endswith(b"\x00")


def test_seq_override_and_wrap():
    assert encode(Servo(0.0, 0.0), seq=65536 + 5) == encode(Servo(0.0, 0.0, seq=5))


def test_stream_in_any_chunking_gives_the_same_messages():
    messages = [m for m, _, _ in EXAMPLES] * 3
    stream = b"".join(encode(m) for m in messages)
    for size in (1, 2, 3, 7, 16, 64, len(stream)):
        decoder = FrameDecoder()
        out = []
        for i in range(0, len(stream), size):
            out += decoder.feed(stream[i:i + size])
        assert out == messages, size
        assert decoder.buffered == 0


def test_bytes_like_inputs_are_accepted():
    frame = encode(Level())
    decoder = FrameDecoder()
    assert decoder.feed(bytearray(frame)) + decoder.feed(memoryview(frame)) == [Level(), Level()]
    with pytest.raises(TypeError):
        decoder.feed("not bytes")


# --- drops -------------------------------------------------------------------------------------


def frame_of(raw: bytes) -> bytes:
    return ref_cobs(raw) + b"\x00"


def with_crc(body: bytes) -> bytes:
    return body + ref_crc16(body).to_bytes(2, "little")


SERVO_RAW = encode_raw(Servo(0.1, -0.05))


@pytest.mark.parametrize("wire, reason", [
    (b"\x05\x11\x22\x00", "cobs"),
    (frame_of(b"\x01\x81\x00\x00"), "length"),
    (frame_of(SERVO_RAW[:-1] + bytes([SERVO_RAW[-1] ^ 0x40])), "crc"),
    (frame_of(with_crc(b"\x02\x81\x00\x00\x00")), "version"),
    (frame_of(with_crc(b"\x01\x05\x00\x00\x00")), "unknown_type"),
    (frame_of(with_crc(b"\x01\x81\x00\x00\x01\xaa")), "length"),  # HELLO has no payload
    (frame_of(with_crc(b"\x01\x82\x00\x00\x08" + b"\x00" * 7)), "length"),  # header says 8, 7 sent
    (frame_of(with_crc(b"\x01\x03\x00\x00\x0e" + b"\x00" * 12 + b"\x02\x00")), "malformed"),
    (frame_of(with_crc(b"\x01\x04\x00\x00\x09\x08" + b"\x00" * 8)), "malformed"),
    (frame_of(with_crc(b"\x01\x82\x00\x00\x08" + struct.pack("<ii", 1_570_797, 0))), "malformed"),
    (frame_of(with_crc(b"\x01\x03\x00\x00\x0e" + struct.pack("<IiiBB", 0, 0, -1_000_001, 1, 1))),
     "malformed"),
    (b"\x01" * (MAX_ENCODED_FRAME_BYTES + 1) + b"\x00", "oversize"),
])
def test_each_bad_frame_is_dropped_and_counted_under_its_reason(wire, reason):
    seen = []
    decoder = FrameDecoder(on_drop=lambda why, frame: seen.append(why))
    assert decoder.feed(wire) == []
    assert decoder.dropped == {r: int(r == reason) for r in DROP_REASONS}
    assert seen == [reason]
    # and the decoder is in sync for the next frame
    assert decoder.feed(encode(Level())) == [Level()]


def test_oversize_run_counted_once_and_buffer_bounded():
    decoder = FrameDecoder()
    for _ in range(1000):
        assert decoder.feed(b"\x55" * 97) == []
        assert decoder.buffered <= MAX_ENCODED_FRAME_BYTES
    assert decoder.dropped["oversize"] == 1
    assert decoder.feed(b"\x00" + encode(Hello())) == [Hello()]
    assert decoder.dropped["oversize"] == 1 and decoder.dropped_total == 1


def test_longest_legal_frame_is_not_oversize():
    decoder = FrameDecoder()
    assert decoder.feed(b"\x01" * MAX_ENCODED_FRAME_BYTES + b"\x00") == []
    assert decoder.dropped["oversize"] == 0 and decoder.dropped_total == 1


def test_empty_frames_are_not_errors():
    decoder = FrameDecoder()
    assert decoder.feed(b"\x00\x00\x00" + encode(Hello()) + b"\x00") == [Hello()]
    assert decoder.empty_frames == 4 and decoder.dropped_total == 0


def test_garbage_then_delimiter_resynchronises():
    decoder = FrameDecoder()
    assert decoder.feed(b"\x13\x37garbage" + encode(Hello())) == []  # merged into garbage
    assert decoder.feed(encode(Level())) == [Level()]  # first frame after a delimiter
    assert decoder.frames_ok == 1 and decoder.dropped_total == 1


def test_reset_discards_partial_frame_but_keeps_counts():
    decoder = FrameDecoder()
    decoder.feed(b"\x00\xff\x01")
    decoder.feed(b"\x05\x00")
    frame = encode(Heartbeat())
    decoder.feed(frame[:3])
    assert decoder.buffered == 3
    decoder.reset()
    assert decoder.buffered == 0
    assert decoder.feed(frame[3:]) == []  # the tail alone is not a frame
    assert decoder.feed(frame) == [Heartbeat()]
    assert decoder.dropped_total == 2


def test_counts_bytes():
    decoder = FrameDecoder()
    decoder.feed(b"abc")
    decoder.feed(b"")
    assert decoder.bytes_in == 3
