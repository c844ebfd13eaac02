"""Wire protocol between the balancer host daemon and the rig's microcontroller.

Pure codec, no I/O: message dataclasses, :func:`encode` (message -> one wire frame) and
:class:`FrameDecoder` (bytes in any chunking -> messages, never raising).  The contract a
firmware author implements is ``PROTOCOL.md`` beside this file, checked against
``vectors.json``.  Nothing here imports ``balancer_daemon``.
"""

from .frames import (
    CRC_CHECK,
    CRC_CHECK_INPUT,
    DELIMITER,
    DROP_REASONS,
    MAX_ENCODED_FRAME_BYTES,
    MAX_RAW_FRAME_BYTES,
    DropReason,
    FrameDecoder,
    crc16,
    decode_raw,
    encode,
    encode_raw,
)
from .messages import (
    ANGLE_RANGE_URAD,
    FIRMWARE_TO_HOST,
    HOST_TO_FIRMWARE,
    MESSAGE_SPECS,
    POSITION_RANGE_UM,
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    SCHEMA_TEXT,
    SESSION_TIMEOUT_S,
    Ball,
    Boot,
    Heartbeat,
    Hello,
    Identify,
    Level,
    Message,
    MessageSpec,
    ResetCause,
    Servo,
    Status,
)

__all__ = [
    "CRC_CHECK",
    "CRC_CHECK_INPUT",
    "ANGLE_RANGE_URAD",
    "DELIMITER",
    "DROP_REASONS",
    "FIRMWARE_TO_HOST",
    "HOST_TO_FIRMWARE",
    "MAX_ENCODED_FRAME_BYTES",
    "MAX_RAW_FRAME_BYTES",
    "MESSAGE_SPECS",
    "POSITION_RANGE_UM",
    "PROTOCOL_VERSION",
    "SCHEMA_HASH",
    "SCHEMA_TEXT",
    "SESSION_TIMEOUT_S",
    "Ball",
    "Boot",
    "DropReason",
    "FrameDecoder",
    "Heartbeat",
    "Hello",
    "Identify",
    "Level",
    "Message",
    "MessageSpec",
    "ResetCause",
    "Servo",
    "Status",
    "crc16",
    "decode_raw",
    "encode",
    "encode_raw",
]
