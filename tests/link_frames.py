"""Frames the link tests feed their links (a helper module, not a test file)."""

from __future__ import annotations

from firmware_protocol import PROTOCOL_VERSION, SCHEMA_HASH, Identify


def identify(**changes) -> Identify:
    """An IDENTIFY the reference link accepts; ``changes`` override its fields."""
    fields = dict(protocol_version=PROTOCOL_VERSION, schema_hash=SCHEMA_HASH,
                  firmware_build=0x00010203, grid_pitch_m=0.0025, grid_beams_x=40,
                  grid_beams_y=40, servo_angle_max_rad=0.6, servo_slew_max_rad_s=6.0,
                  watchdog_s=0.1, scan_rate_hz=200.0)
    fields.update(changes)
    return Identify(**fields)
