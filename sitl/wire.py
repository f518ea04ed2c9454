"""The SITL's fast MAVLink 2 framing: the shared code lives in `offboard.link.framing` (the
daemon's setpoint path uses it too; sitl may import offboard, never the reverse)."""

from __future__ import annotations

from offboard.link.framing import FORMATS, IFLAG_SIGNED, Framer, FrameSigner, MessageFormat, crc_mcrf4xx

__all__ = ["FORMATS", "IFLAG_SIGNED", "FrameSigner", "Framer", "MessageFormat", "crc_mcrf4xx"]
