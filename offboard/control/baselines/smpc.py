"""Sliding-mode predictive control (SMPC) of the position loop: the paper's comparison baseline.

Source and what is implemented
------------------------------
The paper compares against "the discrete-time SMPC method (Kang et al., 2021) ... extended to
accommodate quadrotors while explicitly incorporating spatial constraints", without printing its
equations. Kang et al.'s text is not available to this project, so this module implements the
standard discrete-time SMPC construction that line of work uses (a sliding surface, Gao's
discrete reaching law as the reference trajectory of the sliding variable, a receding-horizon
prediction of that variable with feedback correction, and a quadratic cost minimised in closed
form), applied per axis to the position error of the quadrotor, exactly as follows.

Per axis (x, y, z of ENU), with the error e = p - p_d, its rate ė = v - v_d and the
acceleration command u (the same virtual input u_p of the paper's eq. 6), write w = u - a_d.
The error is then a double integrator; discretised exactly with the design period T:

    x_{k+1} = A x_k + B w_k,   x = [e, ė],   A = [[1, T], [0, 1]],   B = [T²/2, T].

Sliding surface: s = C x = c·e + ė (c > 0, so on s = 0 the error decays as exp(-c t)).

Reference trajectory of s (Gao, Wang & Homaifa 1995 exponential reaching law, applied
recursively over the horizon from the measured s_k):

    s^r_{k+j+1} = (1 - q T) s^r_{k+j} - ε T sgn(s^r_{k+j}),   s^r_k = s_k,   0 < qT < 1, ε > 0,

with sgn replaced by sat(s/φ) when a boundary layer φ > 0 is given (φ = 0: the pure sign
function, i.e. the chattering the paper reports for SMPC).

Prediction over P steps with a constant w over the horizon (control horizon 1):

    ŝ_{k+j} = C A^j x_k + g_j (w_k + d̂_k),   g_j = Σ_{i<j} C A^i B,

where d̂ is the feedback correction: the one-step prediction error of the sliding variable,
δ_k = s_k - ŝ_{k|k-1} (ŝ_{k|k-1} = C A x_{k-1} + g_1 w_{k-1}, model only), read as an
unmodelled input acceleration δ_k / g_1 and low-passed with time constant τ_c:
d̂_k = d̂_{k-1} + (T/τ_c)(δ_k / g_1 - d̂_{k-1}). (Carrying the raw one-step error unchanged over
the horizon, the plain DMC correction, removed only ~10 % of a constant disturbance's offset
here; read as an input it cancels it, and the filter keeps gyro-noise-driven jitter out.)
τ_c = 0 switches the correction off.

Cost J(w) = Σ_{j=1..P} (ŝ_{k+j} - s^r_{k+j})² + λ w², minimised in closed form:

    w* = Σ_j g_j (s^r_{k+j} - C A^j x_k) / (Σ_j g_j² + λ) - d̂_k · Σ_j g_j² / (Σ_j g_j² + λ),
    u* = a_d + w*.

Spatial constraints ("explicitly incorporating spatial constraints"): u* then goes through the
same no-fly-zone constraint set and thrust/tilt limits as the predictive controller (the same
exact projection), so the comparison isolates the tracking law. That wrapping is in
`SMPCController`; the law itself (`smpc_step`) is pure numpy, no clock, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from offboard.control.baselines.arrays import FloatArray
from offboard.control.position import PositionOutput, PositionParams, position_step
from offboard.control.types import Reference, VehicleState
from offboard.errors import ConfigError
from offboard.geometry import Zone


@dataclass(frozen=True, slots=True)
class SMPCParams:
    """Tuning of the sliding-mode predictive position law (same for the three axes).

    Defaults were picked to give the predictive controller's default bandwidth class (error
    time constant ~0.7 s) at the 100 Hz control rate."""

    period_s: float = 0.01  #: design period T of the discrete model (the control period)
    surface_slope_1_s: float = 1.5  #: c in s = c e + ė (1/s)
    reach_rate_1_s: float = 3.0  #: q of the reaching law (1/s), needs q T < 1
    switching_gain_m_s2: float = 0.3  #: ε of the reaching law (m/s²)
    boundary_layer_m_s: float = 0.0  #: φ: 0 = sign function, > 0 = sat(s/φ)
    horizon_steps: int = 20  #: prediction horizon P
    effort_weight: float = 1e-6  #: λ, weight on w² (s² per (m/s²)² )
    correction_time_constant_s: float = 0.5  #: τ_c of the disturbance correction; 0 = off

    def __post_init__(self) -> None:
        def positive(name: str, value: float) -> None:
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(
                    f"smpc.{name}",
                    f"must be a positive finite number, got {value!r}",
                    "see offboard.control.baselines.smpc.SMPCParams",
                )

        positive("period_s", self.period_s)
        positive("surface_slope_1_s", self.surface_slope_1_s)
        positive("reach_rate_1_s", self.reach_rate_1_s)
        positive("switching_gain_m_s2", self.switching_gain_m_s2)
        if not (math.isfinite(self.boundary_layer_m_s) and self.boundary_layer_m_s >= 0):
            raise ConfigError(
                "smpc.boundary_layer_m_s",
                f"must be >= 0, got {self.boundary_layer_m_s!r}",
                "0 selects the sign function",
            )
        if not (isinstance(self.horizon_steps, int) and self.horizon_steps >= 1):
            raise ConfigError("smpc.horizon_steps", f"must be an integer >= 1, got {self.horizon_steps!r}")
        if not (math.isfinite(self.effort_weight) and self.effort_weight >= 0):
            raise ConfigError("smpc.effort_weight", f"must be >= 0, got {self.effort_weight!r}")
        tc = self.correction_time_constant_s
        if not (math.isfinite(tc) and (tc == 0 or tc >= self.period_s)):
            raise ConfigError(
                "smpc.correction_time_constant_s", f"must be 0 (off) or >= period_s, got {tc!r}"
            )
        if self.reach_rate_1_s * self.period_s >= 1.0:
            raise ConfigError(
                "smpc.reach_rate_1_s",
                f"q*T = {self.reach_rate_1_s * self.period_s:g} must be < 1",
                "lower reach_rate_1_s or period_s",
            )


@dataclass(frozen=True, slots=True)
class SMPCGains:
    """Horizon quantities precomputed from the params (j = 1..P)."""

    free_e: FloatArray  #: C A^j, coefficient on e_k   (P,)
    free_ed: FloatArray  #: C A^j, coefficient on ė_k   (P,)
    g: tuple[float, ...]  #: g_j = Σ_{i<j} C A^i B       (P,)
    denom: float  #: Σ g_j² + λ
    one_e: float  #: one-step prediction ŝ_{k+1}: coefficient on e_k
    one_ed: float  #: ... on ė_k
    one_w: float  #: ... on w_k
    sum_g_free_e: float = 0.0  #: Σ g_j (C A^j)_e
    sum_g_free_ed: float = 0.0  #: Σ g_j (C A^j)_ė
    sum_g2: float = 0.0  #: Σ g_j²


def smpc_gains(params: SMPCParams) -> SMPCGains:
    """Closed-form horizon coefficients for the double-integrator error model."""
    t, c = params.period_s, params.surface_slope_1_s
    j = np.arange(1, params.horizon_steps + 1, dtype=float)
    # C A^j = [c, c j T + 1];  C A^i B = c T²/2 + c i T² + T
    free_e = np.full_like(j, c)
    free_ed = c * j * t + 1.0
    i = np.arange(params.horizon_steps, dtype=float)
    cab = c * t * t / 2.0 + c * i * t * t + t
    g = np.cumsum(cab)
    return SMPCGains(
        free_e=free_e,
        free_ed=free_ed,
        g=tuple(float(x) for x in g),
        denom=float(np.dot(g, g) + params.effort_weight),
        one_e=float(free_e[0]),
        one_ed=float(free_ed[0]),
        one_w=float(g[0]),
        sum_g_free_e=float(np.dot(g, free_e)),
        sum_g_free_ed=float(np.dot(g, free_ed)),
        sum_g2=float(np.dot(g, g)),
    )


def reaching_reference(s0: FloatArray, params: SMPCParams) -> FloatArray:
    """s^r_{k+1..k+P} from the reaching law, per axis: shape (P, n) for s0 of shape (n,)."""
    s0 = np.asarray(s0, dtype=float)
    out = np.empty((params.horizon_steps, s0.shape[0]))
    for i, x in enumerate(s0):
        out[:, i] = _reaching(float(x), params)
    return out


def _reaching(s: float, params: SMPCParams) -> list[float]:
    t, q, eps, phi = (
        params.period_s,
        params.reach_rate_1_s,
        params.switching_gain_m_s2,
        params.boundary_layer_m_s,
    )
    a, b = 1.0 - q * t, eps * t
    out: list[float] = []
    for _ in range(params.horizon_steps):
        if phi > 0:
            sw = s / phi
            sw = 1.0 if sw > 1.0 else (-1.0 if sw < -1.0 else sw)
        else:
            sw = 1.0 if s > 0 else (-1.0 if s < 0 else 0.0)
        s = a * s - b * sw
        out.append(s)
    return out


@dataclass(frozen=True, slots=True)
class SMPCMemory:
    """What one SMPC step hands the next: the model-only prediction of s and the disturbance
    estimate d̂ (m/s²), per axis."""

    s_pred: FloatArray
    d_hat_m_s2: FloatArray


def smpc_step(
    e_m: Sequence[float] | FloatArray,
    ed_m_s: Sequence[float] | FloatArray,
    a_d_m_s2: Sequence[float] | FloatArray,
    memory: SMPCMemory | None,
    params: SMPCParams,
    gains: SMPCGains | None = None,
) -> tuple[FloatArray, FloatArray, SMPCMemory]:
    """One SMPC step for all axes at once.

    Returns (u_m_s2, s, memory): the acceleration command, the sliding variable now, and the
    memory to pass back next step (None on the first step: no correction yet). The memory's
    one-step prediction assumes w was applied; a caller whose constraint stage changed it
    corrects it with `applied_memory` (anti-windup)."""
    gains = gains or smpc_gains(params)
    c = params.surface_slope_1_s
    tc = params.correction_time_constant_s
    g = gains.g
    us: list[float] = []
    ss: list[float] = []
    sp: list[float] = []
    dh: list[float] = []
    for i in range(len(e_m)):
        e, ed, ad = float(e_m[i]), float(ed_m_s[i]), float(a_d_m_s2[i])
        s = c * e + ed
        if memory is None or tc == 0:
            d_hat = 0.0
        else:
            prev = float(memory.d_hat_m_s2[i])
            d_meas = (s - float(memory.s_pred[i])) / gains.one_w
            d_hat = prev + (params.period_s / tc) * (d_meas - prev)
        ref = _reaching(s, params)
        acc = 0.0
        for gj, rj in zip(g, ref):
            acc += gj * rj
        w = (acc - e * gains.sum_g_free_e - ed * gains.sum_g_free_ed - d_hat * gains.sum_g2) / gains.denom
        us.append(ad + w)
        ss.append(s)
        sp.append(gains.one_e * e + gains.one_ed * ed + gains.one_w * w)
        dh.append(d_hat)
    return (np.array(us), np.array(ss), SMPCMemory(s_pred=np.array(sp), d_hat_m_s2=np.array(dh)))


def applied_memory(
    memory: SMPCMemory,
    e_m: Iterable[float],
    ed_m_s: Iterable[float],
    w_applied_m_s2: Iterable[float],
    gains: SMPCGains,
) -> SMPCMemory:
    """The memory with the one-step prediction recomputed from the acceleration that was
    actually applied (after the constraint stage), so that a zone or tilt limit holding the
    command back is not mistaken for a disturbance (anti-windup of the correction)."""
    sp = [
        gains.one_e * float(e) + gains.one_ed * float(ed) + gains.one_w * float(w)
        for e, ed, w in zip(e_m, ed_m_s, w_applied_m_s2)
    ]
    return SMPCMemory(s_pred=np.array(sp), d_hat_m_s2=memory.d_hat_m_s2)


def constrained_command(
    state: VehicleState,
    ref: Reference,
    u_enu_m_s2: Sequence[float] | FloatArray,
    position_params: PositionParams,
    zones: Sequence[Zone],
) -> PositionOutput:
    """The predictive controller's constraint stage applied to an arbitrary acceleration demand.

    `offboard.control.position.position_step` computes u* = a_d - (2/h²)e - (2/h)ė and then
    pre-saturates and projects it exactly onto {zones, tilt, thrust}. Called with a reference at
    the vehicle's own position and velocity (e = ė = 0) and a_d = the demand, its u* *is* the
    demand, so the same exact projection and the same attitude/thrust setpoint construction are
    applied to it (zone rows depend on the state only, in the default barrier mode). Returns the
    control core's PositionOutput."""
    shim = Reference(
        p_enu_m=state.p_enu_m,
        v_enu_m_s=state.v_enu_m_s,
        a_enu_m_s2=(float(u_enu_m_s2[0]), float(u_enu_m_s2[1]), float(u_enu_m_s2[2])),
        yaw_enu_rad=ref.yaw_enu_rad,
        yaw_rate_enu_rad_s=ref.yaw_rate_enu_rad_s,
    )
    return position_step(state, shim, position_params, zones)


class SMPCController:
    """SMPC position law + the predictive controller's constraint stage (see the module doc).

    `step(state, ref)` returns the control core's PositionOutput (accel, attitude setpoint,
    normalized thrust, active constraints). Keeps the SMPC memory between steps; `reset()`
    forgets it. Never raises on bad numbers: a non-finite demand becomes the core's invalid
    (level hover) output."""

    def __init__(
        self, params: SMPCParams, position_params: PositionParams, zones: Iterable[Zone] = ()
    ) -> None:
        self.params = params
        self.position_params = position_params
        self.zones = tuple(zones)
        self._gains = smpc_gains(params)
        self._memory: SMPCMemory | None = None
        self.last_s: FloatArray | None = None

    def reset(self) -> None:
        self._memory = None

    def step(self, state: VehicleState, ref: Reference) -> PositionOutput:
        e = np.subtract(state.p_enu_m, ref.p_enu_m)
        ed = np.subtract(state.v_enu_m_s, ref.v_enu_m_s)
        u, s, mem = smpc_step(e, ed, ref.a_enu_m_s2, self._memory, self.params, self._gains)
        out = constrained_command(state, ref, u, self.position_params, self.zones)
        if np.all(np.isfinite(u)) and out.valid:
            w_applied = np.subtract(out.accel_enu_m_s2, ref.a_enu_m_s2)
            self._memory = applied_memory(mem, e, ed, w_applied, self._gains)
        self.last_s = s
        return out
