"""The emulated autopilot's configuration (`SimConfig`) and state (`SimulationState`): the plant,
the sensors, the modes and arming, the setpoint stream and the inner loop's memory, with the
bookkeeping every part of `sitl.autopilot.Simulation` uses (counters, status texts) and the
public views of the state."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from offboard.control.attitude import AttitudeParams
from offboard.control.baselines.px4 import Px4AttitudeParams, Px4PositionState, Px4RateState
from offboard.errors import ConfigError
from offboard.frames import Quat, Vec3, deg_to_rad, yaw_enu_from_ned
from sitl.disturbances import Wind, WindParams
from sitl.dynamics import make_dynamics
from sitl.dynamics.base import PlantState
from sitl.dynamics.rigid import RigidBodyDynamics
from sitl.ekf2_model import Ekf2Estimator, Ekf2Params
from sitl.estimator import Estimator, EstimatorParams
from sitl.faults import FaultConfig
from sitl.params import ParamStore
from sitl.plant_kernels import IO_N, IO_OMEGA, IO_THRUST, IO_TORQUE, REC_N
from sitl.px4_modes import AUTO_LOITER, LANDED_ON_GROUND
from sitl.px4_sih import Px4InnerParams, Px4RateLoop
from sitl.sensors import Gyro, GyroNoiseParams
from sitl.vehicle import VehicleModel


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
    #: the state on the wire: sitl.estimator (delay and white noise), sitl.ekf2_model (EKF2's
    #: errors fusing SIH's sensors), or None (the truth)
    estimator: EstimatorParams | Ekf2Params | None = None
    px4_inner: Px4InnerParams = field(default_factory=Px4InnerParams)  # rotor model + px4 controller
    #: time from an offboard setpoint's arrival to the moment the inner loop takes it (s): PX4's
    #: MAVLink receiver, uORB and its module scheduling (the arrival still proves the stream
    #: alive at once, as in PX4)
    setpoint_delay_s: float = 0.0

    def __post_init__(self) -> None:
        d = self.setpoint_delay_s
        if (
            isinstance(d, bool)
            or not isinstance(d, (int, float))
            or not (math.isfinite(d) and 0.0 <= d <= 0.5)
        ):
            raise ConfigError("setpoint_delay_s", f"{d!r} is not a delay in 0..0.5 s", "give e.g. 0.025")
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


@dataclass(frozen=True, slots=True)
class ActuatorLimits:
    """What the airframe's actuators can apply: |torque_i| <= `torque_max_flu_nm[i]` and
    0 <= thrust <= `thrust_max_n`. The collective model: its torque box and m g / hover thrust;
    the rotor model: two rotors full and two off (2 L T_max roll/pitch, 2 Q_max yaw), 4 T_max."""

    torque_max_flu_nm: Vec3
    thrust_max_n: float

    @classmethod
    def of(cls, model: VehicleModel) -> ActuatorLimits:
        if model.has_rotors:
            lt = model.arm_length_m * model.rotor_thrust_max_n
            return cls((2.0 * lt, 2.0 * lt, 2.0 * model.rotor_yaw_torque_max_nm), model.thrust_max_n)
        return cls(model.torque_max_nm, model.thrust_max_n)


class Saturation:
    """Plant-side actuator saturation: inner steps whose torque command was clamped, per FLU
    axis, and whose thrust command was clamped. The counters live in `counts` (torque x, y, z,
    thrust; float64, counted by `sitl.plant_kernels.clamp_kernel`)."""

    __slots__ = ("counts",)

    def __init__(self) -> None:
        self.counts = np.zeros(4)

    @property
    def torque_clamped_steps(self) -> list[int]:
        c = self.counts
        return [int(c[0]), int(c[1]), int(c[2])]

    @property
    def thrust_clamped_steps(self) -> int:
        return int(self.counts[3])


def make_estimator(params: EstimatorParams | Ekf2Params | None, dt_s: float, seed: int):
    """The wire's estimator for `params` (None: the truth on the wire)."""
    if params is None:
        return None
    if isinstance(params, Ekf2Params):
        return Ekf2Estimator(params, dt_s, seed)
    return Estimator(params, dt_s, seed)


class SimulationState:
    """Everything the emulated autopilot and its plant hold; see `sitl.autopilot.Simulation`."""

    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        self.model = cfg.model
        #: `model.rotor_torque_per_unit_nm` (a computed property of the frozen model) and the model
        #: it was computed for: the rotor model reads it every inner step (`InnerLoop._rotor_step`)
        self._per_unit_model: object = None
        self._per_unit_nm: Vec3 = (0.0, 0.0, 0.0)
        self.dt_s = 1.0 / cfg.inner_hz
        self.params = ParamStore({"MPC_THR_HOVER": cfg.model.hover_thrust, **cfg.params})
        self.dyn = make_dynamics(cfg.dynamics, cfg.model, self.dt_s)
        self.dyn.reset((0.0, 0.0, 0.0), yaw_enu_from_ned(deg_to_rad(cfg.initial_yaw_ned_deg)))
        self.gyro = Gyro(cfg.gyro, cfg.seed)
        self.wind = Wind(cfg.wind, cfg.seed) if cfg.wind is not None else None
        self.attitude_controller = cfg.attitude_controller
        self._att_params = AttitudeParams(
            rho_s=cfg.rho_s, inertia_kg_m2=cfg.model.inertia_kg_m2, torque_max_nm=cfg.model.torque_max_nm
        )
        self.px4_att = Px4AttitudeParams()
        self._px4_loop = None
        if cfg.model.has_rotors:  # PX4's inner loop on the rotor model: its MC_ROLL_P / MC_PITCH_P too
            self.px4_att = replace(self.px4_att, roll_p=cfg.px4_inner.roll_p, pitch_p=cfg.px4_inner.pitch_p)
            self._px4_loop = Px4RateLoop(self.px4_att, cfg.px4_inner, self.dt_s)
        self._rotor_u = np.zeros(4)  # the lagged rotor commands (the rotor kernel's memory)
        self._rotor_out = np.zeros(7)  # the rotor kernel's output: thrust, torque, commanded torque
        self._rotor_c = np.zeros(0)
        self._rotor_dt = -1.0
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
        #: the simulated instant of the last disarm, of the last switch out of OFFBOARD (None
        #: before any)
        self.disarmed_at_s: float | None = None
        self.left_offboard_at_s: float | None = None
        self._takeoff_announced = True
        self._was_airborne = False
        self._ground_since_s: float | None = None
        self._landed_at_s: float | None = None
        self.last_setpoint: Setpoint | None = None
        #: setpoints received, not yet taken by the inner loop (`setpoint_delay_s`), and the one
        #: it flies
        self._sp_pending: deque[Setpoint] = deque()
        self._sp_active: Setpoint | None = None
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
        #: the inner step's output (`sitl.plant_kernels.IO_*`): the gyro's sample, the applied
        #: thrust and torque (views: `omega_meas`, `thrust_applied_n`, `torque_applied_flu_nm`)
        self._io = np.zeros(IO_N)
        self._torque_cmd: Vec3 = (0.0, 0.0, 0.0)
        #: what the airframe can apply, enforced by the plant itself (`saturation` counts it)
        self.actuator_limits = lim = ActuatorLimits.of(cfg.model)
        self._lim = np.array((*lim.torque_max_flu_nm, lim.thrust_max_n), dtype=float)
        self._kw = float(cfg.model.angular_damping_nm_per_rad_s)
        self._kv = float(cfg.model.drag_n_per_m_s)
        self.saturation = Saturation()
        #: called with this Simulation after every inner-loop step (recorders, plots); None = off
        self.after_inner_step = None
        #: with `after_inner_step`, for a recorder that takes several steps at once: the
        #: compiled steps of the rigid plant then run several a call and call this instead, with
        #: this Simulation after them and one row per step (`sitl.plant_kernels.REC_*`: time,
        #: applied torque, Euler angles); None: every step one at a time, `after_inner_step`
        self.after_inner_steps = None
        self._rec = np.zeros((16, REC_N))  # the rows of one such call (the most steps it takes)
        #: a constant world-frame force (N, ENU) added to the plant's; None = off (the default)
        self.external_force_enu_n: Vec3 | None = None
        self._state: PlantState | None = self.dyn.state()
        self.estimator = make_estimator(cfg.estimator, self.dt_s, cfg.seed)
        if self.estimator is not None:
            self.estimator.reset(self.state)
        #: the inner step may run compiled up to the plant (`InnerLoop._actuated_step`): the rotor
        #: model, no faults, wind or disturbances, EKF2 or the truth on the wire; and on the
        #: rigid plant whole, several steps a call (`InnerLoop._fused_steps`)
        self._rigid = isinstance(self.dyn, RigidBodyDynamics)
        self._fusable = (
            self._px4_loop is not None
            and cfg.faults is None
            and self.wind is None
            and not cfg.disturbances
            and (self.estimator is None or isinstance(self.estimator, Ekf2Estimator))
        )

    @property
    def state(self) -> PlantState:
        """The plant's true state now (built from the plant's memory when first read)."""
        s = self._state
        if s is None:
            s = self._state = self.dyn.state()
        return s

    @state.setter
    def state(self, value: PlantState | None) -> None:
        self._state = value

    @property
    def omega_meas(self) -> Vec3:
        """The gyro's last sample (FLU, rad/s), faults included."""
        io = self._io
        return (float(io[IO_OMEGA]), float(io[IO_OMEGA + 1]), float(io[IO_OMEGA + 2]))

    @omega_meas.setter
    def omega_meas(self, om: Vec3) -> None:
        self._io[IO_OMEGA : IO_OMEGA + 3] = om

    @property
    def thrust_applied_n(self) -> float:
        """The collective thrust (N) the actuators applied on the last step, within
        `actuator_limits` (before disturbances and faults)."""
        return float(self._io[IO_THRUST])

    @property
    def torque_applied_flu_nm(self) -> Vec3:
        """The torque (FLU, N m) the actuators applied on the last step, within
        `actuator_limits` (before damping, disturbances and faults)."""
        io = self._io
        return (float(io[IO_TORQUE]), float(io[IO_TORQUE + 1]), float(io[IO_TORQUE + 2]))

    @property
    def torque_cmd(self) -> Vec3:
        """What the inner law commanded (FLU, N m), before the actuators' limits."""
        if self._px4_loop is not None:
            out = self._rotor_out
            return (float(out[4]), float(out[5]), float(out[6]))
        return self._torque_cmd

    @torque_cmd.setter
    def torque_cmd(self, tau: Vec3) -> None:
        self._torque_cmd = tau

    @property
    def wire_state(self):
        """The state the MAVLink telemetry reports: the estimate (sitl.estimator), or the truth."""
        return self.state if self.estimator is None else self.estimator.estimate(self.state)

    @property
    def rotor_commands(self) -> tuple[float, float, float, float]:
        """Rotor model: the lagged rotor commands u_i in [0, 1] (PX4 numbering); zeros otherwise."""
        u = self._rotor_u
        return (float(u[0]), float(u[1]), float(u[2]), float(u[3]))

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

    # ------------------------------------------------------------------ public views
    @property
    def attitude_setpoint_q_enu_flu(self) -> Quat:
        """The attitude setpoint the inner loop is tracking (offboard or the cascade's)."""
        return self._att_sp

    @property
    def thrust_setpoint_norm(self) -> float:
        """The normalized collective thrust commanded (0 when disarmed is applied separately)."""
        return self._thrust_sp
