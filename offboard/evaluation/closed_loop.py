"""A pure closed-loop simulation of the paper's rigid-body quadrotor under the dual-loop law.

Plant (paper eqs. 2-5, ENU/FLU): m v' = R e3 (f_T + delta(t)) - m g e3, J Omega' = -Omega x J Omega
+ tau + tau_d(t), p' = v, xi' = T(phi, theta) Omega. Integrated by the SITL's rigid-body RK4
(`sitl.dynamics.rigid.rk4_step`, the project's one integrator of these equations) at the inner
rate, attitude law and torque held over a step; no ground (the flights start at 10 m).

Loops: the outer law (`position_step`, as a `PositionLaw`) at `outer_hz` gives q_d and the normalized thrust t; the
thrust force is f_T = m g t / t_h (the hover-thrust model PX4 uses). The inner law
(`attitude_step`) at `inner_hz` tracks xi_d = Euler(q_d) with xi_d', xi_d'' from finite
differences of the received setpoints, extrapolated between them (`SetpointDerivatives`).

Disturbances (section 5 of the paper, `sitl.disturbances`) and gyro noise are optional: white
rate noise of density `gyro_noise_rad_s_sqrt_hz` plus a constant bias `gyro_bias_rad_s`, seeded.
No clocks, no I/O: everything is a function of its arguments. Used by the tests
(tests/evaluation/test_closed_loop.py) and the README's parameter study
(`python -m offboard.evaluation.closed_loop`).
"""

from __future__ import annotations

import itertools
import math
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from offboard.control.attitude import AttitudeParams, attitude_step
from offboard.control.params import DEFAULT_INERTIA_KG_M2, PAPER_TORQUE_MAX_NM
from offboard.control.position import PositionLaw, PositionParams
from offboard.control.types import Reference, VehicleState
from offboard.frames import GRAVITY_M_S2, euler_zyx_to_quat, quat_to_euler_zyx, wrap_pi
from offboard.geometry import SphereZone, Zone, min_clearance
from sitl.disturbances import thrust_disturbance_n, torque_disturbance_nm
from sitl.dynamics.rigid import rk4_step

Vec3 = tuple[float, float, float]


class SetpointDerivatives:
    """Finite-difference xi_d' and xi_d'' of a stream of Euler setpoints (yaw unwrapped), and
    second-order extrapolation between samples: xi_d(t) = xi_k + xi_k' dt + 1/2 xi_k'' dt^2.
    The first sample has zero derivatives."""

    def __init__(self) -> None:
        self._t: float | None = None
        self._xi: Vec3 = (0.0, 0.0, 0.0)
        self._d1: Vec3 = (0.0, 0.0, 0.0)
        self._d2: Vec3 = (0.0, 0.0, 0.0)

    def update(self, t_s: float, xi_d: Sequence[float]) -> None:
        if self._t is None or t_s <= self._t:
            self._t, self._xi = t_s, (xi_d[0], xi_d[1], xi_d[2])
            return
        dt = t_s - self._t
        dxi = (xi_d[0] - self._xi[0], xi_d[1] - self._xi[1], wrap_pi(xi_d[2] - self._xi[2]))
        d1 = (dxi[0] / dt, dxi[1] / dt, dxi[2] / dt)
        self._d2 = ((d1[0] - self._d1[0]) / dt, (d1[1] - self._d1[1]) / dt, (d1[2] - self._d1[2]) / dt)
        self._d1 = d1
        self._t, self._xi = t_s, (xi_d[0], xi_d[1], xi_d[2])

    def at(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        if self._t is None:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        dt = t_s - self._t
        x, d1, d2 = self._xi, self._d1, self._d2
        xi = (
            x[0] + d1[0] * dt + 0.5 * d2[0] * dt * dt,
            x[1] + d1[1] * dt + 0.5 * d2[1] * dt * dt,
            wrap_pi(x[2] + d1[2] * dt + 0.5 * d2[2] * dt * dt),
        )
        return xi, (d1[0] + d2[0] * dt, d1[1] + d2[1] * dt, d1[2] + d2[2] * dt), d2


@dataclass(frozen=True, slots=True)
class Airframe:
    """Rigid-body parameters (SI): mass, diagonal inertia (FLU)."""

    mass_kg: float = 1.5
    inertia_kg_m2: Vec3 = (0.029, 0.029, 0.055)


@dataclass(frozen=True, slots=True)
class SimResult:
    """Samples at the outer rate: time, position, reference position, clearance; plus
    per-run summaries. `diverged` when |error| exceeded `diverge_m` (the run stops there)."""

    t_s: tuple[float, ...]
    p_enu_m: tuple[Vec3, ...]
    p_ref_enu_m: tuple[Vec3, ...]
    clearance_m: tuple[float, ...]
    torque_rms_nm: float
    diverged: bool

    def rmse_m(self, t_from_s: float = 0.0) -> float:
        """3-D Euclidean position RMSE over samples with t >= t_from_s."""
        errs = [
            sum((a - b) ** 2 for a, b in zip(p, r))
            for t, p, r in zip(self.t_s, self.p_enu_m, self.p_ref_enu_m)
            if t >= t_from_s
        ]
        return math.sqrt(sum(errs) / len(errs)) if errs else math.nan

    def min_clearance_m(self) -> float:
        return min(self.clearance_m) if self.clearance_m else math.inf


def simulate(
    reference: Callable[[float], Reference],
    position: PositionParams,
    attitude: AttitudeParams,
    zones: Sequence[Zone] = (),
    t_end_s: float = 20.0,
    outer_hz: float = 100.0,
    inner_hz: float = 500.0,
    airframe: Airframe = Airframe(),
    disturbances: bool = True,
    gyro_noise_rad_s_sqrt_hz: float = 0.0,
    gyro_bias_rad_s: Vec3 = (0.0, 0.0, 0.0),
    seed: int = 0,
    diverge_m: float = 50.0,
    start: VehicleState | None = None,
) -> SimResult:
    """Fly `reference(t)` with the dual loop; start on the reference (position and velocity)
    at hover attitude unless `start` is given."""
    rng = random.Random(seed)
    law = PositionLaw(position, zones)
    m, J = airframe.mass_kg, airframe.inertia_kg_m2
    r0 = reference(0.0)
    p0 = start.p_enu_m if start else r0.p_enu_m
    v0 = start.v_enu_m_s if start else r0.v_enu_m_s
    xi0 = quat_to_euler_zyx(start.q_enu_flu) if start else (0.0, 0.0, 0.0)
    om0 = start.omega_flu_rad_s if start else (0.0, 0.0, 0.0)
    # x = (p ENU, v ENU, xi = (phi, theta, psi), Omega FLU), as `rk4_step` integrates it
    state = tuple(float(v) for v in (*p0, *v0, *xi0, *om0))
    n_inner = int(round(inner_hz / outer_hz))
    dt = 1.0 / inner_hz
    t_h = position.hover_thrust_norm
    sp = SetpointDerivatives()
    noise_sigma = gyro_noise_rad_s_sqrt_hz * math.sqrt(inner_hz)
    ts, ps, prs, cls = [], [], [], []
    tau_sq = 0.0
    n_tau = 0
    diverged = False
    steps = int(round(t_end_s * outer_hz))
    f_t = m * GRAVITY_M_S2
    for k in range(steps + 1):
        t = k / outer_hz
        p = (state[0], state[1], state[2])
        ref = reference(t)
        ts.append(t)
        ps.append(p)
        prs.append(ref.p_enu_m)
        cls.append(min_clearance(zones, p))
        if math.dist(p, ref.p_enu_m) > diverge_m or not all(math.isfinite(v) for v in state):
            diverged = True
            break
        if k == steps:
            break
        q = euler_zyx_to_quat(state[6], state[7], state[8])
        vs = VehicleState(t, p, (state[3], state[4], state[5]), q, (state[9], state[10], state[11]))
        out = law.step(vs, ref)
        sp.update(t, quat_to_euler_zyx(out.q_enu_flu))
        f_t = m * GRAVITY_M_S2 * out.thrust_norm / t_h
        for j in range(n_inner):
            ti = t + j * dt
            om = state[9:12]
            gyro = tuple(
                om[i] + gyro_bias_rad_s[i] + (rng.gauss(0.0, noise_sigma) if noise_sigma else 0.0)
                for i in range(3)
            )
            xi_d, xi_d1, xi_d2 = sp.at(ti)
            att = attitude_step((state[6], state[7], state[8]), gyro, xi_d, xi_d1, xi_d2, attitude)
            tx, ty, tz = att.torque_flu_nm
            tau_sq += tx * tx + ty * ty + tz * tz
            n_tau += 1
            f = f_t
            if disturbances:
                f += thrust_disturbance_n(ti)
                d = torque_disturbance_nm(ti)
                tx, ty, tz = tx + d[0], ty + d[1], tz + d[2]
            state = rk4_step(state, dt, f, tx, ty, tz, 0.0, 0.0, 0.0, m, J)
    return SimResult(
        tuple(ts), tuple(ps), tuple(prs), tuple(cls), math.sqrt(tau_sq / max(n_tau, 1)), diverged
    )


# ---------------------------------------------------------------------------------------------
# reference trajectories used by the parameter study and the benchmarks
# ---------------------------------------------------------------------------------------------


def helix(
    speed_m_s: float = 2.0, radius_m: float = 2.0, climb_m_s: float = 0.2, z0_m: float = 10.0
) -> Callable[[float], Reference]:
    w = speed_m_s / radius_m

    def ref(t: float) -> Reference:
        c, s = math.cos(w * t), math.sin(w * t)
        return Reference(
            (radius_m * c, radius_m * s, z0_m + climb_m_s * t),
            (-radius_m * w * s, radius_m * w * c, climb_m_s),
            (-radius_m * w * w * c, -radius_m * w * w * s, 0.0),
            0.0,
        )

    return ref


def lemniscate(
    speed_m_s: float = 5.0, size_m: float = 5.0, z0_m: float = 10.0
) -> Callable[[float], Reference]:
    """Gerono lemniscate x = A sin(wt), y = A sin(wt) cos(wt); peak speed ~ speed_m_s."""
    w = speed_m_s / size_m

    def ref(t: float) -> Reference:
        s, c = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        A = size_m
        return Reference(
            (A * s, 0.5 * A * s2, z0_m),
            (A * w * c, A * w * c2, 0.0),
            (-A * w * w * s, -2.0 * A * w * w * s2, 0.0),
            0.0,
        )

    return ref


def straight_line(speed_m_s: float, start_enu_m: Vec3 = (-30.0, 0.0, 10.0)) -> Callable[[float], Reference]:
    """Constant-velocity line along +x (through a zone placed on the x axis)."""

    def ref(t: float) -> Reference:
        return Reference(
            (start_enu_m[0] + speed_m_s * t, start_enu_m[1], start_enu_m[2]),
            (speed_m_s, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            0.0,
        )

    return ref


def _study() -> None:  # pragma: no cover - prints the README's parameter study
    t0 = time.perf_counter()
    print(
        "tracking: steady-state 3-D RMSE (m) over t >= 5 s, 20 s flights, paper disturbances,"
        " gyro noise 0.005 rad/s/sqrt(Hz) + bias 0.002 rad/s"
    )
    print(f"{'h_s':>5} {'rho_s':>6} {'helix 2 m/s':>12} {'lemn. 5 m/s':>12} {'torque rms':>11}")
    for h, rho in itertools.chain(
        [(0.1, 1.1)], itertools.product((0.3, 0.5, 0.8, 1.0), (0.1, 0.15, 0.2, 0.3))
    ):
        pos = PositionParams(h_s=h)
        att = AttitudeParams(rho, DEFAULT_INERTIA_KG_M2, PAPER_TORQUE_MAX_NM)
        row = []
        trms = 0.0
        for ref in (helix(2.0), lemniscate(5.0)):
            r = simulate(
                ref,
                pos,
                att,
                t_end_s=20.0,
                gyro_noise_rad_s_sqrt_hz=0.005,
                gyro_bias_rad_s=(0.002, -0.002, 0.001),
            )
            row.append("diverged" if r.diverged else f"{r.rmse_m(5.0):.4f}")
            trms = r.torque_rms_nm
        print(f"{h:5.2f} {rho:6.2f} {row[0]:>12} {row[1]:>12} {trms:11.4f}")
    print(
        "\nzones: straight line through a sphere (R = 5 m at the origin, path 1 m off-centre),"
        " min clearance (m)"
    )
    zone = (SphereZone((0.0, 1.0, 10.0), 5.0, "obs"),)
    for mode in ("barrier", "one_step"):
        cells = []
        for v in (3.0, 10.0):
            r = simulate(
                straight_line(v),
                PositionParams(h_s=0.8, zone_mode=mode, barrier_omega_rad_s=1.0),
                AttitudeParams(0.2, DEFAULT_INERTIA_KG_M2, PAPER_TORQUE_MAX_NM),
                zone,
                t_end_s=60.0 / v + 4.0,
            )
            cells.append(f"{r.min_clearance_m():+.3f}" + (" (diverged)" if r.diverged else ""))
        print(f"  {mode:9s} 3 m/s: {cells[0]:>8}   10 m/s: {cells[1]:>8}")
    print("barrier rate w (rad/s), same flights, min clearance (m)")
    for w in (1.0, 2.0, 3.0, 4.0):
        cells = []
        for v in (3.0, 10.0):
            r = simulate(
                straight_line(v),
                PositionParams(h_s=0.8, barrier_omega_rad_s=w),
                AttitudeParams(0.2, DEFAULT_INERTIA_KG_M2, PAPER_TORQUE_MAX_NM),
                zone,
                t_end_s=60.0 / v + 4.0,
            )
            cells.append(f"{r.min_clearance_m():+.3f}" + (" (diverged)" if r.diverged else ""))
        print(f"  w = {w:3.1f}   3 m/s: {cells[0]:>8}   10 m/s: {cells[1]:>8}")
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":  # pragma: no cover
    _study()
