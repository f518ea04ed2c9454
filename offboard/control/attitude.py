"""Inner predictive attitude law (paper eq. 23-27, corrected) with an exact torque box.

Notation (paper): xi = (phi, theta, psi) is the ZYX Euler attitude of ``q_enu_flu`` (roll,
pitch, yaw as `offboard.frames.quat_to_euler_zyx` returns them), Omega the body rate (FLU),
J = diag(Jx, Jy, Jz) the inertia, and

    xi_dot  = T(phi, theta) Omega                                   (eq. 3b, 4)
    xi_ddot = Tdot Omega + T f + T J^-1 tau,   f = -J^-1 (Omega x J Omega)   (eq. 5)

One-step-ahead prediction over rho (eq. 23-24) of eps = xi - xi_d (yaw error wrapped to
[-pi, pi)):

    eps(t + rho) = w + A tau,   A = (rho^2 / 2) T J^-1,
    w = eps + rho (T Omega - xi_d_dot) + (rho^2 / 2) (Tdot Omega + T f - xi_d_ddot).

The cost (eq. 25) is 1/2 |A tau - r|^2 with r = -w. Unconstrained, A is invertible and

    tau* = J T^-1 [xi_d_ddot - Tdot Omega - (2/rho^2)(eps + rho (T Omega - xi_d_dot))] + Omega x J Omega

(the printed eq. 27 has J^-1 where J belongs and xi_d_ddot outside the bracket; this is derived
from the cost). The closed loop is then eps'' + (2/rho) eps' + (2/rho^2) eps = 0 (eq. 39-40
without disturbance or active constraints).

Torque box (eq. 26): |tau_i| <= torque_max_nm[i]. Since A^T A is not a multiple of the
identity, clipping tau* is *not* the constrained optimum. `attitude_step` solves the
3-variable box-constrained least squares exactly: with G = J^-1 T^T T J^-1 (A^T A up to the
positive factor rho^4/4) the problem is min 1/2 (tau - tau*)^T G (tau - tau*) over the box; it
checks the KKT conditions of the candidate active set given by the clipping pattern first, then
makes up to 6 primal active-set moves (fix the worst out-of-box free variable at its bound, or
free the bound variable whose multiplier has the wrong sign), and if that has not reached the
KKT point it enumerates all 26 active sets (each variable free, at its lower or its upper bound)
until the KKT conditions (free variables inside the box, multipliers of the bound variables of
the right sign) hold. G is positive definite, so the KKT point is the
unique minimiser.

Pitch singularity: T has 1/cos(theta) terms and is singular at theta = +-90 deg. The law
evaluates T and Tdot with theta clamped to +-`PITCH_GUARD_RAD` (89 deg) and reports
``pitch_guarded=True`` when it did; T^-1 itself is regular everywhere. Non-finite inputs give
zero torque and ``valid=False``. The function never raises and never returns NaN.

Everything is plain-float Python (no numpy): it runs at 250-500 Hz inside the SITL.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

from offboard.control.fields import build_dataclass, positive_float, positive_vec3
from offboard.frames import Vec3

#: |pitch| at which T(phi, theta) is evaluated at most (rad): 89 deg.
PITCH_GUARD_RAD = math.radians(89.0)
_COS_GUARD = math.cos(PITCH_GUARD_RAD)
_SIN_GUARD = math.sin(PITCH_GUARD_RAD)
_TWO_PI = 2.0 * math.pi
_PI = math.pi


@dataclass(frozen=True, slots=True)
class AttitudeParams:
    """Inner-loop parameters: prediction time `rho_s` (s), diagonal inertia `inertia_kg_m2`
    (Jx, Jy, Jz in kg m^2, body FLU) and symmetric torque limits `torque_max_nm` (N m per
    axis: -max <= tau <= max)."""

    rho_s: float
    inertia_kg_m2: Vec3
    torque_max_nm: Vec3

    def __post_init__(self) -> None:
        object.__setattr__(self, "rho_s", positive_float(self.rho_s, "rho_s", "s"))
        object.__setattr__(
            self, "inertia_kg_m2", positive_vec3(self.inertia_kg_m2, "inertia_kg_m2", "kg m^2")
        )
        object.__setattr__(self, "torque_max_nm", positive_vec3(self.torque_max_nm, "torque_max_nm", "N m"))

    @classmethod
    def from_dict(cls, data: Mapping[str, object], prefix: str = "") -> AttitudeParams:
        """Build from a mapping with exactly the field names; unknown keys are a ConfigError
        naming the key (`prefix` is prepended to field names in messages, e.g. "attitude.")."""
        return build_dataclass(cls, data, prefix)


class AttitudeOutput(NamedTuple):
    """Result of one inner-loop step (all body FLU, N m). An immutable NamedTuple (cheaper to
    build than a frozen dataclass at 500 Hz).

    `torque_flu_nm`: the exact box-constrained optimum; `torque_unconstrained_flu_nm`: tau*;
    `saturated[i]`: axis i ends on a torque limit; `multipliers`: KKT multipliers of the bounds
    (>= 0, in the units of the scaled cost G; 0 for free axes); `pitch_guarded`: T was evaluated
    at the clamped pitch; `valid`: False when an input was not finite (torque is then zero)."""

    torque_flu_nm: Vec3
    torque_unconstrained_flu_nm: Vec3
    saturated: tuple[bool, bool, bool]
    multipliers: Vec3 = (0.0, 0.0, 0.0)
    pitch_guarded: bool = False
    valid: bool = True


_ZERO = (0.0, 0.0, 0.0)
_NO_SAT = (False, False, False)
_INVALID = AttitudeOutput(_ZERO, _ZERO, _NO_SAT, _ZERO, False, False)

# Active-set patterns: per axis 0 = free, -1 = at lower bound, +1 = at upper bound.
_PATTERNS = tuple(
    (a, b, c) for a in (0, -1, 1) for b in (0, -1, 1) for c in (0, -1, 1) if (a, b, c) != (0, 0, 0)
)


def _try_pattern(
    pat: Sequence[int],
    tu: Sequence[float],
    lo: Sequence[float],
    hi: Sequence[float],
    G: Sequence[Sequence[float]],
    tol: Sequence[float],
) -> tuple[Vec3, Vec3, bool, float]:
    """Solve the equality-constrained subproblem of active set `pat` and check KKT.

    Returns (tau, grad, ok, cost) where grad = G (tau - tu)."""
    d = [0.0, 0.0, 0.0]
    free: list[int] = []
    for i in range(3):
        s = pat[i]
        if s < 0:
            d[i] = lo[i] - tu[i]
        elif s > 0:
            d[i] = hi[i] - tu[i]
        else:
            free.append(i)
    nf = len(free)
    if nf == 1:
        i = free[0]
        gi = G[i]
        acc = 0.0
        for j in range(3):
            if j != i:
                acc += gi[j] * d[j]
        d[i] = -acc / gi[i]
    elif nf == 2:
        i, k = free
        j = 3 - i - k
        # [Gii Gik; Gki Gkk] [di; dk] = -[Gij; Gkj] dj
        a11, a12, a22 = G[i][i], G[i][k], G[k][k]
        b1, b2 = -G[i][j] * d[j], -G[k][j] * d[j]
        det = a11 * a22 - a12 * a12
        d[i] = (b1 * a22 - a12 * b2) / det
        d[k] = (a11 * b2 - a12 * b1) / det
    tau = (tu[0] + d[0], tu[1] + d[1], tu[2] + d[2])
    g = (
        G[0][0] * d[0] + G[0][1] * d[1] + G[0][2] * d[2],
        G[1][0] * d[0] + G[1][1] * d[1] + G[1][2] * d[2],
        G[2][0] * d[0] + G[2][1] * d[1] + G[2][2] * d[2],
    )
    ok = True
    for i in range(3):
        s = pat[i]
        if s == 0:
            if tau[i] < lo[i] - tol[i] or tau[i] > hi[i] + tol[i]:
                ok = False
                break
        elif s < 0:  # at lower bound: the cost must not decrease inward (g_i >= 0)
            if g[i] < -G[i][i] * tol[i]:
                ok = False
                break
        elif g[i] > G[i][i] * tol[i]:  # at upper bound: g_i <= 0
            ok = False
            break
    cost = 0.5 * (d[0] * g[0] + d[1] * g[1] + d[2] * g[2])
    return tau, g, ok, cost


def box_lsq(
    tu: Sequence[float], G: Sequence[Sequence[float]], lo: Sequence[float], hi: Sequence[float]
) -> tuple[Vec3, Vec3, tuple[int, int, int]]:
    """Exact minimiser of 1/2 (x - tu)^T G (x - tu) s.t. lo <= x <= hi (G 3x3 symmetric
    positive definite). Returns (x, multipliers >= 0, pattern) with pattern[i] in {-1, 0, 1}."""
    if lo[0] <= tu[0] <= hi[0] and lo[1] <= tu[1] <= hi[1] and lo[2] <= tu[2] <= hi[2]:
        return (tu[0], tu[1], tu[2]), _ZERO, (0, 0, 0)
    tol = (1e-12 * (hi[0] - lo[0]), 1e-12 * (hi[1] - lo[1]), 1e-12 * (hi[2] - lo[2]))
    guess = tuple(-1 if tu[i] < lo[i] else (1 if tu[i] > hi[i] else 0) for i in range(3))
    tau, g, ok, _ = _try_pattern(guess, tu, lo, hi, G, tol)
    pat = guess
    # primal active-set moves from the clipping guess: fix the worst out-of-box free variable or
    # free the bound variable with the worst multiplier sign (usually 0-2 moves)
    for _ in range(6):
        if ok:
            break
        worst, wi, wnew = 0.0, -1, 0
        for i in range(3):
            s = pat[i]
            if s == 0:
                if tau[i] < lo[i] - tol[i] and lo[i] - tau[i] > worst:
                    worst, wi, wnew = lo[i] - tau[i], i, -1
                elif tau[i] > hi[i] + tol[i] and tau[i] - hi[i] > worst:
                    worst, wi, wnew = tau[i] - hi[i], i, 1
            else:
                wrong = -g[i] if s < 0 else g[i]  # > 0: the cost decreases moving inward
                if wrong > G[i][i] * tol[i] and wrong / G[i][i] > worst:
                    worst, wi, wnew = wrong / G[i][i], i, 0
        if wi < 0:
            break
        pat = tuple(wnew if i == wi else pat[i] for i in range(3))
        tau, g, ok, _ = _try_pattern(pat, tu, lo, hi, G, tol)
    if not ok:
        best = None
        for p in _PATTERNS:
            if p == guess:
                continue
            t2, g2, ok2, cost2 = _try_pattern(p, tu, lo, hi, G, tol)
            if ok2:
                tau, g, pat, ok = t2, g2, p, True
                break
            # numerical safety net: keep the cheapest box-feasible candidate
            if all(lo[i] - tol[i] <= t2[i] <= hi[i] + tol[i] for i in range(3)):
                if best is None or cost2 < best[3]:
                    best = (t2, g2, p, cost2)
        if not ok and best is not None:
            tau, g, pat = best[0], best[1], best[2]
    # clamp round-off on the bound variables; multipliers: lambda_i = |g_i| on bound axes
    out = [tau[0], tau[1], tau[2]]
    lam = [0.0, 0.0, 0.0]
    for i in range(3):
        if pat[i] < 0:
            out[i] = lo[i]
            lam[i] = g[i] if g[i] > 0.0 else 0.0
        elif pat[i] > 0:
            out[i] = hi[i]
            lam[i] = -g[i] if g[i] < 0.0 else 0.0
        elif out[i] < lo[i]:
            out[i] = lo[i]
        elif out[i] > hi[i]:
            out[i] = hi[i]
    # pat is a tuple(...) over range(3), three ints, which mypy sees as tuple[int, ...]
    return (out[0], out[1], out[2]), (lam[0], lam[1], lam[2]), pat  # type: ignore[return-value]


def attitude_step(
    xi_rad: Sequence[float],
    omega_flu_rad_s: Sequence[float],
    xi_d_rad: Sequence[float],
    xi_d_dot_rad_s: Sequence[float],
    xi_d_ddot_rad_s2: Sequence[float],
    params: AttitudeParams,
) -> AttitudeOutput:
    """One step of the inner predictive attitude law with the exact torque box.

    `xi_rad` = (roll, pitch, yaw) ZYX Euler of q_enu_flu; `xi_d_*` the desired Euler angles and
    their first two time derivatives; `omega_flu_rad_s` the body rates. See the module
    docstring for the law, the singularity guard and the solver. Never raises."""
    try:
        phi, theta, psi = xi_rad[0], xi_rad[1], xi_rad[2]
        p, q, r = omega_flu_rad_s[0], omega_flu_rad_s[1], omega_flu_rad_s[2]
        rho = params.rho_s
        jx, jy, jz = params.inertia_kg_m2
        e0 = phi - xi_d_rad[0]
        e1 = theta - xi_d_rad[1]
        e2 = (psi - xi_d_rad[2] + _PI) % _TWO_PI - _PI
        sf, cf = math.sin(phi), math.cos(phi)
        ct = math.cos(theta)
        st = math.sin(theta)
        guarded = False
        if ct < _COS_GUARD:  # |theta| beyond the guard (ct >= 0 for theta in [-pi/2, pi/2])
            guarded = True
            ct = _COS_GUARD
            st = _SIN_GUARD if st >= 0.0 else -_SIN_GUARD
        ict = 1.0 / ct
        tt = st * ict
        # xi_dot = T Omega
        a = sf * q + cf * r
        phid = p + tt * a
        thetad = cf * q - sf * r
        psid = a * ict
        # Tdot Omega (only columns 2-3 of T depend on time)
        b = cf * q - sf * r  # d/dphi of (sf q + cf r)
        sec2 = ict * ict
        td0 = tt * b * phid + a * sec2 * thetad
        td1 = -a * phid
        td2 = b * ict * phid + a * st * sec2 * thetad
        k1 = 2.0 / (rho * rho)
        k2 = 2.0 / rho
        # bracket: xi_d_ddot - Tdot Omega - (2/rho^2) eps - (2/rho)(T Omega - xi_d_dot)
        w0 = xi_d_ddot_rad_s2[0] - td0 - k1 * e0 - k2 * (phid - xi_d_dot_rad_s[0])
        w1 = xi_d_ddot_rad_s2[1] - td1 - k1 * e1 - k2 * (thetad - xi_d_dot_rad_s[1])
        w2 = xi_d_ddot_rad_s2[2] - td2 - k1 * e2 - k2 * (psid - xi_d_dot_rad_s[2])
        # T^-1 = [[1, 0, -st], [0, cf, sf ct], [0, -sf, cf ct]]
        o0 = w0 - st * w2
        o1 = cf * w1 + sf * ct * w2
        o2 = -sf * w1 + cf * ct * w2
        # tau* = J T^-1 w + Omega x J Omega
        hx, hy, hz = jx * p, jy * q, jz * r
        tu = (jx * o0 + (q * hz - r * hy), jy * o1 + (r * hx - p * hz), jz * o2 + (p * hy - q * hx))
        if not (math.isfinite(tu[0]) and math.isfinite(tu[1]) and math.isfinite(tu[2])):
            return _INVALID
        mx, my, mz = params.torque_max_nm
        if -mx <= tu[0] <= mx and -my <= tu[1] <= my and -mz <= tu[2] <= mz:
            return AttitudeOutput(tu, tu, _NO_SAT, _ZERO, guarded, True)
        # G = J^-1 T^T T J^-1 ; T = [[1, sf tt, cf tt], [0, cf, -sf], [0, sf ict, cf ict]]
        t01, t02 = sf * tt, cf * tt
        t21, t22 = sf * ict, cf * ict
        # M = T^T T
        m00 = 1.0
        m01 = t01
        m02 = t02
        m11 = t01 * t01 + cf * cf + t21 * t21
        m12 = t01 * t02 - cf * sf + t21 * t22
        m22 = t02 * t02 + sf * sf + t22 * t22
        ix, iy, iz = 1.0 / jx, 1.0 / jy, 1.0 / jz
        G = (
            (m00 * ix * ix, m01 * ix * iy, m02 * ix * iz),
            (m01 * ix * iy, m11 * iy * iy, m12 * iy * iz),
            (m02 * ix * iz, m12 * iy * iz, m22 * iz * iz),
        )
        tau, lam, pat = box_lsq(tu, G, (-mx, -my, -mz), (mx, my, mz))
        return AttitudeOutput(tau, tu, (pat[0] != 0, pat[1] != 0, pat[2] != 0), lam, guarded, True)
    except (ArithmeticError, TypeError, ValueError, IndexError, AttributeError):
        return _INVALID
