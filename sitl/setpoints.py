"""SET_ATTITUDE_TARGET as PX4 takes it (type_mask, quaternion checks, thrust clamp) and the
setpoint derivatives the predictive inner law uses: finite differences of the received
setpoints (xi_dot from the last two, xi_ddot from the last three), extrapolated across the hold
until the next setpoint (xi_d + xi_dot tau + xi_ddot tau^2 / 2)."""

from __future__ import annotations

import math

from offboard.frames import Vec3, q_enu_flu_from_q_ned_frd, quat_normalize, quat_to_euler_zyx, wrap_pi
from sitl.px4_modes import (
    OFFBOARD,
    TM_ALL_RATES_IGNORE,
    TM_ATTITUDE_IGNORE,
    TM_BODY_PITCH_RATE_IGNORE,
    TM_BODY_ROLL_RATE_IGNORE,
    TM_BODY_YAW_RATE_IGNORE,
    TM_THROTTLE_IGNORE,
    TM_THRUST_BODY_SET,
)
from sitl.sim_state import Setpoint, SimulationState


class SetpointIntake(SimulationState):
    """Offboard setpoints in, and their derivatives for the inner loop."""

    # ------------------------------------------------------------------ setpoints
    def setpoint(
        self,
        q_ned_frd,
        thrust: float,
        type_mask: int,
        rates_frd,
        thrust_body=None,
        stamp_ms: int | None = None,
    ) -> str | None:
        """Apply a SET_ATTITUDE_TARGET. Returns None if accepted, else why it was ignored
        (PX4 ignores such setpoints: they are not proof of life either)."""
        tm = int(type_mask)
        att_ignored = bool(tm & TM_ATTITUDE_IGNORE)
        rates_ignored = (tm & TM_ALL_RATES_IGNORE) == TM_ALL_RATES_IGNORE
        if att_ignored and rates_ignored:
            return "nothing to control (attitude and rates ignored)"
        q_enu = None
        echo = (1.0, 0.0, 0.0, 0.0)
        if not att_ignored:
            a, b, c, d = q_ned_frd
            n2 = a * a + b * b + c * c + d * d
            if not math.isfinite(n2):
                return "non-finite quaternion"
            if n2 < 1e-12:
                return "zero quaternion"
            if abs(n2 - 1.0) > 2e-3:
                self.count("setpoint_quaternion_normalised")
            echo = quat_normalize((a, b, c, d))
            q_enu = q_enu_flu_from_q_ned_frd(echo)
        rates = None
        if not att_ignored or not rates_ignored:
            r = [0.0, 0.0, 0.0]
            if rates_frd is not None:
                for i, bit in enumerate(
                    (TM_BODY_ROLL_RATE_IGNORE, TM_BODY_PITCH_RATE_IGNORE, TM_BODY_YAW_RATE_IGNORE)
                ):
                    if not tm & bit:
                        if not math.isfinite(rates_frd[i]):
                            return "non-finite body rate"
                        r[i] = float(rates_frd[i])
            if not rates_ignored:
                rates = (r[0], -r[1], -r[2])
        if tm & TM_THROTTLE_IGNORE:
            thrust_n = self.last_setpoint.thrust_norm if self.last_setpoint is not None else 0.0
        else:
            if tm & TM_THRUST_BODY_SET and thrust_body is not None:
                thrust = -float(thrust_body[2])
            if not math.isfinite(thrust):
                return "non-finite thrust"
            thrust_n = float(thrust)
            if thrust_n < 0.0 or thrust_n > 1.0:
                self.count("setpoint_thrust_clamped")
                thrust_n = min(max(thrust_n, 0.0), 1.0)
        sp = Setpoint(self.t_s, q_enu, rates, thrust_n, echo, tm)
        self.last_setpoint = sp
        if self.cfg.setpoint_delay_s > 0.0:
            self._sp_pending.append(sp)
        if q_enu is not None and self.mode == OFFBOARD:
            self._record_xi(self.t_s, quat_to_euler_zyx(q_enu), stamp_ms)
        return None

    def flown_setpoint(self) -> Setpoint | None:
        """The setpoint the inner loop flies now: the last one received, or with
        `setpoint_delay_s` the last one received at least that long ago."""
        delay = self.cfg.setpoint_delay_s
        if delay <= 0.0:
            return self.last_setpoint
        q = self._sp_pending
        t = self.t_s + 1e-9
        while q and q[0].t_s + delay <= t:
            self._sp_active = q.popleft()
        return self._sp_active

    # ------------------------------------------------------------------ setpoint derivatives
    def _record_xi(self, t: float, xi: Vec3, stamp_ms: int | None = None) -> None:
        """Setpoint history for the finite-difference derivatives. Differences are taken in the
        setpoint's own time_boot_ms when the client stamps meaningfully (strictly increasing
        from one new setpoint to the next), so delivery jitter does not become derivative
        noise, and a setpoint older than the last one (reordered on the way) is ignored here;
        otherwise (no stamps, or a stamp repeated with a new attitude) arrival times are used."""
        if stamp_ms is not None and self._stamps_ok:
            last = self._last_stamp_ms
            if last is not None and stamp_ms < last:
                return  # reordered: older than what the loop already follows
            if last is not None and stamp_ms == last and xi != self._xi0:
                self._stamps_ok = False  # the client does not stamp per setpoint
            else:
                self._last_stamp_ms = stamp_ms
                t_fd = stamp_ms / 1000.0
        if stamp_ms is None or not self._stamps_ok:
            t_fd = t
        src = "arrival" if t_fd is t else "stamp"
        if src != self._xi_src:  # two time bases never mix in one difference
            self._xi_hist.clear()
            self._xi_src = src
        self._record_xi_at(t, t_fd, xi)

    def _record_xi_at(self, t_arrival: float, t: float, xi: Vec3) -> None:
        h = self._xi_hist
        if h and t - h[-1][0] <= 1e-9:
            h[-1] = (t, xi)
        else:
            h.append((t, xi))
            if len(h) > 3:
                del h[0]
        if self.cfg.setpoint_derivatives == "fd" and len(h) >= 2:
            (t1, x1), (t2, x2) = h[-2], h[-1]
            d = t2 - t1
            rate = (wrap_pi(x2[0] - x1[0]) / d, wrap_pi(x2[1] - x1[1]) / d, wrap_pi(x2[2] - x1[2]) / d)
            acc: Vec3 = (0.0, 0.0, 0.0)
            if len(h) == 3:
                t0, x0 = h[0]
                d0 = t1 - t0
                r0 = [wrap_pi(x1[i] - x0[i]) / d0 for i in range(3)]
                dm = 0.5 * (d + d0)
                acc = ((rate[0] - r0[0]) / dm, (rate[1] - r0[1]) / dm, (rate[2] - r0[2]) / dm)
            self._xi_rate, self._xi_acc = rate, acc
        else:
            self._xi_rate = self._xi_acc = (0.0, 0.0, 0.0)
        self._xi_t0, self._xi0 = t_arrival, xi

    def _xi_reference(self) -> tuple[Vec3, Vec3, Vec3]:
        tau = self.t_s - self._xi_t0
        if tau > 0.1:  # stale stream: hold, no derivatives
            return self._xi0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        x0, r, a = self._xi0, self._xi_rate, self._xi_acc
        xi = (
            x0[0] + r[0] * tau + 0.5 * a[0] * tau * tau,
            x0[1] + r[1] * tau + 0.5 * a[1] * tau * tau,
            wrap_pi(x0[2] + r[2] * tau + 0.5 * a[2] * tau * tau),
        )
        return xi, (r[0] + a[0] * tau, r[1] + a[1] * tau, r[2] + a[2] * tau), a
