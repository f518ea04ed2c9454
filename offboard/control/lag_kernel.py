"""The offset-free law's per-step state update, compiled (`offboard.jit`): the velocity
consistency filter, the observer (velocity, disturbance, drag), the lag filter of the achieved
acceleration, the setpoint history, the dead-time prediction with its weights, the reference at
the same instant and the law's demand u*. `offboard.control.offset_free.OffsetFreeLaw` keeps all of
it in one float64 array (`Memory`) and calls `predict_kernel` and `demand_kernel` once per step,
`remember_kernel` after the projection; the maths is the module doc's there.
"""

from __future__ import annotations

import math

import numpy as np

from offboard.control.rows import (
    INVALID,
    O_N,
    O_Q,
    O_THRUST,
    O_U,
    R_STATUS,
    R_THRUST_LIM,
    R_TILT_LIM,
    constrain_kernel,
    settle_kernel,
)
from offboard.jit import njit

#: a gap in the samples longer than this restarts the observer's velocity estimate (s)
GAP_S = 0.25
#: bound on the differenced reference jerk (m/s^3): a reference switch is not a jerk
JERK_MAX = 50.0
#: the vehicle counts as resting on the ground below the reset altitude + this (m)
GROUND_BAND_M = 0.2
#: bound on the velocity-consistency filter's bias estimate (m/s)
VB_MAX = 2.0
#: setpoints the history holds (those sent within the dead time, and the one in force): 2,048 is a
#: setpoint rate of 17 kHz at a 0.12 s dead time
HIST_CAP = 2048

# parameters
M_TAU, M_DELAY, M_H, M_L1, M_L2, M_B1, M_B2, M_GAMMA, M_DMAX, M_CMAX = range(10)
M_VBIAS_ON, M_OBSERVE = 10, 11
# state
M_T, M_A, M_VH, M_D, M_C = 12, 13, 16, 19, 22  # t (NaN: no sample yet), a, v_hat, d_hat, c_hat
M_ADP_OK, M_ADP, M_JERK, M_GROUND_Z, M_AIRBORNE, M_LIMITED = 23, 24, 27, 30, 31, 32
M_HOLD_GROUND, M_SPAN, M_SPAN_K, M_PH, M_VB, M_VRAW = 33, 34, 35, 38, 41, 44
M_HN, M_WN = 47, 48  # setpoints in the history, entries in the weights cache
# the step's outputs: predicted p, v, a; reference p, v, a; jerk; d_hat; c_hat; u*; D
M_Q, M_W, M_AP, M_RP, M_RV, M_RA, M_J, M_DH, M_CH, M_U, M_DT = 49, 52, 55, 58, 61, 64, 67, 70, 73, 74, 77
M_HEAD = 80
M_HIST = M_HEAD  # HIST_CAP x 4: (t, ux, uy, uz) per setpoint
M_WKEY = M_HIST + 4 * HIST_CAP  # HIST_CAP + 1 relative bounds of the cached weights
M_WGT = M_WKEY + HIST_CAP + 1  # (HIST_CAP + 1) x 3 cached weights
M_N = M_WGT + 3 * (HIST_CAP + 1)


def new_memory(
    tau: float, delay: float, h: float, l1: float, l2: float, b1: float, b2: float,
    gamma: float, dmax: float, cmax: float, vbias_on: bool, observe: bool,
) -> np.ndarray:  # fmt: skip
    """A law's memory with these parameters (state as after `reset_memory`)."""
    m = np.zeros(M_N)
    m[M_TAU : M_OBSERVE + 1] = (
        tau,
        delay,
        h,
        l1,
        l2,
        b1,
        b2,
        gamma,
        dmax,
        cmax,
        float(vbias_on),
        float(observe),
    )
    return m


@njit
def reset_memory(m: np.ndarray, drag_per_s: float, on_ground: bool) -> None:
    """Forget the estimates and the setpoint history (a new flight): the one setpoint in force
    is zero since ever."""
    m[M_T] = math.nan
    for i in range(M_A, M_HEAD):
        m[i] = 0.0
    m[M_C] = drag_per_s
    m[M_HOLD_GROUND] = 1.0 if on_ground else 0.0
    m[M_GROUND_Z] = -math.inf
    m[M_SPAN] = -1.0
    m[M_HIST], m[M_HIST + 1], m[M_HIST + 2], m[M_HIST + 3] = -math.inf, 0.0, 0.0, 0.0
    m[M_HN] = 1.0


@njit
def _free(p: float, v: float, a: float, span: float, tau: float) -> tuple[float, float, float]:
    """(position, velocity, acceleration) weights after `span` s of free response (no input)
    of the lag a' = -a / tau from (p, v, a): v' = a, p' = v."""
    if span <= 0.0:
        return (p, v, a)
    if tau > 0.0:
        f = math.exp(-span / tau)
        i1 = tau * (1.0 - f)
        return (p + v * span + a * tau * (span - i1), v + a * i1, a * f)
    return (p + v * span, v, 0.0)


@njit
def _lag_terms(m: np.ndarray, span: float) -> tuple[float, float, float]:
    """exp(-span/tau), int_0^span e^{-s/tau} ds, and its integral (cached for a repeated span:
    at a steady sample rate every pending segment has the same length)."""
    if abs(span - m[M_SPAN]) < 1e-7:
        return m[M_SPAN_K], m[M_SPAN_K + 1], m[M_SPAN_K + 2]
    tau = m[M_TAU]
    if tau > 0.0:
        f = math.exp(-span / tau)
        i1 = tau * (1.0 - f)
        k0, k1, k2 = f, i1, tau * (span - i1)
    else:
        k0, k1, k2 = 0.0, 0.0, 0.0
    m[M_SPAN] = span
    m[M_SPAN_K], m[M_SPAN_K + 1], m[M_SPAN_K + 2] = k0, k1, k2
    return k0, k1, k2


@njit
def pred_weights_kernel(m: np.ndarray, t_eff: float, t: float) -> int:
    """Weights (position, velocity, acceleration) of the achieved acceleration a(t_eff) (entry
    0) and of each setpoint in the history (entries 1..n; setpoint k acts from its send time,
    shifted by the delay, until the next one) in the state predicted from t_eff to t through the
    first-order lag, into the cache m[M_WGT:]; returns n + 1. O(n): setpoint k is forced through
    its own segment from rest, then evolves freely to t. Cached on the whole send pattern: the
    weights depend only on the bounds relative to t, so a steady rate repeats them."""
    n = int(m[M_HN])
    nb = n + 1
    old_n = int(m[M_WN])
    same = old_n == nb
    if same:
        for k in range(nb):
            b = t_eff if k == 0 else (t if k == n else m[M_HIST + 4 * k])
            if not abs((t - b) - m[M_WKEY + k]) < 1e-7:
                same = False
                break
    if same:
        return nb
    tau = m[M_TAU]
    for k in range(nb):
        b = t_eff if k == 0 else (t if k == n else m[M_HIST + 4 * k])
        m[M_WKEY + k] = t - b
    w0, w1, w2 = _free(0.0, 0.0, 1.0, t - t_eff, tau)
    m[M_WGT], m[M_WGT + 1], m[M_WGT + 2] = w0, w1, w2
    for k in range(n):
        lo = t_eff if k == 0 else m[M_HIST + 4 * k]
        hi = t if k + 1 == n else m[M_HIST + 4 * (k + 1)]
        span = hi - lo
        j = M_WGT + 3 * (k + 1)
        if span <= 0.0:
            m[j], m[j + 1], m[j + 2] = 0.0, 0.0, 0.0
            continue
        f, i1, i2 = _lag_terms(m, span)
        w0, w1, w2 = _free(0.5 * span * span - i2, span - i1, 1.0 - f, t - hi, tau)
        m[j], m[j + 1], m[j + 2] = w0, w1, w2
    m[M_WN] = float(nb)
    return nb


@njit
def predict_kernel(
    m: np.ndarray, t: float, px: float, py: float, pz: float, vx: float, vy: float, vz: float,
    pdx: float, pdy: float, pdz: float, vdx: float, vdy: float, vdz: float,
    adx: float, ady: float, adz: float,
) -> None:  # fmt: skip
    """Steps 1 and 2 of the law on finite scalars: the setpoint in force at t - delay, the lag
    filter and the observer; the state predicted across the dead time with the setpoints already
    sent, and the reference at the same instant (into m[M_Q:M_DH + 3], m[M_CH])."""
    tau, delay = m[M_TAU], m[M_DELAY]
    ax_, ay_, az_ = m[M_A], m[M_A + 1], m[M_A + 2]
    t_prev = m[M_T]
    H = M_HIST
    if math.isnan(t_prev) or t - t_prev > GAP_S or t < t_prev:
        if math.isnan(t_prev):
            m[M_GROUND_Z] = pz + GROUND_BAND_M if m[M_HOLD_GROUND] != 0.0 else -math.inf
        elif t < t_prev:
            # the clock went back (e.g. the autopilot rebooted): the setpoints of the old clock
            # would sit in the history "in the future" and block its pruning until the clock
            # caught up; keep only the latest one, in force from now on
            last = H + 4 * (int(m[M_HN]) - 1)
            m[H], m[H + 1], m[H + 2], m[H + 3] = -math.inf, m[last + 1], m[last + 2], m[last + 3]
            m[M_HN] = 1.0
        m[M_VH], m[M_VH + 1], m[M_VH + 2] = vx, vy, vz
        m[M_ADP_OK] = 0.0
        m[M_PH], m[M_PH + 1], m[M_PH + 2] = px, py, pz
        m[M_VRAW], m[M_VRAW + 1], m[M_VRAW + 2] = vx, vy, vz
        dt = 0.0
    else:
        dt = t - t_prev
    m[M_T] = t
    if m[M_VBIAS_ON] != 0.0:
        bx, by, bz = m[M_VB], m[M_VB + 1], m[M_VB + 2]
        if dt > 0.0:
            # p_hat' = v + b + l1 (p - p_hat), b' = l2 (p - p_hat): b is the low-passed
            # disagreement between the position's derivative and the velocity
            ox, oy, oz = m[M_VRAW], m[M_VRAW + 1], m[M_VRAW + 2]
            phx, phy, phz = m[M_PH], m[M_PH + 1], m[M_PH + 2]
            phx += (0.5 * (ox + vx) + bx) * dt
            phy += (0.5 * (oy + vy) + by) * dt
            phz += (0.5 * (oz + vz) + bz) * dt
            rx, ry, rz = px - phx, py - phy, pz - phz
            k1, k2 = m[M_B1] * dt, m[M_B2] * dt
            bx += k2 * rx
            by += k2 * ry
            bz += k2 * rz
            bx = VB_MAX if bx > VB_MAX else (-VB_MAX if bx < -VB_MAX else bx)
            by = VB_MAX if by > VB_MAX else (-VB_MAX if by < -VB_MAX else by)
            bz = VB_MAX if bz > VB_MAX else (-VB_MAX if bz < -VB_MAX else bz)
            m[M_PH], m[M_PH + 1], m[M_PH + 2] = phx + k1 * rx, phy + k1 * ry, phz + k1 * rz
            m[M_VB], m[M_VB + 1], m[M_VB + 2] = bx, by, bz
        m[M_VRAW], m[M_VRAW + 1], m[M_VRAW + 2] = vx, vy, vz
        vx, vy, vz = vx + bx, vy + by, vz + bz
    t_eff = t - delay
    n = int(m[M_HN])
    drop = 0
    while n - drop > 1 and m[H + 4 * (drop + 1)] <= t_eff + 1e-9:
        drop += 1
    if drop:
        for i in range(4 * drop, 4 * n):
            m[H + i - 4 * drop] = m[H + i]
        n -= drop
        m[M_HN] = float(n)
    c = m[M_C]
    dx_, dy_, dz_ = m[M_D], m[M_D + 1], m[M_D + 2]
    if dt > 0.0:
        ux0, uy0, uz0 = m[H + 1], m[H + 2], m[H + 3]
        if tau > 0.0:
            f = math.exp(-dt / tau) if abs(dt - m[M_SPAN]) > 1e-7 else m[M_SPAN_K]
            nax = ux0 + (ax_ - ux0) * f
            nay = uy0 + (ay_ - uy0) * f
            naz = uz0 + (az_ - uz0) * f
        else:
            nax, nay, naz = ux0, uy0, uz0
        if m[M_OBSERVE] != 0.0:
            vhx, vhy, vhz = m[M_VH], m[M_VH + 1], m[M_VH + 2]
            # predict v_hat over the interval (mean achieved acceleration, drag at v_hat)
            vhx += (0.5 * (ax_ + nax) + dx_ - c * vhx) * dt
            vhy += (0.5 * (ay_ + nay) + dy_ - c * vhy) * dt
            vhz += (0.5 * (az_ + naz) + dz_ - c * vhz) * dt
            ex, ey, ez = vx - vhx, vy - vhy, vz - vhz
            if m[M_AIRBORNE] == 0.0 and pz > m[M_GROUND_Z]:
                m[M_AIRBORNE] = 1.0
            if m[M_AIRBORNE] != 0.0 and m[M_LIMITED] == 0.0:
                l2dt = m[M_L2] * dt
                dm = m[M_DMAX]
                dx_ += l2dt * ex
                dy_ += l2dt * ey
                dz_ += l2dt * ez
                dx_ = dm if dx_ > dm else (-dm if dx_ < -dm else dx_)
                dy_ = dm if dy_ > dm else (-dm if dy_ < -dm else dy_)
                dz_ = dm if dz_ > dm else (-dm if dz_ < -dm else dz_)
                m[M_D], m[M_D + 1], m[M_D + 2] = dx_, dy_, dz_
                if m[M_GAMMA] > 0.0:
                    c -= m[M_GAMMA] * (vx * ex + vy * ey + vz * ez) * dt / (1.0 + vx * vx + vy * vy + vz * vz)
                    cm = m[M_CMAX]
                    c = 0.0 if c < 0.0 else (cm if c > cm else c)
                    m[M_C] = c
            l1dt = m[M_L1] * dt
            m[M_VH], m[M_VH + 1], m[M_VH + 2] = vhx + l1dt * ex, vhy + l1dt * ey, vhz + l1dt * ez
        ax_, ay_, az_ = nax, nay, naz
        m[M_A], m[M_A + 1], m[M_A + 2] = nax, nay, naz
    if m[M_OBSERVE] == 0.0:
        dx_ = dy_ = dz_ = 0.0
    # reference jerk by differencing the reference acceleration
    if m[M_ADP_OK] != 0.0 and dt > 0.0:
        jx, jy, jz = (adx - m[M_ADP]) / dt, (ady - m[M_ADP + 1]) / dt, (adz - m[M_ADP + 2]) / dt
        jn2 = jx * jx + jy * jy + jz * jz
        if jn2 > JERK_MAX * JERK_MAX:
            k = JERK_MAX / math.sqrt(jn2)
            jx, jy, jz = jx * k, jy * k, jz * k
        m[M_JERK], m[M_JERK + 1], m[M_JERK + 2] = jx, jy, jz
    else:
        jx, jy, jz = m[M_JERK], m[M_JERK + 1], m[M_JERK + 2]
    m[M_ADP_OK] = 1.0
    m[M_ADP], m[M_ADP + 1], m[M_ADP + 2] = adx, ady, adz
    # 2. predict the state across the dead time with the setpoints already sent: linear in the
    # achieved acceleration and the pending setpoints, with weights that depend only on when the
    # setpoints were sent; the modelled disturbance D is held over the dead time
    if delay > 0.0:
        pred_weights_kernel(m, t_eff, t)
        Dx0, Dy0, Dz0 = dx_ - c * vx, dy_ - c * vy, dz_ - c * vz
        hd = 0.5 * delay * delay
        W = M_WGT
        wp, wv, wa = m[W], m[W + 1], m[W + 2]
        qx = px + vx * delay + Dx0 * hd + wp * ax_
        qy = py + vy * delay + Dy0 * hd + wp * ay_
        qz = pz + vz * delay + Dz0 * hd + wp * az_
        wx, wy, wz = vx + Dx0 * delay + wv * ax_, vy + Dy0 * delay + wv * ay_, vz + Dz0 * delay + wv * az_
        bx, by, bz = wa * ax_, wa * ay_, wa * az_
        for k in range(n):
            j = W + 3 * (k + 1)
            wp, wv, wa = m[j], m[j + 1], m[j + 2]
            cx, cy, cz = m[H + 4 * k + 1], m[H + 4 * k + 2], m[H + 4 * k + 3]
            qx += wp * cx
            qy += wp * cy
            qz += wp * cz
            wx += wv * cx
            wy += wv * cy
            wz += wv * cz
            bx += wa * cx
            by += wa * cy
            bz += wa * cz
        ax_, ay_, az_ = bx, by, bz
        # the reference at the same instant
        s1, s2, s3 = delay, hd, delay * hd / 3.0
        rpx = pdx + vdx * s1 + adx * s2 + jx * s3
        rpy = pdy + vdy * s1 + ady * s2 + jy * s3
        rpz = pdz + vdz * s1 + adz * s2 + jz * s3
        rvx, rvy, rvz = vdx + adx * s1 + jx * s2, vdy + ady * s1 + jy * s2, vdz + adz * s1 + jz * s2
        rax, ray, raz = adx + jx * s1, ady + jy * s1, adz + jz * s1
    else:
        qx, qy, qz = px, py, pz
        wx, wy, wz = vx, vy, vz
        rpx, rpy, rpz = pdx, pdy, pdz
        rvx, rvy, rvz = vdx, vdy, vdz
        rax, ray, raz = adx, ady, adz
    m[M_Q], m[M_Q + 1], m[M_Q + 2] = qx, qy, qz
    m[M_W], m[M_W + 1], m[M_W + 2] = wx, wy, wz
    m[M_AP], m[M_AP + 1], m[M_AP + 2] = ax_, ay_, az_
    m[M_RP], m[M_RP + 1], m[M_RP + 2] = rpx, rpy, rpz
    m[M_RV], m[M_RV + 1], m[M_RV + 2] = rvx, rvy, rvz
    m[M_RA], m[M_RA + 1], m[M_RA + 2] = rax, ray, raz
    m[M_J], m[M_J + 1], m[M_J + 2] = jx, jy, jz
    m[M_DH], m[M_DH + 1], m[M_DH + 2] = dx_, dy_, dz_
    m[M_CH] = c


@njit
def demand_kernel(m: np.ndarray, ys: np.ndarray, shifted: bool) -> None:
    """Step 3: the law's demand u* at the predicted state into m[M_U], and D = d_hat - c_hat w
    into m[M_DT]. `shifted`: the reference moves aside by the right-of-way offset in `ys`
    (`offboard.control.traffic.smooth_yield`'s state: offset, velocity, acceleration and jerk
    in x and y, all added to the reference's)."""
    tau, h, c = m[M_TAU], m[M_H], m[M_CH]
    ax_, ay_, az_ = m[M_AP], m[M_AP + 1], m[M_AP + 2]
    wx, wy, wz = m[M_W], m[M_W + 1], m[M_W + 2]
    rpx, rpy, rpz = m[M_RP], m[M_RP + 1], m[M_RP + 2]
    rvx, rvy = m[M_RV], m[M_RV + 1]
    rax, ray, raz = m[M_RA], m[M_RA + 1], m[M_RA + 2]
    jx, jy, jz = m[M_J], m[M_J + 1], m[M_J + 2]
    if shifted:
        rpx += ys[0]
        rpy += ys[1]
        rvx += ys[2]
        rvy += ys[3]
        rax += ys[4]
        ray += ys[5]
        jx += ys[6]
        jy += ys[7]
    Dx, Dy, Dz = m[M_DH] - c * wx, m[M_DH + 1] - c * wy, m[M_DH + 2] - c * wz
    ex, ey, ez = m[M_Q] - rpx, m[M_Q + 1] - rpy, m[M_Q + 2] - rpz
    evx, evy, evz = wx - rvx, wy - rvy, wz - m[M_RV + 2]
    if tau > 0.0:
        hh = 0.5 * h * h
        k3 = 6.0 / (h * h * h)
        ux = ax_ + tau * (jx + c * (ax_ + Dx) - k3 * (ex + h * evx + hh * (ax_ + Dx - rax)))
        uy = ay_ + tau * (jy + c * (ay_ + Dy) - k3 * (ey + h * evy + hh * (ay_ + Dy - ray)))
        uz = az_ + tau * (jz + c * (az_ + Dz) - k3 * (ez + h * evz + hh * (az_ + Dz - raz)))
    else:
        k0, k1 = 2.0 / (h * h), 2.0 / h
        ux = rax - Dx - k0 * ex - k1 * evx
        uy = ray - Dy - k0 * ey - k1 * evy
        uz = raz - Dz - k0 * ez - k1 * evz
    m[M_U], m[M_U + 1], m[M_U + 2] = ux, uy, uz
    m[M_DT], m[M_DT + 1], m[M_DT + 2] = Dx, Dy, Dz


@njit
def remember_kernel(m: np.ndarray, t: float, ux: float, uy: float, uz: float, limited: bool) -> None:
    """Step 4: the command sent at t (its effect is predicted from now on), and whether it was
    thrust- or tilt-limited (the observer holds its integrators then)."""
    m[M_LIMITED] = 1.0 if limited else 0.0
    n = int(m[M_HN])
    j = M_HIST + 4 * (n - 1)
    if m[j] >= t:
        m[j], m[j + 1], m[j + 2], m[j + 3] = t, ux, uy, uz
    else:
        if n == HIST_CAP:  # more setpoints within the dead time than the history holds
            raise OverflowError("setpoint history full")
        j += 4
        m[j], m[j + 1], m[j + 2], m[j + 3] = t, ux, uy, uz
        m[M_HN] = float(n + 1)


#: `update_kernel`'s result array (`new_io()`): the outer law's (`rows.O_N`: the row results and
#: status, the attitude setpoint q (w, x, y, z) and thrust, u*), then D and c_hat
IO_Q, IO_THRUST, IO_U = O_Q, O_THRUST, O_U
IO_D, IO_C = O_N, O_N + 3
IO_N = O_N + 4


def new_io() -> np.ndarray:
    """A result array for `update_kernel` (IO_N float64)."""
    return np.zeros(IO_N)


@njit
def update_kernel(
    m: np.ndarray, ws: np.ndarray, rows: np.ndarray, io: np.ndarray, ys: np.ndarray,
    t: float, px: float, py: float, pz: float, vx: float, vy: float, vz: float,
    pdx: float, pdy: float, pdz: float, vdx: float, vdy: float, vdz: float,
    adx: float, ady: float, adz: float, yaw: float, hover: float,
) -> None:  # fmt: skip
    """One whole step of the offset-free law in one call when no traffic and no right-of-way
    offset are in it (the daemon's usual step), with everything its answer needs in `io` (one
    `tolist()`): `predict_kernel`, `demand_kernel`, the rows and shortcuts of
    `rows.constrain_kernel` at the predicted state into io[:R_N], and, when a shortcut settles
    the step (FAST or ONE_ROW), the attitude setpoint and thrust (`rows.settle_kernel`) and
    `remember_kernel`; then u*, D and c_hat. GENERAL leaves the projection, the setpoint and
    `remember_kernel` to the caller. A non-finite input (the same sum `OffsetFreeLaw.step`
    tests) sets io[R_STATUS] to INVALID and leaves the memory untouched. The arithmetic of the
    separate calls, in the same order."""
    if not math.isfinite(
        t + px + py + pz + vx + vy + vz + yaw + pdx + pdy + pdz + vdx + vdy + vdz + adx + ady + adz
    ):
        io[R_STATUS] = INVALID
        return
    predict_kernel(m, t, px, py, pz, vx, vy, vz, pdx, pdy, pdz, vdx, vdy, vdz, adx, ady, adz)
    demand_kernel(m, ys, False)
    constrain_kernel(
        ws, rows, io, 0, m[M_Q], m[M_Q + 1], m[M_Q + 2], m[M_W], m[M_W + 1], m[M_W + 2],
        m[M_U], m[M_U + 1], m[M_U + 2], m[M_DT], m[M_DT + 1], m[M_DT + 2],
    )  # fmt: skip
    settled, x0, x1, x2 = settle_kernel(io, yaw, hover)
    if settled:
        remember_kernel(m, t, x0, x1, x2, io[R_THRUST_LIM] != 0.0 or io[R_TILT_LIM] != 0.0)
    io[IO_U], io[IO_U + 1], io[IO_U + 2] = m[M_U], m[M_U + 1], m[M_U + 2]
    io[IO_D], io[IO_D + 1], io[IO_D + 2] = m[M_DT], m[M_DT + 1], m[M_DT + 2]
    io[IO_C] = m[M_C]
