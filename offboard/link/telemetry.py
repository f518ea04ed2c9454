"""Telemetry decoding: PX4's NED/FRD messages -> `VehicleState` in the control frame (ENU/FLU).

Pure: the decoder is fed the fields of LOCAL_POSITION_NED, ATTITUDE_QUATERNION or ODOMETRY and
returns a state (or None) without reading a clock. Every rejected sample is counted by reason:

* ``nan``          a field is NaN or infinite, or the quaternion cannot be normalised;
* ``out_of_order`` its vehicle timestamp is not later than the last accepted one of its kind
  (duplicates and reordered UDP datagrams);
* ``stale``        the position sample is more than `max_attitude_age_s` away (vehicle time)
  from the latest attitude, so the two cannot describe one instant;
* ``no_attitude``  a position arrived before any attitude.

A sample more than `clock_reset_s` (2 s) *earlier* than the last accepted one of its kind means
the autopilot's clock went back (it restarted, or an earlier sample carried a bogus future time):
the decoder forgets its history (so it can never be stuck rejecting every later sample), counts
``clock_reset`` and keeps (old, new) for `take_clock_reset()`; that sample is then judged afresh.

Controller time is the vehicle's time: ``t_s = time_boot_ms / 1000`` (or ``time_usec / 1e6``
for ODOMETRY), never the wall clock, so the same code runs in real time against PX4 and in
lockstep against the SITL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from offboard import frames
from offboard.state import VehicleState

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_FRD = 20

REJECT_REASONS = ("nan", "out_of_order", "stale", "no_attitude")
CLOCK_RESET_S = 2.0


@dataclass(slots=True)
class TelemetryCounters:
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECT_REASONS, 0))

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


def _finite(*values: float) -> bool:
    # map, not a generator: called twice per state sample, ~0.4 us less each
    return all(map(math.isfinite, values))


class TelemetryDecoder:
    """Turns position + attitude samples into `VehicleState`s, rejecting bad ones."""

    def __init__(self, max_attitude_age_s: float = 0.1) -> None:
        self.max_attitude_age_s = max_attitude_age_s
        self.counters = TelemetryCounters()
        self._att_t_s: float | None = None
        self._q_enu_flu: frames.Quat | None = None
        self._omega_flu: frames.Vec3 = (0.0, 0.0, 0.0)
        self._last_pos_t_s: float | None = None
        self._last_odom_t_s: float | None = None
        self.latest: VehicleState | None = None
        self.clock_reset_s = CLOCK_RESET_S
        self.clock_resets = 0
        self._clock_reset: tuple[float, float] | None = None

    def _went_back(self, last_s: float | None, t_s: float) -> bool:
        """If `t_s` is far before `last_s`: forget the history and note the reset."""
        if last_s is None or not (t_s < last_s - self.clock_reset_s):
            return False
        self.clock_resets += 1
        self._clock_reset = (last_s, t_s)
        self._att_t_s = None
        self._q_enu_flu = None
        self._last_pos_t_s = None
        self._last_odom_t_s = None
        return True

    def take_clock_reset(self) -> tuple[float, float] | None:
        """(last time, new time) of a clock reset since the last call, else None."""
        r, self._clock_reset = self._clock_reset, None
        return r

    def _reject(self, reason: str) -> None:
        self.counters.rejected[reason] += 1

    def attitude_quaternion(
        self,
        time_boot_ms: int,
        q_ned_frd: tuple[float, float, float, float],
        rates_frd_rad_s: tuple[float, float, float],
    ) -> bool:
        """ATTITUDE_QUATERNION (q1..q4 = w,x,y,z, body FRD -> NED). True if accepted."""
        t_s = time_boot_ms / 1000.0
        if not _finite(*q_ned_frd, *rates_frd_rad_s):
            self._reject("nan")
            return False
        self._went_back(self._att_t_s, t_s)
        if self._att_t_s is not None and t_s < self._att_t_s:
            self._reject("out_of_order")
            return False
        try:
            q = frames.q_enu_flu_from_q_ned_frd(q_ned_frd)
        except ValueError:
            self._reject("nan")
            return False
        self._att_t_s = t_s
        self._q_enu_flu = q
        self._omega_flu = frames.frd_to_flu(rates_frd_rad_s)
        return True

    def local_position_ned(
        self, time_boot_ms: int, p_ned_m: tuple[float, float, float], v_ned_m_s: tuple[float, float, float]
    ) -> VehicleState | None:
        """LOCAL_POSITION_NED -> a state with the latest attitude, or None (rejected)."""
        t_s = time_boot_ms / 1000.0
        if not _finite(*p_ned_m, *v_ned_m_s):
            self._reject("nan")
            return None
        self._went_back(self._last_pos_t_s, t_s)
        if self._last_pos_t_s is not None and t_s <= self._last_pos_t_s:
            self._reject("out_of_order")
            return None
        if self._q_enu_flu is None or self._att_t_s is None:
            self._reject("no_attitude")
            return None
        if abs(t_s - self._att_t_s) > self.max_attitude_age_s:
            self._reject("stale")
            return None
        self._last_pos_t_s = t_s
        state = VehicleState(
            t_s=t_s,
            p_enu_m=frames.ned_to_enu(p_ned_m),
            v_enu_m_s=frames.ned_to_enu(v_ned_m_s),
            q_enu_flu=self._q_enu_flu,
            omega_flu_rad_s=self._omega_flu,
        )
        self.counters.accepted += 1
        self.latest = state
        return state

    def odometry(
        self,
        time_usec: int,
        frame_id: int,
        child_frame_id: int,
        p_m: tuple[float, float, float],
        q_ned_frd: tuple[float, float, float, float],
        v_m_s: tuple[float, float, float],
        rates_frd_rad_s: tuple[float, float, float],
    ) -> VehicleState | None:
        """ODOMETRY -> state. Position must be in LOCAL_NED (or LOCAL_FRD, taken as NED);
        velocity is in `child_frame_id`: BODY_FRD (PX4's choice) is rotated into NED."""
        t_s = time_usec / 1e6
        if not _finite(*p_m, *q_ned_frd, *v_m_s, *rates_frd_rad_s):
            self._reject("nan")
            return None
        self._went_back(self._last_odom_t_s, t_s)
        if self._last_odom_t_s is not None and t_s <= self._last_odom_t_s:
            self._reject("out_of_order")
            return None
        try:
            q_ned = frames.quat_normalize(q_ned_frd)
        except ValueError:
            self._reject("nan")
            return None
        if child_frame_id in (MAV_FRAME_BODY_FRD, MAV_FRAME_BODY_NED):
            v_ned = frames.quat_rotate(q_ned, v_m_s)
        else:
            v_ned = (float(v_m_s[0]), float(v_m_s[1]), float(v_m_s[2]))
        self._last_odom_t_s = t_s
        state = VehicleState(
            t_s=t_s,
            p_enu_m=frames.ned_to_enu(p_m),
            v_enu_m_s=frames.ned_to_enu(v_ned),
            q_enu_flu=frames.q_enu_flu_from_q_ned_frd(q_ned),
            omega_flu_rad_s=frames.frd_to_flu(rates_frd_rad_s),
        )
        self.counters.accepted += 1
        self.latest = state
        return state
