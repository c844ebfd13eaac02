"""vectors.json -> a C header of the same vectors, for the C unit tests.

``python3 gen_vectors.py VECTORS_JSON OUT_H``.  Standard library only (it runs before any
virtualenv exists); the wire counts go into ``bal_msg_t`` initialisers whose field names carry
the wire unit (``x_m`` in the spec is ``x_um`` in C).  A field this script does not know fails
the build: the C structs must follow a schema change.
"""

from __future__ import annotations

import json
import sys

# spec field -> C field, per type (bal_wire.h)
C_FIELDS = {
    "BOOT": ("boot", {"reset_cause": "reset_cause", "firmware_build": "firmware_build"}),
    "IDENTIFY": ("identify", {
        "protocol_version": "protocol_version", "schema_hash": "schema_hash",
        "firmware_build": "firmware_build", "grid_pitch_m": "grid_pitch_um",
        "grid_beams_x": "grid_beams_x", "grid_beams_y": "grid_beams_y",
        "servo_angle_max_rad": "servo_angle_max_urad",
        "servo_slew_max_rad_s": "servo_slew_max_urad_s", "watchdog_s": "watchdog_us",
        "scan_rate_hz": "scan_rate_mhz"}),
    "BALL": ("ball", {"sensor_time_us": "sensor_time_us", "x_m": "x_um", "y_m": "y_um",
                      "flags": "flags", "beam_count": "beam_count"}),
    "STATUS": ("status", {"flags": "flags", "bad_frames_rx": "bad_frames_rx",
                          "commands_rejected": "commands_rejected"}),
    "HELLO": (None, {}),
    "SERVO": ("servo", {"phi_x_rad": "phi_x_urad", "phi_y_rad": "phi_y_urad"}),
    "LEVEL": (None, {}),
    "HEARTBEAT": (None, {}),
}
REASONS = {"oversize": "BAL_DROP_OVERSIZE", "cobs": "BAL_DROP_COBS", "length": "BAL_DROP_LENGTH",
           "crc": "BAL_DROP_CRC", "version": "BAL_DROP_VERSION",
           "unknown_type": "BAL_DROP_UNKNOWN_TYPE", "malformed": "BAL_DROP_MALFORMED"}


def c_bytes(hexstr: str) -> str:
    data = bytes.fromhex(hexstr)
    if not data:
        return "{0}"
    return "{" + ", ".join(f"0x{b:02x}" for b in data) + "}"


def c_int(value: int) -> str:
    if value < 0:
        return f"(-{-value - 1}L - 1)"
    return f"{value}UL"


def message(vector: dict) -> str:
    union, names = C_FIELDS[vector["type"]]
    if set(vector["wire"]) != set(names):
        raise SystemExit(f"gen_vectors: {vector['name']}: fields {sorted(vector['wire'])} "
                         f"do not match the C struct {sorted(names)}")
    init = f"{{{vector['type_id']}, {vector['fields']['seq']}"
    if union:
        fields = ", ".join(f".{names[k]} = {c_int(v)}" for k, v in vector["wire"].items())
        init += f", {{.{union} = {{{fields}}}}}"
    else:
        init += ", {.servo = {0, 0}}"  # no payload: an all-zero union
    return init + "}"


def main(src: str, dst: str) -> int:
    doc = json.loads(open(src).read())
    out = ["/* generated from vectors.json by gen_vectors.py: do not edit */",
           "#include \"bal_wire.h\"", ""]
    for i, v in enumerate(doc["vectors"]):
        out.append(f"static const uint8_t v{i}_raw[] = {c_bytes(v['raw_hex'])};")
        out.append(f"static const uint8_t v{i}_frame[] = {c_bytes(v['frame_hex'])};")
    out.append("static const struct { const char *name; bal_msg_t msg; const uint8_t *raw; "
               "size_t raw_len; const uint8_t *frame; size_t frame_len; } VALID[] = {")
    for i, v in enumerate(doc["vectors"]):
        out.append(f"    {{\"{v['name']}\", {message(v)}, v{i}_raw, "
                   f"{len(v['raw_hex']) // 2}, v{i}_frame, {len(v['frame_hex']) // 2}}},")
    out.append("};")
    for i, v in enumerate(doc["invalid"]):
        out.append(f"static const uint8_t x{i}_frame[] = {c_bytes(v['frame_hex'])};")
    out.append("static const struct { const char *name; int reason; const uint8_t *frame; "
               "size_t frame_len; } INVALID[] = {")
    for i, v in enumerate(doc["invalid"]):
        out.append(f"    {{\"{v['name']}\", {REASONS[v['reason']]}, x{i}_frame, "
                   f"{len(v['frame_hex']) // 2}}},")
    out.append("};")
    for i, v in enumerate(doc["cobs"]):
        out.append(f"static const uint8_t c{i}_raw[] = {c_bytes(v['raw_hex'])};")
        out.append(f"static const uint8_t c{i}_enc[] = {c_bytes(v['encoded_hex'])};")
    out.append("static const struct { const char *name; const uint8_t *raw; size_t raw_len; "
               "const uint8_t *enc; size_t enc_len; } COBS[] = {")
    for i, v in enumerate(doc["cobs"]):
        out.append(f"    {{\"{v['name']}\", c{i}_raw, {len(v['raw_hex']) // 2}, c{i}_enc, "
                   f"{len(v['encoded_hex']) // 2}}},")
    out.append("};")
    out.append(f"#define CRC_CHECK_VALUE {doc['crc']['check']}u")
    out.append(f"#define VECTORS_SCHEMA_HASH {doc['schema_hash']}UL")
    out.append(f"#define N_VALID {len(doc['vectors'])}")
    out.append(f"#define N_INVALID {len(doc['invalid'])}")
    out.append(f"#define N_COBS {len(doc['cobs'])}")
    with open(dst, "w") as fh:
        fh.write("\n".join(out) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
