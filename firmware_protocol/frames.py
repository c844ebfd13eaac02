"""Framing of the balancer wire protocol: CRC-16, COBS, ``encode`` and ``FrameDecoder``.

A frame on the wire is ``COBS(header || payload || crc16) 0x00``:

* header ``<BBHB``: protocol version, message type, sequence number (u16), payload length;
* crc16: CRC-16/CCITT-FALSE over header and payload, little-endian;
* COBS removes every 0x00 from the frame so that 0x00 only ever means "end of frame",
  which is what lets a receiver resynchronise with certainty after any garbage.

No I/O here: the decoder is fed bytes and hands back messages.
"""

from __future__ import annotations

import binascii
import operator
import struct
from collections.abc import Callable

from cobs import cobs

from .messages import (
    CRC,
    HEADER,
    PROTOCOL_VERSION,
    MESSAGE_SPECS,
    Message,
    MessageSpec,
)

__all__ = [
    "crc16",
    "CRC_CHECK",
    "CRC_CHECK_INPUT",
    "encode",
    "encode_raw",
    "decode_raw",
    "FrameDecoder",
    "DropReason",
    "DROP_REASONS",
    "DELIMITER",
    "MAX_RAW_FRAME_BYTES",
    "MAX_ENCODED_FRAME_BYTES",
    "HEADER_BYTES",
    "CRC_BYTES",
]

DELIMITER = b"\x00"
HEADER_BYTES = HEADER.size  # 5
CRC_BYTES = CRC.size  # 2
#: Largest raw (pre-COBS) frame any protocol version may send: 254 bytes keeps a frame within
#: one COBS block run and a receiver's buffer small and fixed.
MAX_RAW_FRAME_BYTES = 254
#: Largest COBS-encoded frame, delimiter excluded; anything longer is dropped as oversize.
MAX_ENCODED_FRAME_BYTES = MAX_RAW_FRAME_BYTES + 1
_MIN_RAW_FRAME_BYTES = HEADER_BYTES + CRC_BYTES


#: The CRC catalogue's check input and the value CRC-16/CCITT-FALSE must give for it.
CRC_CHECK_INPUT = b"123456789"
CRC_CHECK = 0x29B1


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0); check 0x29B1."""
    return binascii.crc_hqx(data, 0xFFFF)


class DropReason:
    """Why the decoder dropped a frame; the keys of :attr:`FrameDecoder.dropped`.

    Checked in this order, so a corrupted frame is counted once, under the first failure:
    ``oversize`` (longer than any frame can be), ``cobs`` (not valid COBS), ``length`` (too
    short for header and CRC), ``crc``, then, for frames whose CRC is right (a peer that
    speaks something else rather than line noise): ``version``, ``unknown_type``, ``length``
    (header length disagrees with the bytes or with the type's layout) and ``malformed``
    (a field outside its valid range, or a reserved flag bit set).
    """

    OVERSIZE = "oversize"
    COBS = "cobs"
    LENGTH = "length"
    CRC = "crc"
    VERSION = "version"
    UNKNOWN_TYPE = "unknown_type"
    MALFORMED = "malformed"


DROP_REASONS: tuple[str, ...] = (
    DropReason.OVERSIZE,
    DropReason.COBS,
    DropReason.LENGTH,
    DropReason.CRC,
    DropReason.VERSION,
    DropReason.UNKNOWN_TYPE,
    DropReason.MALFORMED,
)


class _Codec:
    """Precomputed encode and decode path of one message type.

    Built once per type at import from the type table, so that per-frame work is a struct
    call plus one small closure per field (a frame at 200 Hz must cost microseconds).
    """

    __slots__ = ("cls", "type_id", "size", "pack", "unpack", "encoders", "decoders", "plain")

    def __init__(self, spec: MessageSpec):
        self.cls = spec.cls
        self.type_id = spec.type_id
        self.size = spec.payload_size
        self.pack = struct.Struct("<BBHB" + spec.payload_fmt).pack
        self.unpack = struct.Struct("<" + spec.payload_fmt).unpack_from
        owner = spec.cls.__name__
        self.encoders = tuple(f.encoder(owner) for f in spec.fields)
        # (decoder or None for "the count is the value", expands to several attributes)
        self.decoders = tuple((f.decoder(), f.EXPANDS) for f in spec.fields)
        self.plain = all(d is None for d, _ in self.decoders)

    def encode_raw(self, message: Message, seq: int) -> bytes:
        body = self.pack(PROTOCOL_VERSION, self.type_id, seq, self.size,
                         *[encode_field(message) for encode_field in self.encoders])
        return body + CRC.pack(crc16(body))

    def build(self, raw: bytes, seq: int) -> Message:
        counts = self.unpack(raw, HEADER_BYTES)
        if self.plain:
            return self.cls(*counts, seq)
        values: list = []
        for (decode_field, expands), count in zip(self.decoders, counts):
            if decode_field is None:
                values.append(count)
            elif expands:
                values.extend(decode_field(count))
            else:
                values.append(decode_field(count))
        values.append(seq)
        return self.cls(*values)


_BY_CLASS: dict[type, _Codec] = {spec.cls: _Codec(spec) for spec in MESSAGE_SPECS}
_BY_TYPE_ID: dict[int, _Codec] = {codec.type_id: codec for codec in _BY_CLASS.values()}


def encode_raw(message: Message, seq: int | None = None) -> bytes:
    """Header, payload and CRC of ``message``, before COBS (what the CRC and vectors show).

    Parameters
    ----------
    message : Message
        Any protocol message instance.
    seq : int, optional
        Header sequence number to use instead of ``message.seq``: lets a link number its
        frames without copying every message.  Taken modulo 2**16 (the field wraps).

    Raises
    ------
    ValueError
        A field is non-finite, not a number/int/bool as declared, or outside its wire range.
    TypeError
        ``message`` is not an instance of a protocol message class.
    """
    codec = _BY_CLASS.get(type(message))
    if codec is None:
        raise TypeError(f"not a protocol message: {message!r}")
    if seq is None:
        seq = message.seq
    if type(seq) is not int:
        try:
            seq = operator.index(seq)
        except TypeError:
            raise ValueError(
                f"cannot encode {type(message).__name__}.seq={seq!r}: expected an integer"
            ) from None
    return codec.encode_raw(message, seq & 0xFFFF)


def encode(message: Message, seq: int | None = None) -> bytes:
    """One complete wire frame for ``message``: COBS-encoded, terminated by 0x00.

    See :func:`encode_raw` for the parameters and the errors it raises; nothing is
    returned for a message that cannot be represented exactly as the spec says.
    """
    return cobs.encode(encode_raw(message, seq)) + DELIMITER


def decode_raw(raw: bytes) -> Message | str:
    """Decode one raw (already COBS-decoded) frame: the message, or the drop reason string.

    Returning the reason instead of raising keeps the hot path free of exceptions and lets
    callers count; it never raises for any ``bytes``.
    """
    if len(raw) < _MIN_RAW_FRAME_BYTES:
        return DropReason.LENGTH
    if crc16(raw[:-CRC_BYTES]) != raw[-2] | raw[-1] << 8:
        return DropReason.CRC
    if raw[0] != PROTOCOL_VERSION:
        return DropReason.VERSION
    codec = _BY_TYPE_ID.get(raw[1])
    if codec is None:
        return DropReason.UNKNOWN_TYPE
    length = raw[4]
    if length != codec.size or length != len(raw) - _MIN_RAW_FRAME_BYTES:
        return DropReason.LENGTH
    try:
        return codec.build(raw, raw[2] | raw[3] << 8)
    except ValueError:
        return DropReason.MALFORMED


class FrameDecoder:
    """Turns a byte stream, in any chunking, into messages; never raises on any bytes.

    Parameters
    ----------
    on_drop : callable(reason, frame) -> None, optional
        Called for every dropped frame with its reason and bytes (raw after COBS decoding
        where that succeeded, else the encoded bytes; the first bytes only for oversize).
        Exists so a link can notice, say, a CRC-valid IDENTIFY of another protocol
        version and report a mismatch instead of just a count.  Exceptions it raises
        propagate: it is the caller's own code.

    Attributes
    ----------
    frames_ok : int
        Frames decoded into messages.
    dropped : dict[str, int]
        Frames dropped, by reason (keys :data:`DROP_REASONS`, all present from the start).
    empty_frames : int
        Zero-length frames (back-to-back delimiters).  Not errors: a sender may emit a lone
        0x00 to terminate whatever partial frame the receiver holds.
    bytes_in : int
        Bytes fed in total.

    Notes
    -----
    The buffer never holds more than :data:`MAX_ENCODED_FRAME_BYTES`: a longer run without
    a delimiter is counted once as ``oversize`` and skipped up to the next 0x00.  Results and
    counts do not depend on how the stream is chunked.
    """

    def __init__(self, on_drop: Callable[[str, bytes], None] | None = None):
        self.on_drop = on_drop
        self.frames_ok = 0
        self.empty_frames = 0
        self.bytes_in = 0
        self.dropped: dict[str, int] = dict.fromkeys(DROP_REASONS, 0)
        self._buf = bytearray()
        self._skipping = False  # inside an oversize run: discard until the next delimiter

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    @property
    def buffered(self) -> int:
        """Bytes of an incomplete frame held back until its delimiter arrives."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget any partial frame (a new connection starts mid-nothing); keep the counts."""
        self._buf.clear()
        self._skipping = False

    def feed(self, data: bytes | bytearray | memoryview) -> list[Message]:
        """Consume ``data``; return the messages of every frame it completed, in order."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise TypeError(f"feed() takes bytes, not {type(data).__name__}")
        data = bytes(data)
        self.bytes_in += len(data)
        out: list[Message] = []
        buf = self._buf
        start = 0
        while True:
            end = data.find(0, start)
            if end < 0:
                break
            if self._skipping:
                self._skipping = False  # the oversize run ends here; already counted
            elif buf:
                buf += data[start:end]
                frame = bytes(buf)
                buf.clear()
                self._frame(frame, out)
            else:
                self._frame(data[start:end], out)
            start = end + 1
        if not self._skipping and start < len(data):
            buf += data[start:]
            if len(buf) > MAX_ENCODED_FRAME_BYTES:
                self._drop(DropReason.OVERSIZE, bytes(buf[:MAX_ENCODED_FRAME_BYTES]))
                buf.clear()
                self._skipping = True
        return out

    def _frame(self, frame: bytes, out: list[Message]) -> None:
        if not frame:
            self.empty_frames += 1
            return
        if len(frame) > MAX_ENCODED_FRAME_BYTES:
            self._drop(DropReason.OVERSIZE, frame[:MAX_ENCODED_FRAME_BYTES])
            return
        try:
            raw = cobs.decode(frame)
        except cobs.DecodeError:
            self._drop(DropReason.COBS, frame)
            return
        result = decode_raw(raw)
        if type(result) is str:
            self._drop(result, raw)
        else:
            self.frames_ok += 1
            out.append(result)

    def _drop(self, reason: str, frame: bytes) -> None:
        self.dropped[reason] += 1
        if self.on_drop is not None:
            self.on_drop(reason, frame)
