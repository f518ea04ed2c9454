"""Emulated PX4: modes, arming, offboard rules and failsafes, landed detection, the position
cascade for hold/land/takeoff, and the inner attitude loop, over the plant dynamics.

Pure: no sockets and no clocks. `Simulation.advance(dt)` moves simulated time; commands and
setpoints come in as calls; what PX4 would say comes out as `statustexts` (drained by the MAVLink
endpoint). Everything follows docs/PX4-WIRE-FACTS.md where it records a behaviour:

* HEARTBEAT: custom_mode = main << 16 | sub << 24; base_mode = CUSTOM (1) | STABILIZE (16) always,
  + GUIDED|AUTO (8|4) in AUTO modes, + MANUAL_INPUT (64) in manual modes, + ARMED (128); OFFBOARD
  while disarmed without a live setpoint stream is base_mode 1 and system_status UNINIT;
  system_status UNINIT during boot (`boot_s`), STANDBY disarmed, ACTIVE armed, CRITICAL after a
  failsafe until the user selects a mode.
* Any mode change is accepted while disarmed. Arming in OFFBOARD without a live stream (an
  accepted SET_ATTITUDE_TARGET within COM_OF_LOSS_T) is TEMPORARILY_REJECTED with "Arming denied:
  Resolve system health failures first"; switching to OFFBOARD while armed without a stream is
  TEMPORARILY_REJECTED with "Switching to Offboard is currently not available".
* Offboard loss: armed in OFFBOARD with no setpoint for COM_OF_LOSS_T -> "Failsafe activated"
  (CRITICAL) and the COM_OBL_RC_ACT action (default 0: POSCTL, which without RC descends at
  MPC_LAND_SPEED holding x/y; 4 Land, 5 Hold; 3 Return is flown as Land; 6/7 disarm).
* Landed state: ON_GROUND -> IN_AIR 0.15 s after arming ("Takeoff detected" at 0.1 s, as the
  recorded PX4 did even before lift-off) -> LANDING in AUTO.LAND -> ON_GROUND once the vehicle
  has rested on the ground for `land_detect_s` ("Landing detected"), and "Disarmed by landing"
  COM_DISARM_LAND s later; the mode then reverts to the last user-selected mode other than Land.
* Disarm in the air without force (21196): TEMPORARILY_REJECTED, "Disarming denied: not landed".

Inner loop: at `inner_hz` the attitude law (the paper's predictive law from
`offboard.control.attitude`, or the PX4-style attitude/rate controller) turns the attitude
setpoint into body torque, using the true attitude and a noisy gyro for the body rates. Setpoint
derivatives for the predictive law: finite differences of the received setpoints (xi_dot from
the last two, xi_ddot from the last three), extrapolated across the hold until the next setpoint
(xi_d + xi_dot tau + xi_ddot tau^2 / 2); `setpoint_derivatives="zero"` disables them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from offboard.control.baselines.px4 import (
    Px4AttitudeParams,
    Px4PositionParams,
    Px4PositionState,
    Px4RateState,
    attitude_from_thrust_dir,
    px4_attitude_rate_sp,
    px4_rate_control,
    velocity_control,
)
from offboard.control.types import VehicleState
from offboard.errors import ConfigError
from offboard.frames import (
    Quat,
    Vec3,
    deg_to_rad,
    q_enu_flu_from_q_ned_frd,
    quat_normalize,
    quat_to_euler_zyx,
    wrap_pi,
    yaw_enu_from_ned,
)
from sitl.disturbances import Wind, WindParams, thrust_disturbance_n, torque_disturbance_nm
from sitl.dynamics import make_dynamics
from sitl.estimator import Estimator, EstimatorParams
from sitl.faults import FaultConfig
from sitl.params import ParamStore
from sitl.px4_sih import Px4InnerParams, Px4RateLoop, allocate_quad_x, allocated_torque, rotor_wrench
from sitl.sensors import Gyro, GyroNoiseParams
from sitl.vehicle import VehicleModel

# --- PX4 mode encodings ---------------------------------------------------------------------
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = (
    1,
    2,
    3,
    4,
    5,
    6,
    7,
)
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6

POSCTL = (MAIN_POSCTL, 0)
OFFBOARD = (MAIN_OFFBOARD, 0)
AUTO_LOITER = (MAIN_AUTO, SUB_LOITER)
AUTO_TAKEOFF = (MAIN_AUTO, SUB_TAKEOFF)
AUTO_LAND = (MAIN_AUTO, SUB_LAND)
MANUAL_MODES = {(MAIN_MANUAL, 0), (MAIN_ALTCTL, 0), POSCTL, (MAIN_ACRO, 0), (MAIN_STABILIZED, 0)}
SUPPORTED_MODES = MANUAL_MODES | {OFFBOARD, AUTO_LOITER, AUTO_TAKEOFF, AUTO_LAND}
MODE_NAMES = {
    (MAIN_MANUAL, 0): "Manual",
    (MAIN_ALTCTL, 0): "Altitude",
    POSCTL: "Position",
    (MAIN_ACRO, 0): "Acro",
    (MAIN_STABILIZED, 0): "Stabilized",
    OFFBOARD: "Offboard",
    AUTO_LOITER: "Hold",
    AUTO_TAKEOFF: "Takeoff",
    AUTO_LAND: "Land",
    (MAIN_AUTO, SUB_MISSION): "Mission",
    (MAIN_AUTO, SUB_RTL): "Return",
    (MAIN_AUTO, SUB_READY): "Ready",
}

BASE_CUSTOM, BASE_AUTO, BASE_GUIDED, BASE_STABILIZE, BASE_MANUAL_INPUT, BASE_ARMED = 1, 4, 8, 16, 64, 128
STATUS_UNINIT, STATUS_STANDBY, STATUS_ACTIVE, STATUS_CRITICAL = 0, 3, 4, 5
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4
RESULT_ACCEPTED, RESULT_TEMPORARILY_REJECTED, RESULT_DENIED, RESULT_UNSUPPORTED, RESULT_FAILED = 0, 1, 2, 3, 4
SEV_CRITICAL, SEV_INFO = 2, 6
FORCE_MAGIC = 21196

# SET_ATTITUDE_TARGET type_mask bits
TM_BODY_ROLL_RATE_IGNORE = 1
TM_BODY_PITCH_RATE_IGNORE = 2
TM_BODY_YAW_RATE_IGNORE = 4
TM_THRUST_BODY_SET = 32
TM_THROTTLE_IGNORE = 64
TM_ATTITUDE_IGNORE = 128
TM_ALL_RATES_IGNORE = TM_BODY_ROLL_RATE_IGNORE | TM_BODY_PITCH_RATE_IGNORE | TM_BODY_YAW_RATE_IGNORE

TEXT_ARM_DENIED = "Arming denied: Resolve system health failures first"


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Everything the plant and the emulated autopilot need (documented defaults)."""

    model: VehicleModel = field(default_factory=VehicleModel)
    dynamics: str = "jsbsim"
    inner_hz: float = 300.0
    attitude_controller: str = "predictive"  # or "px4"
    rho_s: float = 0.2  # predictive inner horizon
    setpoint_derivatives: str = "fd"  # "fd" (finite differences) or "zero"
    disturbances: bool = True
    gyro: GyroNoiseParams = field(default_factory=GyroNoiseParams)
    wind: WindParams | None = None
    seed: int = 0
    boot_s: float = 3.0
    land_detect_s: float = 2.0
    outer_hz: float = 100.0
    params: dict = field(default_factory=dict)
    initial_yaw_ned_deg: float = 0.0  # PX4 SITL starts facing north
    faults: FaultConfig | None = None  # sitl.faults: injected faults (None: none)
    estimator: EstimatorParams | None = None  # sitl.estimator: wire state delay/noise (None: truth)
    px4_inner: Px4InnerParams = field(default_factory=Px4InnerParams)  # rotor model + px4 controller

    def __post_init__(self) -> None:
        if self.attitude_controller not in ("predictive", "px4"):
            raise ConfigError(
                "--attitude-controller",
                f"unknown controller {self.attitude_controller!r}",
                "choose predictive or px4",
            )
        if self.setpoint_derivatives not in ("fd", "zero"):
            raise ConfigError(
                "--setpoint-derivatives",
                f"unknown estimator {self.setpoint_derivatives!r}",
                "choose fd or zero",
            )
        if not (math.isfinite(self.inner_hz) and self.inner_hz >= 250.0):
            raise ConfigError("--inner-hz", f"must be >= 250 Hz, got {self.inner_hz!r}", "the default is 300")
        if not (math.isfinite(self.rho_s) and self.rho_s > 0.0):
            raise ConfigError(
                "--rho-s", f"must be positive, got {self.rho_s!r}", "0.2 s is the tested default"
            )


@dataclass(frozen=True, slots=True)
class Setpoint:
    """An accepted SET_ATTITUDE_TARGET in the control frame."""

    t_s: float
    q_enu_flu: Quat | None  # None: attitude ignored (rate control)
    rates_flu_rad_s: Vec3 | None  # None: rates ignored
    thrust_norm: float
    q_ned_frd_echo: Quat
    type_mask: int


def load_attitude_law():
    """The predictive attitude law of the control core, or None if it is not importable."""
    try:
        from offboard.control.attitude import AttitudeParams, attitude_step
    except ImportError:
        return None
    return AttitudeParams, attitude_step


class Simulation:
    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        self.model = cfg.model
        self.dt_s = 1.0 / cfg.inner_hz
        self.params = ParamStore({"MPC_THR_HOVER": cfg.model.hover_thrust, **cfg.params})
        self.dyn = make_dynamics(cfg.dynamics, cfg.model, self.dt_s)
        self.dyn.reset((0.0, 0.0, 0.0), yaw_enu_from_ned(deg_to_rad(cfg.initial_yaw_ned_deg)))
        self.gyro = Gyro(cfg.gyro, cfg.seed)
        self.wind = Wind(cfg.wind, cfg.seed) if cfg.wind is not None else None
        law = load_attitude_law() if cfg.attitude_controller == "predictive" else None
        self.attitude_controller = "predictive" if law is not None else "px4"
        if law is not None:
            AttitudeParams, self._attitude_step = law
            self._att_params = AttitudeParams(
                rho_s=cfg.rho_s, inertia_kg_m2=cfg.model.inertia_kg_m2, torque_max_nm=cfg.model.torque_max_nm
            )
        self.px4_att = Px4AttitudeParams()
        self._px4_loop = None
        if cfg.model.has_rotors:  # PX4's inner loop on the rotor model: its MC_ROLL_P / MC_PITCH_P too
            self.px4_att = replace(self.px4_att, roll_p=cfg.px4_inner.roll_p, pitch_p=cfg.px4_inner.pitch_p)
            self._px4_loop = Px4RateLoop(self.px4_att, cfg.px4_inner, self.dt_s)
        self._rotor_u = [0.0, 0.0, 0.0, 0.0]
        self.t_s = 0.0
        self._n_steps = 0  # sim time = steps * dt (no accumulated rounding in time_boot_ms)
        self.statustexts: list[tuple[int, str]] = []
        self.counters: dict[str, int] = {}
        # autopilot state
        self.armed = False
        self.mode = AUTO_LOITER
        self.user_mode = AUTO_LOITER
        self.failsafe = False
        self.landed_state = LANDED_ON_GROUND
        self.armed_at_s = -1.0
        self._takeoff_announced = True
        self._was_airborne = False
        self._ground_since_s: float | None = None
        self._landed_at_s: float | None = None
        self.last_setpoint: Setpoint | None = None
        self.home_enu_m: Vec3 = (0.0, 0.0, 0.0)
        self._hold_target: Vec3 = (0.0, 0.0, 0.0)
        self._hold_yaw = 0.0
        self._takeoff_alt_m = 0.0
        self._touched_down = False
        # control state
        self._pos_state = Px4PositionState()
        self._rate_state = Px4RateState()
        self._outer_period = 1.0 / cfg.outer_hz
        self._outer_due = 0.0
        self._att_sp: Quat = (1.0, 0.0, 0.0, 0.0)
        self._thrust_sp = 0.0
        self._yaw_rate_sp = 0.0
        self._rates_sp: Vec3 | None = None
        self._xi_hist: list[tuple[float, Vec3]] = []  # (t, xi_d) of the last setpoints
        self._xi_rate: Vec3 = (0.0, 0.0, 0.0)
        self._xi_acc: Vec3 = (0.0, 0.0, 0.0)
        self._xi_t0 = 0.0
        self._xi0: Vec3 = (0.0, 0.0, 0.0)
        self._last_stamp_ms: int | None = None
        self._stamps_ok = True
        self._xi_src = "arrival"
        self._f_act = 0.0
        self._tau_act = (0.0, 0.0, 0.0)
        self.omega_meas: Vec3 = (0.0, 0.0, 0.0)
        self.torque_cmd: Vec3 = (0.0, 0.0, 0.0)
        #: called with this Simulation after every inner-loop step (recorders, plots); None = off
        self.after_inner_step = None
        #: a constant world-frame force (N, ENU) added to the plant's; None = off (the default)
        self.external_force_enu_n: Vec3 | None = None
        self.state = self.dyn.state()
        self.estimator = Estimator(cfg.estimator, self.dt_s, cfg.seed) if cfg.estimator is not None else None
        if self.estimator is not None:
            self.estimator.reset(self.state)

    @property
    def wire_state(self):
        """The state the MAVLink telemetry reports: the estimate (sitl.estimator), or the truth."""
        return self.state if self.estimator is None else self.estimator.estimate()

    @property
    def rotor_commands(self) -> tuple[float, float, float, float]:
        """Rotor model: the lagged rotor commands u_i in [0, 1] (PX4 numbering); zeros otherwise."""
        u = self._rotor_u
        return (u[0], u[1], u[2], u[3])

    def set_plant_state(self, p_enu_m: Vec3, v_enu_m_s: Vec3, q_enu_flu: Quat, omega_flu_rad_s: Vec3) -> None:
        """Put the plant in the given (airborne) state; the estimate restarts there. Controller
        memory (integrators, rotor lag) is kept. For replays and tests, not for flight."""
        self.dyn.set_state(p_enu_m, v_enu_m_s, q_enu_flu, omega_flu_rad_s)
        self.state = self.dyn.state()
        if self.estimator is not None:
            self.estimator.reset(self.state)

    # ------------------------------------------------------------------ bookkeeping
    def count(self, what: str) -> None:
        self.counters[what] = self.counters.get(what, 0) + 1

    def say(self, severity: int, text: str) -> None:
        self.statustexts.append((severity, text))

    # ------------------------------------------------------------------ heartbeat encoding
    def offboard_signal(self) -> bool:
        sp = self.last_setpoint
        # lost once COM_OF_LOSS_T has elapsed since the last accepted setpoint
        return sp is not None and (self.t_s - sp.t_s) < self.params["COM_OF_LOSS_T"] - 1e-9

    def custom_mode(self) -> int:
        main, sub = self.mode
        return (main << 16) | (sub << 24)

    def base_mode(self) -> int:
        # recorded: OFFBOARD, disarmed, no setpoint ever received -> 1 (after a flight: 17)
        if self.mode == OFFBOARD and not self.armed and self.last_setpoint is None:
            return BASE_CUSTOM
        b = BASE_CUSTOM | BASE_STABILIZE
        if self.mode[0] == MAIN_AUTO:
            b |= BASE_GUIDED | BASE_AUTO
        elif self.mode in MANUAL_MODES:
            b |= BASE_MANUAL_INPUT
        if self.armed:
            b |= BASE_ARMED
        return b

    def system_status(self) -> int:
        if self.t_s < self.cfg.boot_s:
            return STATUS_UNINIT
        if self.failsafe and self.armed:
            return STATUS_CRITICAL
        if self.armed:
            return STATUS_ACTIVE
        if self.mode == OFFBOARD and not self.offboard_signal():
            return STATUS_UNINIT
        return STATUS_STANDBY

    # ------------------------------------------------------------------ commands
    def _arm_allowed(self) -> bool:
        if self.t_s < self.cfg.boot_s:
            return False
        if self.mode == OFFBOARD and not self.offboard_signal():
            return False
        if self.mode in MANUAL_MODES:  # no RC in the SITL
            return False
        return True

    def arm_disarm(self, arm: bool, force: bool) -> int:
        if arm:
            if self.armed:
                return RESULT_ACCEPTED
            if not force and not self._arm_allowed():
                self.say(SEV_CRITICAL, TEXT_ARM_DENIED)
                return RESULT_TEMPORARILY_REJECTED
            self._arm()
            self.say(SEV_INFO, "Armed by external command")
            return RESULT_ACCEPTED
        if not self.armed:
            return RESULT_ACCEPTED
        if not force and not (self.state.on_ground or self.landed_state == LANDED_ON_GROUND):
            self.say(SEV_CRITICAL, "Disarming denied: not landed")
            return RESULT_TEMPORARILY_REJECTED
        self._disarm()
        self.say(SEV_INFO, "Disarmed by external command")
        return RESULT_ACCEPTED

    def _arm(self) -> None:
        self.armed = True
        self.armed_at_s = self.t_s
        self._takeoff_announced = False
        self._was_airborne = False
        self._ground_since_s = None
        self._landed_at_s = None
        self._pos_state = Px4PositionState()
        self._rate_state = Px4RateState()
        s = self.state
        self.home_enu_m = s.p_enu_m
        self._capture_hold()
        if self.mode == AUTO_TAKEOFF:
            self._start_takeoff()

    def _disarm(self) -> None:
        self.armed = False
        self.failsafe = False
        self.landed_state = LANDED_ON_GROUND if self.state.on_ground else self.landed_state
        self._landed_at_s = None

    def set_mode(self, base_mode: int, main: int, sub: int) -> int:
        if not int(base_mode) & BASE_CUSTOM:
            return RESULT_DENIED
        main, sub = int(main), int(sub)
        if main != MAIN_AUTO:
            sub = 0
        target = (main, sub)
        name = MODE_NAMES.get(target, f"mode {main}.{sub}")
        if target not in SUPPORTED_MODES:
            self.say(SEV_CRITICAL, f"Switching to {name} is currently not available")
            return RESULT_DENIED
        if self.armed:
            if target == OFFBOARD and not self.offboard_signal():
                self.say(SEV_CRITICAL, "Switching to Offboard is currently not available")
                return RESULT_TEMPORARILY_REJECTED
            if target in MANUAL_MODES:
                self.say(SEV_CRITICAL, f"Switching to {name} is currently not available")
                return RESULT_TEMPORARILY_REJECTED
        self._enter_mode(target, user=True)
        return RESULT_ACCEPTED

    def _enter_mode(self, target: tuple[int, int], user: bool) -> None:
        prev = self.mode
        self.mode = target
        if target != prev:
            self._xi_hist.clear()  # a new setpoint source: no finite differences across it
        if user:
            self.failsafe = False
            if target not in (AUTO_LAND, AUTO_TAKEOFF):
                self.user_mode = target
        if target != prev or target in (AUTO_LOITER,):
            self._capture_hold()
        if target == AUTO_TAKEOFF and self.armed:
            self._start_takeoff()
        if target == AUTO_LAND and self.armed and self.landed_state == LANDED_IN_AIR:
            self.landed_state = LANDED_LANDING

    def takeoff(self, alt_amsl_m: float, home_alt_amsl_m: float) -> int:
        if math.isfinite(alt_amsl_m):
            self._takeoff_alt_m = max(alt_amsl_m - home_alt_amsl_m, 0.5)
        else:
            self._takeoff_alt_m = self.params["MIS_TAKEOFF_ALT"]
        self._enter_mode(AUTO_TAKEOFF, user=True)
        return RESULT_ACCEPTED

    def land(self) -> int:
        self._enter_mode(AUTO_LAND, user=True)
        return RESULT_ACCEPTED

    def _start_takeoff(self) -> None:
        if self._takeoff_alt_m <= 0.0:
            self._takeoff_alt_m = self.params["MIS_TAKEOFF_ALT"]
        p = self.state.p_enu_m
        self._hold_target = (p[0], p[1], max(self.home_enu_m[2] + self._takeoff_alt_m, p[2]))

    def _capture_hold(self) -> None:
        """Hold target: the stopping point from the current velocity (braking at 3 m/s^2
        horizontally, 2 m/s^2 vertically), as PX4's Hold stops first and then holds."""
        s = self.state
        p, v = s.p_enu_m, s.v_enu_m_s
        if s.on_ground:
            self._hold_target = p
        else:
            self._hold_target = (
                p[0] + v[0] * abs(v[0]) / 6.0,
                p[1] + v[1] * abs(v[1]) / 6.0,
                p[2] + v[2] * abs(v[2]) / 4.0,
            )
        self._hold_yaw = s.euler_rad[2]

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
        if q_enu is not None and self.mode == OFFBOARD:
            self._record_xi(self.t_s, quat_to_euler_zyx(q_enu), stamp_ms)
        return None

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
            rate = tuple(wrap_pi(x2[i] - x1[i]) / d for i in range(3))
            acc = (0.0, 0.0, 0.0)
            if len(h) == 3:
                t0, x0 = h[0]
                d0 = t1 - t0
                r0 = [wrap_pi(x1[i] - x0[i]) / d0 for i in range(3)]
                acc = tuple((rate[i] - r0[i]) / (0.5 * (d + d0)) for i in range(3))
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

    # ------------------------------------------------------------------ time
    def advance(self, duration_s: float) -> None:
        n = int(round(duration_s / self.dt_s))
        for _ in range(max(n, 1) if duration_s > 0 else 0):
            self._inner_step()

    def _supervise(self) -> None:
        t = self.t_s
        p = self.params
        if self.armed and self.mode == OFFBOARD and not self.offboard_signal():
            self.say(SEV_CRITICAL, "Failsafe activated")
            self.failsafe = True
            act = int(p["COM_OBL_RC_ACT"])
            if act in (6, 7):
                self._disarm()
            elif act in (3, 4):
                self._enter_mode(AUTO_LAND, user=False)
            elif act == 5:
                self._enter_mode(AUTO_LOITER, user=False)
            else:
                self._enter_mode(((MAIN_POSCTL, MAIN_ALTCTL, MAIN_MANUAL)[act], 0), user=False)
        if not self.armed:
            if self.landed_state != LANDED_ON_GROUND and self.state.on_ground:
                self.landed_state = LANDED_ON_GROUND  # e.g. after a forced disarm in the air
            return
        s = self.state
        since = t - self.armed_at_s
        if not self._takeoff_announced and since >= 0.1:
            self._takeoff_announced = True
            self.say(SEV_INFO, "Takeoff detected")
        if self.landed_state == LANDED_ON_GROUND and since >= 0.15 and self._landed_at_s is None:
            self.landed_state = LANDED_LANDING if self.mode == AUTO_LAND else LANDED_IN_AIR
        if not s.on_ground and s.p_enu_m[2] > 0.1:
            self._was_airborne = True
        # land detector
        if self.landed_state in (LANDED_IN_AIR, LANDED_LANDING) and (
            self._was_airborne or self.mode == AUTO_LAND
        ):
            resting = s.on_ground and abs(s.v_enu_m_s[2]) < 0.2
            if resting:
                if self._ground_since_s is None:
                    self._ground_since_s = t
                elif t - self._ground_since_s >= self.cfg.land_detect_s:
                    self.landed_state = LANDED_ON_GROUND
                    self._landed_at_s = t
                    self.say(SEV_INFO, "Landing detected")
            else:
                self._ground_since_s = None
        if self._landed_at_s is not None:
            delay = p["COM_DISARM_LAND"]
            if delay >= 0.0 and t - self._landed_at_s >= delay:
                revert = self.mode in (AUTO_LAND, AUTO_TAKEOFF) or self.failsafe or self.mode in MANUAL_MODES
                self._disarm()
                self.say(SEV_INFO, "Disarmed by landing")
                if revert:  # back to the last user-selected mode that allows arming (recorded)
                    self.mode = self.user_mode
                return
        prflt = p["COM_DISARM_PRFLT"]
        if not self._was_airborne and prflt >= 0.0 and since >= prflt and s.on_ground:
            self._disarm()
            self.landed_state = LANDED_ON_GROUND
            self.say(SEV_INFO, "Disarmed by auto preflight disarming")

    def _outer_step(self, dt: float) -> None:
        """Mode-dependent attitude/thrust setpoint (runs at outer_hz)."""
        s = self.state
        mode = self.mode
        if mode == OFFBOARD:
            sp = self.last_setpoint
            if sp is None:
                self._thrust_sp = 0.0
                return
            self._thrust_sp = sp.thrust_norm
            if sp.q_enu_flu is not None:
                self._att_sp = sp.q_enu_flu
                self._rates_sp = None
                self._yaw_rate_sp = sp.rates_flu_rad_s[2] if sp.rates_flu_rad_s is not None else 0.0
            else:
                self._rates_sp = sp.rates_flu_rad_s
            return
        self._rates_sp = None
        p = self.params
        pp = self._position_params()
        vs = VehicleState(self.t_s, s.p_enu_m, s.v_enu_m_s, s.q_enu_flu, self.omega_meas)
        tx, ty, tz = self._hold_target
        px, py, pz = s.p_enu_m
        vx = pp.xy_p * (tx - px)
        vy = pp.xy_p * (ty - py)
        n = math.hypot(vx, vy)
        if n > pp.xy_vel_max_m_s:
            vx, vy = vx * pp.xy_vel_max_m_s / n, vy * pp.xy_vel_max_m_s / n
        if mode == AUTO_LAND or mode in MANUAL_MODES:
            agl = pz - self.home_enu_m[2]
            vz = -(p["MPC_LAND_CRWL"] if agl < 1.0 else p["MPC_LAND_SPEED"])
        elif mode == AUTO_TAKEOFF:
            vz = min(p["MPC_TKO_SPEED"], max(-pp.z_vel_max_dn_m_s, pp.z_p * (tz - pz)))
            if abs(tz - pz) < 0.1:
                self._enter_mode(AUTO_LOITER, user=False)
                self._hold_target = (tx, ty, tz)
        else:
            vz = min(max(pp.z_p * (tz - pz), -pp.z_vel_max_dn_m_s), pp.z_vel_max_up_m_s)
        att, _, self._pos_state = velocity_control(
            vs, (vx, vy, vz), (0.0, 0.0, 0.0), self._hold_yaw, pp, self._pos_state, dt
        )
        if mode == AUTO_LAND or mode in MANUAL_MODES:
            if s.on_ground:
                self._touched_down = True
            if self._touched_down:
                # ground contact while descending: cut thrust and stay down (PX4's land detector
                # ramps the thrust to zero at "ground contact")
                att = replace(
                    att, q_enu_flu=attitude_from_thrust_dir((0.0, 0.0, 1.0), self._hold_yaw), thrust_norm=0.0
                )
        else:
            self._touched_down = False
        self._att_sp = att.q_enu_flu
        self._thrust_sp = att.thrust_norm
        self._yaw_rate_sp = 0.0
        if self.cfg.attitude_controller == "predictive":
            self._record_xi(self.t_s, quat_to_euler_zyx(att.q_enu_flu))

    def _position_params(self) -> Px4PositionParams:
        p = self.params
        key = (
            p["MPC_THR_HOVER"],
            p["MPC_THR_MIN"],
            p["MPC_THR_MAX"],
            p["MPC_TILTMAX_AIR"],
            p["MPC_XY_VEL_MAX"],
            p["MPC_Z_VEL_MAX_UP"],
            p["MPC_Z_VEL_MAX_DN"],
        )
        if getattr(self, "_pp_key", None) != key:
            self._pp_key = key
            self._pp = Px4PositionParams(
                thr_hover=key[0],
                thr_min=key[1],
                thr_max=key[2],
                tilt_max_rad=deg_to_rad(key[3]),
                xy_vel_max_m_s=key[4],
                z_vel_max_up_m_s=key[5],
                z_vel_max_dn_m_s=key[6],
            )
        return self._pp

    def _inner_step(self) -> None:
        dt = self.dt_s
        m = self.model
        if self.t_s + 1e-12 >= self._outer_due:
            # supervisor (failsafes, land detector) and position loop at outer_hz
            self._outer_due = self.t_s + self._outer_period - 1e-12
            self._supervise()
            if self.armed:
                self._outer_step(self._outer_period)
        s = self.state
        w = s.omega_flu_rad_s
        self.omega_meas = om = self.gyro.measure(w[0], w[1], w[2], dt)
        fc = self.cfg.faults
        if fc is not None:
            b = fc.gyro_bias(self.t_s)
            if b is not None:
                self.omega_meas = om = (om[0] + b[0], om[1] + b[1], om[2] + b[2])
        if self._px4_loop is not None:
            f, tx, ty, tz = self._rotor_step(s, om, dt)
        else:
            if not self.armed:
                f_cmd = 0.0
                tau = (0.0, 0.0, 0.0)
            else:
                f_cmd = self._thrust_sp * m.thrust_max_n
                tau = self._attitude_control(s, om, dt)
            self.torque_cmd = tau
            # motor lag
            if m.motor_tau_s > 0.0:
                a = 1.0 - math.exp(-dt / m.motor_tau_s)
                self._f_act += (f_cmd - self._f_act) * a
                ta = self._tau_act
                self._tau_act = (
                    ta[0] + (tau[0] - ta[0]) * a,
                    ta[1] + (tau[1] - ta[1]) * a,
                    ta[2] + (tau[2] - ta[2]) * a,
                )
                f, tq = self._f_act, self._tau_act
            else:
                f, tq = f_cmd, tau
            tx, ty, tz = tq
        kw = m.angular_damping_nm_per_rad_s
        if kw > 0.0:  # SIH angular damper -k omega (true body rates)
            w = s.omega_flu_rad_s
            tx, ty, tz = tx - kw * w[0], ty - kw * w[1], tz - kw * w[2]
        if self.cfg.disturbances and self.armed:
            t = self.t_s
            f = f + thrust_disturbance_n(t)
            d = torque_disturbance_nm(t)
            tx, ty, tz = tx + d[0], ty + d[1], tz + d[2]
        fx = fy = fz = 0.0
        kv = m.drag_n_per_m_s
        if kv > 0.0:  # SIH first-order drag on airspeed, always on (the model's coefficient)
            v = s.v_enu_m_s
            if self.wind is not None:
                w = self.wind.velocity_enu_m_s(dt)
                fx, fy, fz = -kv * (v[0] - w[0]), -kv * (v[1] - w[1]), -kv * (v[2] - w[2])
            else:
                fx, fy, fz = -kv * v[0], -kv * v[1], -kv * v[2]
        elif self.wind is not None:
            fx, fy, fz = self.wind.force_enu_n(s.v_enu_m_s, dt)
        xf = self.external_force_enu_n
        if xf is not None:  # a force the model does not explain (sitl.replay: the record's)
            fx, fy, fz = fx + xf[0], fy + xf[1], fz + xf[2]
        if fc is not None:
            f = f * fc.thrust_scale(self.t_s)
            g = fc.gust_force_enu_n(self.t_s)
            if g is not None:
                fx, fy, fz = fx + g[0], fy + g[1], fz + g[2]
        self.dyn.step(max(f, 0.0), tx, ty, tz, dt, fx, fy, fz)
        self._n_steps += 1
        self.t_s = self._n_steps * dt
        self.state = self.dyn.state()
        if self.estimator is not None:
            self.estimator.push(self.state)
        if self.after_inner_step is not None:
            self.after_inner_step(self)

    def _rotor_step(self, s, om: Vec3, dt: float) -> tuple[float, float, float, float]:
        """Rotor model: PX4's inner loop (sitl.px4_sih) -> rotor commands -> SIH rotor lag ->
        (collective thrust N, FLU torque N m)."""
        m = self.model
        loop = self._px4_loop
        rate_f, acc_f = loop.filter_gyro(om)
        per = m.rotor_torque_per_unit_nm
        if not self.armed:
            u_sp = (0.0, 0.0, 0.0, 0.0)
            tn = (0.0, 0.0, 0.0)
            loop.integral = [0.0, 0.0, 0.0]
        else:
            if self._rates_sp is None and self.attitude_controller == "predictive":
                xi_d, xi_d_dot, xi_d_ddot = self._xi_reference()
                tau = self._attitude_step(
                    s.euler_rad, om, xi_d, xi_d_dot, xi_d_ddot, self._att_params
                ).torque_flu_nm
                tn = (tau[0] / per[0], tau[1] / per[1], tau[2] / per[2])
            else:
                if self._rates_sp is not None:
                    rate_sp = self._rates_sp
                else:
                    rate_sp = px4_attitude_rate_sp(s.q_enu_flu, self._att_sp, self._yaw_rate_sp, self.px4_att)
                tn = loop.update(rate_f, acc_f, rate_sp, s.on_ground)
            u_sp = allocate_quad_x(self._thrust_sp, tn[0], tn[1], tn[2])
            loop.report_allocation(tn, allocated_torque(u_sp))
        self.torque_cmd = (tn[0] * per[0], tn[1] * per[1], tn[2] * per[2])
        k = dt / m.motor_tau_s if m.motor_tau_s > dt else 1.0  # SIH: u += dt / SIH_T_TAU (u_sp - u)
        u = self._rotor_u
        for i in range(4):
            u[i] += k * (u_sp[i] - u[i])
        return rotor_wrench(u, m.rotor_thrust_max_n, m.arm_length_m, m.rotor_yaw_torque_max_nm)

    def _attitude_control(self, s, om: Vec3, dt: float) -> Vec3:
        m = self.model
        if self._rates_sp is not None:
            rate_sp = self._rates_sp
        elif self.attitude_controller == "predictive":
            xi_d, xi_d_dot, xi_d_ddot = self._xi_reference()
            out = self._attitude_step(s.euler_rad, om, xi_d, xi_d_dot, xi_d_ddot, self._att_params)
            return tuple(out.torque_flu_nm)
        else:
            rate_sp = px4_attitude_rate_sp(s.q_enu_flu, self._att_sp, self._yaw_rate_sp, self.px4_att)
        tau, self._rate_state = px4_rate_control(
            om, rate_sp, m.inertia_kg_m2, m.torque_max_nm, self.px4_att, self._rate_state, dt
        )
        return tau

    # ------------------------------------------------------------------ public views
    @property
    def attitude_setpoint_q_enu_flu(self) -> Quat:
        """The attitude setpoint the inner loop is tracking (offboard or the cascade's)."""
        return self._att_sp

    @property
    def thrust_setpoint_norm(self) -> float:
        """The normalized collective thrust commanded (0 when disarmed is applied separately)."""
        return self._thrust_sp
