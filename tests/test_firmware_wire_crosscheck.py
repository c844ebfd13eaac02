"""The C core's frame receiver and encoder agree with the Python codec on any byte stream.

With the host's 255-byte buffer, the C receiver (``bal_rx_push``) must drop exactly the frames
``FrameDecoder`` drops, for the same reasons and in the same order, and decode the others
into messages that the C encoder writes back as the bytes Python's ``encode`` writes.
"""

from __future__ import annotations

import ctypes
import random
import shutil

import pytest

from firmware_protocol import (DROP_REASONS, Ball, Boot, FrameDecoder, Heartbeat, Hello, Identify,
                               Level, Servo, Status, crc16, encode)
from cobs import cobs

native_firmware = pytest.importorskip("balancer_daemon.sim.native_firmware")

# enum bal_drop (bal_wire.h), in the order of DROP_REASONS
C_REASONS = {1: "oversize", 2: "cobs", 3: "length", 4: "crc", 5: "version", 6: "unknown_type",
             7: "malformed"}
RX_PENDING, RX_EMPTY = -1, -2


class _Rx(ctypes.Structure):
    """Mirror of bal_rx_t."""

    _fields_ = [("buf", ctypes.c_void_p), ("cap", ctypes.c_uint16), ("len", ctypes.c_uint16),
                ("run", ctypes.c_uint16), ("raw_len", ctypes.c_uint16)]


@pytest.fixture(scope="module")
def wire(tmp_path_factory):
    if not (shutil.which("gcc") or shutil.which("cc")):
        pytest.skip("no C compiler (gcc or cc) on PATH: the C core cannot be built")
    lib = ctypes.CDLL(str(native_firmware.build_library(tmp_path_factory.mktemp("wirelib"))))
    lib.bal_rx_init.argtypes = (ctypes.POINTER(_Rx), ctypes.c_void_p, ctypes.c_uint16)
    lib.bal_rx_push.argtypes = (ctypes.POINTER(_Rx), ctypes.c_uint8, ctypes.c_void_p)
    lib.bal_rx_push.restype = ctypes.c_int
    lib.bal_encode_frame.argtypes = (ctypes.c_void_p, ctypes.c_char_p)
    lib.bal_encode_frame.restype = ctypes.c_size_t
    return lib


def c_events(lib, stream: bytes) -> list:
    """("drop", reason) or ("frame", bytes re-encoded by C), in stream order."""
    buf = ctypes.create_string_buffer(255)
    rx = _Rx()
    lib.bal_rx_init(ctypes.byref(rx), buf, 255)
    msg = ctypes.create_string_buffer(128)       # bal_msg_t, opaque (< 64 bytes)
    out = ctypes.create_string_buffer(64)
    events = []
    push, enc, rxp = lib.bal_rx_push, lib.bal_encode_frame, ctypes.byref(rx)
    for b in stream:
        r = push(rxp, b, msg)
        if r == 0:
            n = enc(msg, out)
            events.append(("frame", out.raw[:n]))
        elif r > 0:
            events.append(("drop", C_REASONS[r]))
    return events


def py_events(stream: bytes, chunk: int = 1) -> list:
    """The same from FrameDecoder, fed ``chunk`` bytes at a time (one byte at a time keeps
    drops and frames in stream order: within a bigger chunk the drops are reported first)."""
    events = []
    decoder = FrameDecoder(on_drop=lambda reason, frame: events.append(("drop", reason)))
    for i in range(0, len(stream), chunk):
        for m in decoder.feed(stream[i:i + chunk]):
            events.append(("frame", encode(m)))
    return events


def random_stream(r: random.Random, n_pieces: int) -> bytes:
    pieces = []
    for _ in range(n_pieces):
        k = r.random()
        if k < 0.35:
            msg = r.choice([
                Servo(r.uniform(-1.5, 1.5), r.uniform(-1.5, 1.5)), Hello(), Level(), Heartbeat(),
                Boot(r.randrange(6), r.randrange(1 << 32)),
                Ball(r.randrange(1 << 32), r.uniform(-1, 1), r.uniform(-1, 1), r.random() < .5,
                     r.randrange(256)),
                Status(r.random() < .5, r.random() < .5, r.random() < .5, r.randrange(1 << 32),
                       r.randrange(1 << 32)),
                Identify(1, r.randrange(1 << 32), 7, 0.0025, 41, 41, r.uniform(0, 1.57), 5.0,
                         0.1, 200.0)])
            frame = bytearray(encode(msg, seq=r.randrange(65536)))
            if r.random() < 0.4:                        # corrupt it
                i = r.randrange(len(frame))
                frame[i] ^= 1 << r.randrange(8)
            pieces.append(bytes(frame))
        elif k < 0.55:                                  # CRC-valid frames with odd headers
            body = bytes([r.choice([1, 1, 2]), r.choice([1, 2, 3, 4, 0x7F, 0x81, 0x82, 0x85]),
                          r.randrange(256), r.randrange(256), r.randrange(40)])
            body += bytes(r.randrange(256) for _ in range(r.randrange(40)))
            pieces.append(cobs.encode(body + crc16(body).to_bytes(2, "little")) + b"\x00")
        elif k < 0.62:                                  # CRC-valid, a field out of range
            body = bytes([1, 0x82, 0, 0, 8]) + r.choice([1_570_797, -1_570_797, 1 << 30]).to_bytes(
                4, "little", signed=True) + bytes(4)
            pieces.append(cobs.encode(body + crc16(body).to_bytes(2, "little")) + b"\x00")
        elif k < 0.85:                                  # noise, ended by a delimiter or not
            pieces.append(bytes(r.randrange(256) for _ in range(r.randint(0, 40)))
                          + (b"\x00" if r.random() < 0.6 else b""))
        else:                                           # runs around the 255-byte bound
            pieces.append(bytes(r.randrange(1, 256) for _ in range(r.choice([254, 255, 256, 400])))
                          + b"\x00")
    return b"".join(pieces)


@pytest.mark.parametrize("seed", range(6))
def test_c_receiver_and_python_decoder_agree(wire, seed):
    stream = random_stream(random.Random(seed), 300)
    c, py = c_events(wire, stream), py_events(stream)
    assert c == py
    assert sorted(py_events(stream, chunk=97)) == sorted(c)   # any chunking, same events
    reasons = {e[1] for e in py if e[0] == "drop"}
    assert reasons == set(DROP_REASONS) and sum(e[0] == "frame" for e in py) > 40
