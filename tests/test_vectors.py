"""Golden vectors and the spec: the codec matches vectors.json both ways, PROTOCOL.md matches both."""

import json
import pathlib
import re
import struct

import pytest

import firmware_protocol as fp
from firmware_protocol import (
    CRC_CHECK,
    DROP_REASONS,
    MESSAGE_SPECS,
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    SCHEMA_TEXT,
    FrameDecoder,
    crc16,
    encode,
    encode_raw,
)
from firmware_protocol import _make_vectors

HERE = pathlib.Path(fp.__file__).parent
VECTORS = json.loads((HERE / "vectors.json").read_text())
SPEC = (HERE / "PROTOCOL.md").read_text()
CLASS_BY_NAME = {spec.cls.NAME: spec.cls for spec in MESSAGE_SPECS}


def message_of(vector):
    return CLASS_BY_NAME[vector["type"]](**vector["fields"])


def test_header_of_the_vectors_file():
    assert VECTORS["protocol_version"] == PROTOCOL_VERSION
    assert VECTORS["schema_hash"] == f"0x{SCHEMA_HASH:08X}"
    crc = VECTORS["crc"]
    assert (crc["poly"], crc["init"], crc["xorout"], crc["refin"], crc["refout"]) == \
        ("0x1021", "0xFFFF", "0x0000", False, False)
    assert int(crc["check"], 16) == CRC_CHECK == crc16(crc["check_input"].encode())


def test_every_message_type_has_a_vector():
    assert {v["type"] for v in VECTORS["vectors"]} == set(CLASS_BY_NAME)


@pytest.mark.parametrize("vector", VECTORS["vectors"], ids=lambda v: v["name"])
def test_encode_gives_the_golden_frame(vector):
    message = message_of(vector)
    assert encode_raw(message).hex() == vector["raw_hex"]
    assert encode(message).hex() == vector["frame_hex"]


@pytest.mark.parametrize("vector", VECTORS["vectors"], ids=lambda v: v["name"])
def test_decode_of_the_golden_frame_gives_the_fields(vector):
    decoder = FrameDecoder()
    (decoded,) = decoder.feed(bytes.fromhex(vector["frame_hex"]))
    assert type(decoded).NAME == vector["type"]
    assert {k: getattr(decoded, k) for k in vector["fields"]} == vector["fields"]
    # and the integer counts a firmware author compares against sit where the spec says
    spec = next(s for s in MESSAGE_SPECS if s.cls.NAME == vector["type"])
    raw = bytes.fromhex(vector["raw_hex"])
    counts = struct.unpack_from("<" + spec.payload_fmt, raw, 5)
    assert list(counts) == list(vector["wire"].values())
    assert raw[0] == PROTOCOL_VERSION and raw[1] == int(vector["type_id"], 16)


@pytest.mark.parametrize("vector", VECTORS["invalid"], ids=lambda v: v["name"])
def test_invalid_vectors_are_dropped_for_the_stated_reason(vector):
    assert vector["reason"] in DROP_REASONS
    decoder = FrameDecoder()
    assert decoder.feed(bytes.fromhex(vector["frame_hex"])) == []
    assert decoder.dropped[vector["reason"]] == 1 and decoder.dropped_total == 1


@pytest.mark.parametrize("vector", VECTORS["cobs"], ids=lambda v: v["name"])
def test_cobs_vectors_encode_and_decode_both_ways(vector):
    from cobs import cobs
    raw, encoded = bytes.fromhex(vector["raw_hex"]), bytes.fromhex(vector["encoded_hex"])
    assert cobs.encode(raw) == encoded and cobs.decode(encoded) == raw
    # these n raw bytes take n + 1 + (n - 1) // 254 encoded: no code byte after a final full block
    assert len(encoded) == len(raw) + 1 + max(0, len(raw) - 1) // 254


def test_cobs_vectors_include_the_final_full_block():
    full = next(v for v in VECTORS["cobs"] if v["name"] == "final_full_block_254")
    assert len(bytes.fromhex(full["raw_hex"])) == 254 and len(full["encoded_hex"]) // 2 == 255


def test_vectors_file_is_what_the_generator_writes():
    assert (HERE / "vectors.json").read_text() == _make_vectors.render(), \
        "vectors.json is stale: python -m firmware_protocol._make_vectors (after review!)"


# --- PROTOCOL.md agrees with the code ---------------------------------------------------------


def fenced_after(marker: str) -> str:
    match = re.search(rf"<!-- {marker} -->\n```\n(.*?)```", SPEC, re.S)
    assert match, marker
    return match.group(1)


def test_spec_quotes_the_schema_text_and_hash():
    assert fenced_after("schema-text") == SCHEMA_TEXT
    assert SPEC.count(f"0x{SCHEMA_HASH:08X}") >= 3
    assert f"Protocol version | **{PROTOCOL_VERSION}**" in SPEC


def test_spec_worked_example_is_the_servo_vector():
    example = bytes.fromhex(fenced_after("worked-example").replace(" ", "").strip())
    servo = next(v for v in VECTORS["vectors"] if v["name"] == "servo")
    assert example.hex() == servo["frame_hex"]
    assert f"0x{crc16(bytes.fromhex(servo['raw_hex'])[:-2]):04X}" in SPEC


def test_spec_message_table_matches_the_type_table():
    for spec in MESSAGE_SPECS:
        raw = 7 + spec.payload_size
        row = f"| 0x{spec.type_id:02X} | {spec.name} | "
        assert row in SPEC, row
        line = next(l for l in SPEC.splitlines() if l.startswith(row))
        cells = [c.strip() for c in line.split("|")[1:-1]]
        assert cells[3:6] == [str(spec.payload_size), str(raw), str(raw + 2)], line
        assert f"{spec.name} (0x{spec.type_id:02X})" in SPEC  # its byte-layout heading
        for field in spec.fields:
            for attr in field.attrs:
                assert f"`{attr}`" in SPEC, attr
