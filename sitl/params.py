"""The SITL's PX4 parameters: names, types and defaults as PX4 has them.

Only parameters the SITL actually uses are served. Indices are dense and alphabetical (0..N-1)
and `param_count` is N, so PARAM_REQUEST_LIST returns a complete set (deliberate difference: the
recorded PX4 has 904 parameters, e.g. MPC_THR_HOVER at index 597). INT32 values travel bytewise
(the int's four bytes read as a float), as PX4 (capability PARAM_ENCODE_BYTEWISE) does.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

REAL32 = 9  # MAV_PARAM_TYPE_REAL32
INT32 = 6  # MAV_PARAM_TYPE_INT32


@dataclass(frozen=True, slots=True)
class ParamSpec:
    name: str
    type: int
    default: float
    lo: float
    hi: float
    doc: str


SPECS: tuple[ParamSpec, ...] = tuple(
    sorted(
        (
            ParamSpec(
                "COM_DISARM_LAND", REAL32, 2.0, -1.0, 20.0, "auto-disarm delay after landing, s (<0 off)"
            ),
            ParamSpec(
                "COM_DISARM_PRFLT",
                REAL32,
                10.0,
                -1.0,
                100.0,
                "auto-disarm if armed but never took off, s (<0 off)",
            ),
            ParamSpec(
                "COM_OBL_RC_ACT",
                INT32,
                0,
                0,
                7,
                "offboard-loss action: 0 Position (descends without RC), 1 Altitude, 2 Manual, 3 Return (flown as Land), 4 Land, 5 Hold, 6 Terminate, 7 Disarm",
            ),
            ParamSpec("COM_OF_LOSS_T", REAL32, 1.0, 0.0, 60.0, "offboard setpoint loss timeout, s"),
            ParamSpec("MIS_TAKEOFF_ALT", REAL32, 2.5, 0.0, 100.0, "takeoff altitude above home, m"),
            ParamSpec("MPC_LAND_CRWL", REAL32, 0.3, 0.1, 10.0, "landing crawl speed below 1 m, m/s"),
            ParamSpec("MPC_LAND_SPEED", REAL32, 0.7, 0.1, 10.0, "landing descent speed, m/s"),
            ParamSpec(
                "MPC_THR_HOVER", REAL32, 0.5, 0.1, 0.8, "hover thrust the controllers assume (normalized)"
            ),
            ParamSpec("MPC_THR_MAX", REAL32, 1.0, 0.0, 1.0, "maximum collective thrust (normalized)"),
            ParamSpec(
                "MPC_THR_MIN", REAL32, 0.12, 0.05, 1.0, "minimum collective thrust in flight (normalized)"
            ),
            ParamSpec("MPC_TILTMAX_AIR", REAL32, 45.0, 20.0, 89.0, "maximum tilt in air, deg"),
            ParamSpec("MPC_TKO_SPEED", REAL32, 1.5, 1.0, 5.0, "takeoff climb rate, m/s"),
            ParamSpec("MPC_XY_VEL_MAX", REAL32, 12.0, 0.0, 20.0, "maximum horizontal velocity, m/s"),
            ParamSpec("MPC_Z_VEL_MAX_DN", REAL32, 1.5, 0.5, 4.0, "maximum descent velocity, m/s"),
            ParamSpec("MPC_Z_VEL_MAX_UP", REAL32, 3.0, 0.5, 8.0, "maximum climb velocity, m/s"),
            ParamSpec(
                "SYS_AUTOSTART", INT32, 10040, 0, 9999999, "airframe id (10040 = sihsim_quadx, as recorded)"
            ),
        ),
        key=lambda s: s.name,
    )
)

INDEX = {s.name: i for i, s in enumerate(SPECS)}


def encode_value(spec: ParamSpec, value: float) -> float:
    """Wire float of a parameter value (INT32 bytewise)."""
    if spec.type == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(spec: ParamSpec, wire: float, wire_type: int) -> float | None:
    """Value from a PARAM_SET (None if unusable: non-finite, out of range, wrong type)."""
    if spec.type == INT32:
        if wire_type == INT32:
            v = float(struct.unpack("<i", struct.pack("<f", wire))[0])
        elif math.isfinite(wire) and float(wire).is_integer():
            v = float(wire)
        else:
            return None
    else:
        if not math.isfinite(wire):
            return None
        v = float(struct.unpack("<f", struct.pack("<f", wire))[0])
    if not spec.lo <= v <= spec.hi:
        return None
    return v


class ParamStore:
    def __init__(self, overrides: dict[str, float] | None = None) -> None:
        self.values = {s.name: float(s.default) for s in SPECS}
        for k, v in (overrides or {}).items():
            self.values[k] = float(v)

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def spec(self, name: str) -> ParamSpec | None:
        i = INDEX.get(name)
        return None if i is None else SPECS[i]
