"""Message schema of the balancer wire protocol: dataclasses, fixed-point fields, type table.

Everything a frame carries is declared once here, in :data:`MESSAGE_SPECS`.  The encoder,
the decoder, the canonical schema text (and so :data:`SCHEMA_HASH`), PROTOCOL.md's tables and
the golden vectors are all derived from that one table, so they cannot drift apart.

Fields are SI floats on the Python side and fixed-point integers on the wire.  A decoded float
is ``count / counts_per_unit`` (the nearest double to an exact multiple of the LSB); encoding
rounds to the nearest count (ties to even, like C's ``lrint``) and refuses, with a
``ValueError`` naming the message, field, value and range, anything non-finite or outside the
field's wire range.  Nothing in this module does I/O.
"""

from __future__ import annotations

import binascii
import dataclasses
import math
import numbers
import operator
import struct
from dataclasses import dataclass
from collections.abc import Callable
from typing import Any, ClassVar

__all__ = [
    "PROTOCOL_VERSION",
    "SCHEMA_HASH",
    "SCHEMA_TEXT",
    "SESSION_TIMEOUT_S",
    "ANGLE_RANGE_URAD",
    "POSITION_RANGE_UM",
    "ResetCause",
    "Message",
    "Boot",
    "Identify",
    "Ball",
    "Status",
    "Hello",
    "Servo",
    "servo_command",
    "Level",
    "Heartbeat",
    "MessageSpec",
    "MESSAGE_SPECS",
    "SPEC_BY_TYPE_ID",
    "SPEC_BY_CLASS",
    "FIRMWARE_TO_HOST",
    "HOST_TO_FIRMWARE",
]

#: Protocol version carried in byte 0 of every frame header.  Bumped on any change that an
#: old peer would misread; a peer drops frames of another version (HELLO excepted, see spec).
PROTOCOL_VERSION = 1

#: Seconds without any valid host frame after which the firmware ends its session (stops
#: streaming BALL/STATUS and goes quiet again).  A protocol constant, not a setting: the host
#: keeps a session alive with HEARTBEAT when it has nothing else to send.
SESSION_TIMEOUT_S = 1.0

#: SERVO angles beyond this magnitude (pi/2 rounded to the nearest micro-radian, a hobby
#: servo's whole half-travel) are not valid on the wire: such a value can only be a bug, so
#: it is refused rather than clamped.
ANGLE_RANGE_URAD = 1_570_796

#: Ball coordinates beyond +-1 m are not valid on the wire: no plate is that big.
POSITION_RANGE_UM = 1_000_000

FIRMWARE_TO_HOST = "fw->host"
HOST_TO_FIRMWARE = "host->fw"


class ResetCause:
    """Values of :attr:`Boot.reset_cause` (u8); firmware maps its MCU's reset flags to these."""

    UNKNOWN = 0
    POWER_ON = 1
    EXTERNAL_PIN = 2  # reset button, or DTR toggled by a host opening a USB-CDC port
    BROWN_OUT = 3
    HARDWARE_WATCHDOG = 4  # the MCU's own watchdog (a firmware hang), not the command watchdog
    SOFTWARE = 5


# --------------------------------------------------------------------------------------------
# Wire field kinds.  Each maps one struct code to one or more dataclass attributes.
# --------------------------------------------------------------------------------------------

_INT_RANGES = {
    "B": (0, 0xFF),
    "H": (0, 0xFFFF),
    "I": (0, 0xFFFF_FFFF),
    "b": (-0x80, 0x7F),
    "h": (-0x8000, 0x7FFF),
    "i": (-0x8000_0000, 0x7FFF_FFFF),
}
_C_TYPES = {"B": "u8", "H": "u16", "I": "u32", "b": "i8", "h": "i16", "i": "i32"}


def _is_zero_or_one(value: Any) -> bool:
    """numpy bools and the integers 0/1 count as bools; floats and anything else do not."""
    if isinstance(value, float):
        return False
    try:
        return bool(value in (0, 1))
    except Exception:  # e.g. an array: ambiguous truth value
        return False


def _fail(owner: str, attr: str, value: Any, why: str) -> ValueError:
    return ValueError(f"cannot encode {owner}.{attr}={value!r}: {why}")


@dataclass(frozen=True)
class Scaled:
    """An SI float carried as a fixed-point integer count.

    Parameters
    ----------
    attr : str
        Dataclass attribute (SI, name carries the unit, e.g. ``x_m``).
    fmt : str
        struct code of the wire integer (``i`` int32, ``I`` uint32 ...).
    counts_per_unit : int
        Wire counts per SI unit, an integer so that decoding is one exact division
        (1_000_000 for micrometres per metre).
    wire_unit : str
        Name of one count (``um``, ``urad``), used in docs and error messages.
    si_unit : str
        The SI unit of the Python value (``m``, ``rad``), for error messages.
    lo, hi : int or None
        Valid count range if narrower than the integer type (None: the type's range).
    """

    EXPANDS: ClassVar[bool] = False  # decodes to one attribute value

    attr: str
    fmt: str
    counts_per_unit: int
    wire_unit: str
    si_unit: str
    lo: int | None = None
    hi: int | None = None

    @property
    def attrs(self) -> tuple[str, ...]:
        return (self.attr,)

    @property
    def bounds(self) -> tuple[int, int]:
        tlo, thi = _INT_RANGES[self.fmt]
        return (tlo if self.lo is None else self.lo, thi if self.hi is None else self.hi)

    def encoder(self, owner: str) -> Callable[[Any], int]:
        """Return ``message -> count``; ``owner`` (the class name) is for error messages."""
        get = operator.attrgetter(self.attr)
        k = self.counts_per_unit
        lo, hi = self.bounds
        # NaN and +-inf fail these comparisons, so one test covers finiteness and range.
        lo_limit, hi_limit = lo - 0.5, hi + 0.5

        def encode_field(message: Any) -> int:
            value = get(message)
            x = value if type(value) is float else self._as_float(owner, value)
            scaled = x * k
            if lo_limit <= scaled <= hi_limit:
                count = round(scaled)
                if lo <= count <= hi:
                    return count
            raise self._range_error(owner, value)

        return encode_field

    def _as_float(self, owner: str, value: Any) -> float:
        if isinstance(value, bool):
            raise _fail(owner, self.attr, value, f"expected a number in {self.si_unit}, got a bool")
        if not isinstance(value, numbers.Real):  # float("0.1") would accept a string
            raise _fail(owner, self.attr, value, f"expected a number in {self.si_unit}")
        return float(value)

    def _range_error(self, owner: str, value: Any) -> ValueError:
        if not math.isfinite(float(value)):
            return _fail(owner, self.attr, value, "value is not finite")
        lo, hi = self.bounds
        k = self.counts_per_unit
        return _fail(
            owner,
            self.attr,
            value,
            f"outside the wire range [{lo / k:.9g}, {hi / k:.9g}] {self.si_unit} "
            f"({_C_TYPES[self.fmt]} {self.wire_unit} in [{lo}, {hi}])",
        )

    def decoder(self) -> Callable[[int], float]:
        """Return ``count -> SI float``, raising ValueError outside the valid range."""
        k = self.counts_per_unit
        lo, hi = self.bounds
        if (lo, hi) == _INT_RANGES[self.fmt]:
            return lambda count: count / k

        def decode_field(count: int) -> float:
            if lo <= count <= hi:
                return count / k
            raise ValueError(f"{self.attr} count {count} outside [{lo}, {hi}]")

        return decode_field

    def canonical(self) -> str:
        lo, hi = self.bounds
        return f"{self.attr}:{self.fmt}:{self.wire_unit}:/{self.counts_per_unit}:[{lo},{hi}]"


@dataclass(frozen=True)
class Integer:
    """A plain integer; ``wrap`` fields (counters, clocks) are taken modulo 2**bits on encode.

    Wrapping exists so that a sender may keep an unbounded Python counter (a simulated
    firmware's clock in microseconds) and still produce the u32 the spec asks for; a
    non-wrapping field refuses out-of-range values instead.
    """

    EXPANDS: ClassVar[bool] = False  # decodes to one attribute value

    attr: str
    fmt: str
    wrap: bool = False
    unit: str = "1"

    @property
    def attrs(self) -> tuple[str, ...]:
        return (self.attr,)

    @property
    def bounds(self) -> tuple[int, int]:
        return _INT_RANGES[self.fmt]

    def encoder(self, owner: str) -> Callable[[Any], int]:
        """Return ``message -> count``; ``owner`` (the class name) is for error messages."""
        get = operator.attrgetter(self.attr)
        lo, hi = self.bounds
        wrap = self.wrap  # only unsigned fields wrap, so the mask is the type's maximum

        def encode_field(message: Any) -> int:
            value = get(message)
            n = value if type(value) is int else self._as_int(owner, value)
            if wrap:
                return n & hi
            if lo <= n <= hi:
                return n
            raise _fail(owner, self.attr, value, f"outside [{lo}, {hi}] ({_C_TYPES[self.fmt]})")

        return encode_field

    def _as_int(self, owner: str, value: Any) -> int:
        if isinstance(value, bool):
            raise _fail(owner, self.attr, value, "expected an integer, got a bool")
        try:
            return operator.index(value)  # accepts numpy integers, refuses floats
        except TypeError:
            raise _fail(owner, self.attr, value, "expected an integer") from None

    def decoder(self) -> None:
        """None: the wire integer is the value (the decoder skips the call)."""
        return None

    def canonical(self) -> str:
        return f"{self.attr}:{self.fmt}:{self.unit}{':wrap' if self.wrap else ''}"


@dataclass(frozen=True)
class Flags:
    """Booleans packed into one u8, first attribute in bit 0; unused bits must be 0.

    Decoding refuses set reserved bits: a peer that sets them speaks a schema we do not
    know, and guessing what a new bit means is exactly the wrong-command failure to avoid.
    """

    EXPANDS: ClassVar[bool] = True  # decodes to a tuple, one bool per attribute

    names: tuple[str, ...]
    fmt: str = "B"

    @property
    def attrs(self) -> tuple[str, ...]:
        return self.names

    def encoder(self, owner: str) -> Callable[[Any], int]:
        """Return ``message -> flag byte``; only bools (or 0/1 integers) are accepted."""
        getters = [(operator.attrgetter(name), name, 1 << bit) for bit, name in enumerate(self.names)]

        def encode_field(message: Any) -> int:
            byte = 0
            for get, name, mask in getters:
                value = get(message)
                if value is True:
                    byte |= mask
                elif value is not False:
                    if not _is_zero_or_one(value):
                        raise _fail(owner, name, value, "expected a bool")
                    if value:
                        byte |= mask
            return byte

        return encode_field

    def decoder(self) -> Callable[[int], tuple]:
        """Return ``byte -> tuple of bools``, raising ValueError on reserved bits."""
        n = len(self.names)

        def decode_field(byte: int) -> tuple:
            if byte >> n:
                raise ValueError(f"reserved flag bits set in 0x{byte:02X}")
            return tuple([bool(byte >> bit & 1) for bit in range(n)])

        return decode_field

    def canonical(self) -> str:
        return "flags:B:" + ",".join(self.names)


# --------------------------------------------------------------------------------------------
# Messages.  Every dataclass ends with `seq`, the header sequence number (u16, wrapping).
# --------------------------------------------------------------------------------------------


class Message:
    """Base class of every wire message (frozen dataclasses below).

    Class attributes, filled from the type table at import: ``TYPE_ID`` (u8 header type),
    ``NAME`` (spec name) and ``DIRECTION`` (``"fw->host"`` or ``"host->fw"``).
    """

    __slots__ = ()
    TYPE_ID: ClassVar[int]
    NAME: ClassVar[str]
    DIRECTION: ClassVar[str]
    seq: int


@dataclass(frozen=True, slots=True)
class Boot(Message):
    """Firmware has just reset (sent once per reset, before anything else)."""

    reset_cause: int = 0  # ResetCause value
    firmware_build: int = 0  # build number or VCS short hash, opaque to the host
    seq: int = 0


@dataclass(frozen=True, slots=True)
class Identify(Message):
    """Answer to HELLO: who the firmware is and the limits it enforces."""

    protocol_version: int
    schema_hash: int
    firmware_build: int
    grid_pitch_m: float
    grid_beams_x: int
    grid_beams_y: int
    servo_angle_max_rad: float
    servo_slew_max_rad_s: float
    watchdog_s: float
    scan_rate_hz: float
    seq: int = 0


@dataclass(frozen=True, slots=True)
class Ball(Message):
    """One IR grid scan: ball position from the plate centre, SI metres."""

    sensor_time_us: int  # firmware clock when the scan finished, u32 wrapping
    x_m: float
    y_m: float
    ball_present: bool
    beam_count: int  # interrupted beams, x and y together: 0 = none, a crude quality figure
    seq: int = 0


@dataclass(frozen=True, slots=True)
class Status(Message):
    """Firmware state flags and counters (periodic, and at once on any flag change)."""

    watchdog_tripped: bool
    servo_fault: bool
    level_active: bool
    bad_frames_rx: int  # frames the firmware dropped since boot, u32 wrapping
    commands_rejected: int  # valid frames whose command was refused, u32 wrapping
    seq: int = 0


@dataclass(frozen=True, slots=True)
class Hello(Message):
    """Host asks for IDENTIFY and (re)starts the firmware's session."""

    seq: int = 0


@dataclass(frozen=True, slots=True)
class Servo(Message):
    """Servo angle command, radians from the level pose; feeds the firmware watchdog."""

    phi_x_rad: float
    phi_y_rad: float
    seq: int = 0


def servo_command(phi_x_rad: float, phi_y_rad: float, *, _new=object.__new__, _cls=Servo,
                  _x=Servo.phi_x_rad.__set__, _y=Servo.phi_y_rad.__set__,
                  _seq=Servo.seq.__set__) -> Servo:
    """``Servo(phi_x_rad, phi_y_rad)`` (``seq`` 0), equal to what the constructor builds, in
    about half its time: the frozen dataclass's ``__init__`` sets each field through a
    looked-up ``object.__setattr__``; this sets the slots directly.  For a sender that
    builds one every tick (the control loop)."""
    m = _new(_cls)
    _x(m, phi_x_rad)
    _y(m, phi_y_rad)
    _seq(m, 0)
    return m


@dataclass(frozen=True, slots=True)
class Level(Message):
    """Go to the level (safe) pose now and hold it until the next valid SERVO."""

    seq: int = 0


@dataclass(frozen=True, slots=True)
class Heartbeat(Message):
    """Keeps the session alive while the host sends no SERVO; does NOT feed the watchdog."""

    seq: int = 0


# --------------------------------------------------------------------------------------------
# The type table.
# --------------------------------------------------------------------------------------------

HEADER = struct.Struct("<BBHB")  # version, type, seq, payload length
CRC = struct.Struct("<H")


@dataclass(frozen=True)
class MessageSpec:
    """One row of the type table: wire type id, direction and payload layout of a class."""

    cls: type
    type_id: int
    direction: str
    fields: tuple

    @property
    def name(self) -> str:
        return self.cls.NAME

    @property
    def payload_fmt(self) -> str:
        return "".join(f.fmt for f in self.fields)

    @property
    def payload_size(self) -> int:
        return struct.calcsize("<" + self.payload_fmt)

    def canonical(self) -> str:
        body = " ".join(f.canonical() for f in self.fields) or "-"
        return f"0x{self.type_id:02X} {self.name} {self.direction} {self.payload_size} {body}"


_UM = dict(counts_per_unit=1_000_000, wire_unit="um", si_unit="m")
_URAD = dict(counts_per_unit=1_000_000, wire_unit="urad", si_unit="rad")

MESSAGE_SPECS: tuple[MessageSpec, ...] = (
    MessageSpec(Boot, 0x01, FIRMWARE_TO_HOST, (
        Integer("reset_cause", "B"),
        Integer("firmware_build", "I"),
    )),
    MessageSpec(Identify, 0x02, FIRMWARE_TO_HOST, (
        Integer("protocol_version", "B"),
        Integer("schema_hash", "I"),
        Integer("firmware_build", "I"),
        Scaled("grid_pitch_m", "I", **_UM),
        Integer("grid_beams_x", "H"),
        Integer("grid_beams_y", "H"),
        Scaled("servo_angle_max_rad", "I", **_URAD, hi=ANGLE_RANGE_URAD),
        Scaled("servo_slew_max_rad_s", "I", counts_per_unit=1_000_000, wire_unit="urad/s",
               si_unit="rad/s"),
        Scaled("watchdog_s", "I", counts_per_unit=1_000_000, wire_unit="us", si_unit="s"),
        Scaled("scan_rate_hz", "I", counts_per_unit=1_000, wire_unit="mHz", si_unit="Hz"),
    )),
    MessageSpec(Ball, 0x03, FIRMWARE_TO_HOST, (
        Integer("sensor_time_us", "I", wrap=True, unit="us"),
        Scaled("x_m", "i", **_UM, lo=-POSITION_RANGE_UM, hi=POSITION_RANGE_UM),
        Scaled("y_m", "i", **_UM, lo=-POSITION_RANGE_UM, hi=POSITION_RANGE_UM),
        Flags(("ball_present",)),
        Integer("beam_count", "B"),
    )),
    MessageSpec(Status, 0x04, FIRMWARE_TO_HOST, (
        Flags(("watchdog_tripped", "servo_fault", "level_active")),
        Integer("bad_frames_rx", "I", wrap=True),
        Integer("commands_rejected", "I", wrap=True),
    )),
    MessageSpec(Hello, 0x81, HOST_TO_FIRMWARE, ()),
    MessageSpec(Servo, 0x82, HOST_TO_FIRMWARE, (
        Scaled("phi_x_rad", "i", **_URAD, lo=-ANGLE_RANGE_URAD, hi=ANGLE_RANGE_URAD),
        Scaled("phi_y_rad", "i", **_URAD, lo=-ANGLE_RANGE_URAD, hi=ANGLE_RANGE_URAD),
    )),
    MessageSpec(Level, 0x83, HOST_TO_FIRMWARE, ()),
    MessageSpec(Heartbeat, 0x84, HOST_TO_FIRMWARE, ()),
)

_NAMES = {Boot: "BOOT", Identify: "IDENTIFY", Ball: "BALL", Status: "STATUS",
          Hello: "HELLO", Servo: "SERVO", Level: "LEVEL", Heartbeat: "HEARTBEAT"}

for _spec in MESSAGE_SPECS:
    _spec.cls.TYPE_ID = _spec.type_id
    _spec.cls.NAME = _NAMES[_spec.cls]
    _spec.cls.DIRECTION = _spec.direction
    # The decoder builds messages positionally, so wire order must be dataclass order.
    _wire_attrs = tuple(a for f in _spec.fields for a in f.attrs)
    _class_attrs = tuple(f.name for f in dataclasses.fields(_spec.cls))
    assert _wire_attrs + ("seq",) == _class_attrs, (_spec.cls, _wire_attrs, _class_attrs)
    assert _spec.payload_size <= 247  # a raw frame stays <= 254 bytes: one COBS block run

SPEC_BY_TYPE_ID: dict[int, MessageSpec] = {s.type_id: s for s in MESSAGE_SPECS}
SPEC_BY_CLASS: dict[type, MessageSpec] = {s.cls: s for s in MESSAGE_SPECS}


def _schema_text() -> str:
    lines = [
        f"balancer-wire {PROTOCOL_VERSION}",
        "frame cobs(header payload crc) 0x00",
        "header <BBHB version type seq length",
        "crc crc16/ccitt-false <H header+payload",
    ]
    lines += [spec.canonical() for spec in MESSAGE_SPECS]
    return "\n".join(lines) + "\n"


#: Canonical text of the whole schema (header, CRC, every message and field with its
#: format, unit, scale and range).  PROTOCOL.md quotes it verbatim.
SCHEMA_TEXT: str = _schema_text()

#: CRC-32 (zlib/IEEE, ``binascii.crc32``) of the ASCII :data:`SCHEMA_TEXT`.  Any schema change
#: changes it; firmware reports its own in IDENTIFY and the host refuses a mismatch.
SCHEMA_HASH: int = binascii.crc32(SCHEMA_TEXT.encode("ascii")) & 0xFFFF_FFFF
