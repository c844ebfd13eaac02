"""The link's handshake: HELLO until IDENTIFY answers, and whether the answer may be trusted.

:class:`Handshake` schedules the HELLOs (one now, then one per ``timeout_s`` until an
IDENTIFY arrives) and checks an IDENTIFY against the protocol this host speaks
(:data:`PROTOCOL_VERSION`, :data:`SCHEMA_HASH`); the link does the I/O and the logging.
"""

from __future__ import annotations

import math

from firmware_protocol import PROTOCOL_VERSION, SCHEMA_HASH, Identify

__all__ = ["Handshake", "ProtocolMismatch"]


class ProtocolMismatch(Exception):
    """The firmware speaks another protocol version or message schema: refuse to run.

    ``str(exc)`` is one line saying what was expected and what was got.
    """

    def __init__(self, expected_version: int, got_version: int, expected_schema_hash: int,
                 got_schema_hash: int | None, firmware_build: int | None = None):
        self.expected_version = expected_version
        self.got_version = got_version
        self.expected_schema_hash = expected_schema_hash
        self.got_schema_hash = got_schema_hash
        self.firmware_build = firmware_build
        got_schema = "unknown" if got_schema_hash is None else f"0x{got_schema_hash:08X}"
        build = "" if firmware_build is None else f", firmware build 0x{firmware_build:08X}"
        super().__init__(
            f"firmware protocol mismatch: expected protocol version {expected_version} "
            f"schema 0x{expected_schema_hash:08X}, got version {got_version} "
            f"schema {got_schema}{build}")


class Handshake:
    """When to send HELLO, and what an IDENTIFY means.

    Parameters
    ----------
    timeout_s : float
        HELLO is resent this often until IDENTIFY answers, s.
    """

    __slots__ = ("timeout_s", "due_s", "hellos")

    def __init__(self, timeout_s: float):
        self.timeout_s = float(timeout_s)
        #: When the next HELLO is due (inf once answered), s.
        self.due_s = math.inf
        #: HELLOs sent in this handshake.
        self.hellos = 0

    def restart(self) -> None:
        """A fresh start (a new connection, a firmware that just booted): the next HELLO is
        the first, not a retry."""
        self.hellos = 0

    def hello_sent(self, now: float) -> bool:
        """A HELLO goes out at ``now``; returns whether that is worth a log line (the 2nd,
        4th, 8th ... of a handshake: say so, without a line per resend)."""
        self.due_s = now + self.timeout_s
        self.hellos += 1
        n = self.hellos
        return n > 1 and n & (n - 1) == 0

    def due(self, now: float) -> bool:
        return now >= self.due_s

    def answered(self) -> None:
        """IDENTIFY arrived and matched: no more HELLOs."""
        self.due_s = math.inf

    @staticmethod
    def mismatch(msg: Identify) -> ProtocolMismatch | None:
        """None if the IDENTIFY is of our protocol, else what is wrong with it."""
        if msg.protocol_version == PROTOCOL_VERSION and msg.schema_hash == SCHEMA_HASH:
            return None
        return ProtocolMismatch(PROTOCOL_VERSION, msg.protocol_version, SCHEMA_HASH,
                                msg.schema_hash, msg.firmware_build)

    @staticmethod
    def mismatch_in_drop(reason: str, frame: bytes) -> ProtocolMismatch | None:
        """A frame the decoder dropped for its version byte: an IDENTIFY of another protocol
        version is the answer to our HELLO from a firmware we must not talk to (HELLO is
        version-independent, see PROTOCOL.md)."""
        if reason == "version" and len(frame) >= 2 and frame[1] == Identify.TYPE_ID:
            return ProtocolMismatch(PROTOCOL_VERSION, frame[0], SCHEMA_HASH, None)
        return None
