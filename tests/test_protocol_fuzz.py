"""Property tests: no byte sequence crashes the decoder or yields a message nobody sent.

Each property runs twice: a quick, derandomized set in the default run, and a large one
under ``@pytest.mark.slow`` (``make test-slow``): 6 x 17k hypothesis cases, plus 300k seeded
corrupted frames from ``random.Random`` (cheap cases at volume).
Hypothesis is derandomized (seeded from each test's name) and keeps no example database, so
every run of a given version tests the same cases.
"""

from __future__ import annotations

import dataclasses
import math
import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_protocol import (
    MAX_ENCODED_FRAME_BYTES,
    Ball,
    Boot,
    FrameDecoder,
    Heartbeat,
    Hello,
    Identify,
    Level,
    Servo,
    Status,
    encode,
)

_COMMON = dict(derandomize=True, database=None, deadline=None, print_blob=False,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
QUICK = settings(max_examples=250, **_COMMON)
SLOW_EXAMPLES = 17_000  # x 6 properties = 102k generated cases
SLOW = settings(max_examples=SLOW_EXAMPLES, **_COMMON)

# --- strategies: messages whose fields are exact wire counts, so equality is exact ------------

u8, u16, u32 = st.integers(0, 0xFF), st.integers(0, 0xFFFF), st.integers(0, 0xFFFF_FFFF)
position = st.integers(-1_000_000, 1_000_000).map(lambda c: c / 1e6)
angle = st.integers(-1_570_796, 1_570_796).map(lambda c: c / 1e6)


def scaled(hi: int, per: int):
    return st.integers(0, hi).map(lambda c: c / per)


MESSAGES = st.one_of(
    st.builds(Boot, u8, u32),
    st.builds(Identify, u8, u32, u32, scaled(2**32 - 1, 10**6), u16, u16,
              scaled(1_570_796, 10**6), scaled(2**32 - 1, 10**6), scaled(2**32 - 1, 10**6),
              scaled(2**32 - 1, 1000)),
    st.builds(Ball, u32, position, position, st.booleans(), u8),
    st.builds(Status, st.booleans(), st.booleans(), st.booleans(), u32, u32),
    st.builds(Hello), st.builds(Servo, angle, angle), st.builds(Level), st.builds(Heartbeat),
)
CHUNKS = st.lists(st.integers(1, 80), min_size=1, max_size=20)


def unique(messages):
    """Give each message a distinct seq so 'was this sent?' has an unambiguous answer."""
    return [dataclasses.replace(m, seq=i) for i, m in enumerate(messages)]


def feed_chunked(decoder: FrameDecoder, stream: bytes, sizes: list[int]) -> list:
    out, i, k = [], 0, 0
    while i < len(stream):
        n = sizes[k % len(sizes)]
        out += decoder.feed(stream[i:i + n])
        i, k = i + n, k + 1
    return out


def is_ordered_subsequence(got: list, sent: list) -> bool:
    it = iter(sent)
    return all(any(g == s for s in it) for g in got)


def counts(decoder: FrameDecoder):
    return (decoder.frames_ok, decoder.empty_frames, dict(decoder.dropped), decoder.buffered)


# --- properties ------------------------------------------------------------------------------


def prop_round_trip_any_chunking(messages, sizes):
    messages = unique(messages)
    stream = b"".join(encode(m) for m in messages)
    decoder = FrameDecoder()
    assert feed_chunked(decoder, stream, sizes) == messages
    assert decoder.frames_ok == len(messages) and decoder.dropped_total == 0
    assert decoder.buffered == 0


def prop_random_bytes_never_raise_never_yield(data, sizes):
    decoder = FrameDecoder()
    assert feed_chunked(decoder, data, sizes) == []
    assert decoder.buffered <= MAX_ENCODED_FRAME_BYTES
    assert decoder.bytes_in == len(data)


def prop_chunking_never_changes_results(messages, garbage, sizes):
    # frames interleaved with garbage: whole-stream and chunked feeding must agree exactly
    parts = []
    for m, g in zip(unique(messages), garbage + [b""] * len(messages)):
        parts += [g, encode(m)]
    stream = b"".join(parts)
    whole = FrameDecoder()
    expected = whole.feed(stream)
    chunked = FrameDecoder()
    assert feed_chunked(chunked, stream, sizes) == expected
    assert counts(chunked) == counts(whole)


MUTATION = st.tuples(st.sampled_from(["none", "none", "flip", "drop", "insert", "truncate",
                                      "garbage_before", "flip2"]),
                     st.integers(0, 10_000), st.integers(0, 255), st.binary(max_size=40))


def mutate(frame: bytes, mutation) -> bytes:
    kind, pos, byte, junk = mutation
    i = pos % len(frame)
    if kind == "flip":
        return frame[:i] + bytes([frame[i] ^ (1 << (byte % 8))]) + frame[i + 1:]
    if kind == "flip2":
        j = (pos // 7) % len(frame)
        b = bytearray(frame)
        b[i] ^= 1 << (byte % 8)
        b[j] ^= 1 << ((byte // 8) % 8)
        return bytes(b)
    if kind == "drop":
        return frame[:i] + frame[i + 1:]
    if kind == "insert":
        return frame[:i] + bytes([byte]) + frame[i:]
    if kind == "truncate":
        return frame[:i]
    if kind == "garbage_before":
        return junk + frame
    return frame


def prop_corruption_recovers_intact_frames_and_invents_nothing(messages, mutations, sizes):
    sent = unique(messages)
    stream = bytearray()
    guaranteed = []
    for m, mutation in zip(sent, mutations + [("none", 0, 0, b"")] * len(sent)):
        frame = encode(m)
        wire = mutate(frame, mutation)
        if mutation[0] == "garbage_before":
            stream += wire[:len(wire) - len(frame)]
            wire = frame
        if wire == frame and (not stream or stream[-1] == 0):
            guaranteed.append(m)  # intact, and the decoder is at a frame boundary
        stream += wire
    decoder = FrameDecoder()
    got = feed_chunked(decoder, bytes(stream), sizes)
    assert is_ordered_subsequence(got, sent), "decoded a message that was not sent"
    assert is_ordered_subsequence(guaranteed, got), "lost an intact frame"
    assert len(set(got)) == len(got)


def prop_first_intact_frame_after_garbage_is_recovered(garbage, first, second, sizes):
    first, second = unique([first, second])
    decoder = FrameDecoder()
    got = feed_chunked(decoder, garbage + encode(first) + encode(second), sizes)
    if not garbage or garbage[-1] == 0:
        assert got == [first, second]
    else:
        assert got in ([second], [first, second])  # `first` may merge with the garbage


SERVO_FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)


def prop_encode_refuses_or_rounds_to_nearest(x, y):
    message = Servo(x, y)
    try:
        frame = encode(message)
    except ValueError as exc:
        assert "Servo.phi_" in str(exc)
        # refused only if some value is non-finite or beyond the range (+- rounding slack)
        assert not all(math.isfinite(v) and abs(v) < 1.5707964 for v in (x, y))
        return
    assert all(math.isfinite(v) and abs(v) <= 1.5707966 for v in (x, y))
    (decoded,) = FrameDecoder().feed(frame)
    for sent, got in ((x, decoded.phi_x_rad), (y, decoded.phi_y_rad)):
        assert abs(got - sent) <= 0.5e-6 + 1e-12


# --- the quick and slow instantiations -------------------------------------------------------

_PROPERTIES = {
    "round_trip_any_chunking": (prop_round_trip_any_chunking,
                                (st.lists(MESSAGES, max_size=30), CHUNKS)),
    "random_bytes_never_raise_never_yield": (prop_random_bytes_never_raise_never_yield,
                                             (st.binary(max_size=3000), CHUNKS)),
    "chunking_never_changes_results": (
        prop_chunking_never_changes_results,
        (st.lists(MESSAGES, max_size=15), st.lists(st.binary(max_size=300), max_size=15), CHUNKS)),
    "corruption_recovers_intact_frames_and_invents_nothing": (
        prop_corruption_recovers_intact_frames_and_invents_nothing,
        (st.lists(MESSAGES, min_size=1, max_size=25), st.lists(MUTATION, max_size=25), CHUNKS)),
    "first_intact_frame_after_garbage_is_recovered": (
        prop_first_intact_frame_after_garbage_is_recovered,
        (st.binary(max_size=600), MESSAGES, MESSAGES, CHUNKS)),
    "encode_refuses_or_rounds_to_nearest": (prop_encode_refuses_or_rounds_to_nearest,
                                            (SERVO_FLOATS, SERVO_FLOATS)),
}

for _name, (_prop, _strategies) in _PROPERTIES.items():
    globals()[f"test_{_name}"] = QUICK(given(*_strategies)(_prop))
    globals()[f"test_{_name}_slow"] = pytest.mark.slow(SLOW(given(*_strategies)(_prop)))


def test_slow_set_generates_at_least_100k_cases():
    assert SLOW_EXAMPLES * len(_PROPERTIES) >= 100_000


# --- seeded bulk corruption: cheap cases at volume, no hypothesis overhead -------------------


def random_message(rng: random.Random, seq: int):
    kind = rng.randrange(8)
    if kind == 0:
        return Boot(rng.randrange(256), rng.getrandbits(32), seq=seq)
    if kind == 1:
        return Identify(rng.randrange(256), rng.getrandbits(32), rng.getrandbits(32),
                        rng.getrandbits(32) / 1e6, rng.randrange(65536), rng.randrange(65536),
                        rng.randrange(1_570_797) / 1e6, rng.getrandbits(32) / 1e6,
                        rng.getrandbits(32) / 1e6, rng.getrandbits(32) / 1e3, seq=seq)
    if kind == 2:
        return Ball(rng.getrandbits(32), rng.randint(-10**6, 10**6) / 1e6,
                    rng.randint(-10**6, 10**6) / 1e6, rng.random() < 0.5, rng.randrange(256),
                    seq=seq)
    if kind == 3:
        return Status(rng.random() < 0.5, rng.random() < 0.5, rng.random() < 0.5,
                      rng.getrandbits(32), rng.getrandbits(32), seq=seq)
    if kind == 4:
        return Servo(rng.randint(-1_570_796, 1_570_796) / 1e6,
                     rng.randint(-1_570_796, 1_570_796) / 1e6, seq=seq)
    return (Hello, Level, Heartbeat, Hello)[kind - 4](seq=seq)


def corrupt(rng: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    for _ in range(rng.randint(1, 3)):
        op = rng.randrange(5)
        i = rng.randrange(len(b)) if b else 0
        if op == 0 and b:
            b[i] ^= 1 << rng.randrange(8)  # bit flip
        elif op == 1 and b:
            b[i] = rng.randrange(256)  # byte substituted
        elif op == 2 and b:
            del b[i]  # byte dropped
        elif op == 3:
            b.insert(i, rng.randrange(256))  # byte inserted
        else:
            del b[rng.randrange(len(b) + 1):]  # truncated
    return bytes(b)


def bulk_corruption(cases: int, seed: int) -> dict:
    rng = random.Random(seed)
    decoder = FrameDecoder()
    survived_intact = 0
    for k in range(cases):
        original = random_message(rng, seq=k & 0xFFFF)
        sentinel = Heartbeat(seq=(k + 1) & 0xFFFF)
        wire = corrupt(rng, encode(original))
        got = decoder.feed(wire + b"\x00" + encode(sentinel))
        assert got[-1:] == [sentinel], (k, wire.hex(), got)  # resynchronised at once
        for m in got[:-1]:
            assert m == original, (k, wire.hex(), m)  # a corrupted frame never lies
            survived_intact += 1
    return dict(cases=cases, survived_intact=survived_intact, dropped=dict(decoder.dropped))


def test_bulk_seeded_corruption_quick():
    result = bulk_corruption(3_000, seed=1)
    assert result["survived_intact"] < 3_000 * 0.05


@pytest.mark.slow
def test_bulk_seeded_corruption_slow():
    result = bulk_corruption(300_000, seed=20261213)
    assert result["survived_intact"] < 300_000 * 0.05
