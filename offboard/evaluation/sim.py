"""`offboard sim`: the whole loop over a real wire, in one call.

`run_sim(SimConfig(...))` starts the bundled SITL (a PX4-compatible MAVLink endpoint on loopback
UDP, free ports) and the offboard daemon (a second MAVLink endpoint), lets the daemon fly the
mission against the SITL in lockstep (or real time), and returns a `SimResult`: the report
(`offboard.evaluation.report`), the per-sample trace it was computed from, and what `plot()` needs.

The two endpoints talk only MAVLink over UDP, exactly as `sitl` and `offboard run` would as two
separate programs (the SITL server runs in a thread of this process in lockstep, in a worker
process in real time). Evaluation data comes from both ends: the daemon's per-step records
(state, reference, controller step time, latency) and the SITL's plant records (applied torque,
attitude, attitude setpoint, thrust), joined on simulated time.

What the sim adds to running the two programs, each for a stated reason (see the README's
"Evaluation" section): the autopilot boots before the daemon starts (`preboot`); in lockstep
the daemon's wall-clock setpoint watchdog is off and its wall-clock link checks are relaxed; the
offboard-link streams the daemon does not read are switched off over its own link
(`trim_streams`); the plant advances one period per read of its socket (no backlog) and runs
free at 20x only after the daemon has left OFFBOARD (`serve_lockstep_fast`).

Interfaces used from the other parts: `sitl.server.Sitl` (`start`, `handle_datagram`,
`step_period`, `offboard.default_remote`, `links`, `sim`), the plant's state inside
`sitl.autopilot.Simulation` for `PlantRecorder` (its public `after_inner_step` hook,
`torque_cmd`, `attitude_setpoint_q_enu_flu`, `thrust_setpoint_norm`, `armed`, `mode`,
`state.euler_rad`), and
`offboard.daemon.runner.run_mission` with a `controller_factory` and `keep_records`.

Also here: `ProgressBar`, the one-line terminal progress bar of `offboard sim` / `campaign`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from offboard.errors import ConfigError
from offboard.evaluation.report import FlightTrace, Report, build_report


class ProgressBar:
    """`update(done)` redraws ``label [#####.....]  45%  45/100  ETA 12 s``; `close()` ends it."""

    def __init__(
        self,
        total: float,
        label: str = "",
        *,
        stream: TextIO | None = None,
        enabled: bool | None = None,
        width: int = 30,
        unit: str = "",
        min_interval_s: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.total = float(total) if total > 0 else 1.0
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled
        self.width = width
        self.unit = unit
        self.min_interval_s = min_interval_s
        self._clock = clock
        self._t0 = clock()
        self._last_draw = -float("inf")
        self._done = 0.0
        self._drawn = False

    def render(self, done: float) -> str:
        """The bar's text for `done` units (no terminal control characters)."""
        frac = min(max(done / self.total, 0.0), 1.0)
        filled = int(round(frac * self.width))
        elapsed = self._clock() - self._t0
        eta = ""
        if 0.0 < frac < 1.0 and elapsed > 0:
            eta = f"  ETA {elapsed * (1.0 - frac) / frac:.0f} s"
        unit = f" {self.unit}" if self.unit else ""
        fmt = (lambda v: f"{v:.0f}") if self.total >= 10 else (lambda v: f"{v:.1f}")
        head = f"{self.label} " if self.label else ""
        return (
            f"{head}[{'#' * filled}{'.' * (self.width - filled)}] {frac * 100:3.0f}%  "
            f"{fmt(done)}/{fmt(self.total)}{unit}{eta}"
        )

    def update(self, done: float) -> None:
        self._done = done
        if not self.enabled:
            return
        now = self._clock()
        if now - self._last_draw < self.min_interval_s and done < self.total:
            return
        self._last_draw = now
        self.stream.write("\r\x1b[2K" + self.render(done))
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        if self.enabled and self._drawn:
            self.stream.write("\r\x1b[2K")
            self.stream.flush()


# =============================================================================================
# Orchestration
# =============================================================================================

CONTROLLERS = ("predictive", "pid", "smpc", "linear_mpc", "nmpc")
PRESETS = ("default", "idealised", "paper")
DYNAMICS = ("jsbsim", "rigid")

#: The control period of the whole loop in lockstep (s): one plant period per setpoint, and the
#: telemetry rate the daemon asks for (100 Hz).
CONTROL_PERIOD_S = 0.01


@dataclass(frozen=True)
class SimConfig:
    """One `offboard sim` run. `overrides` sets controller parameters by field name: any
    `PositionParams` field (h_s, zone_mode is not numeric so not here, barrier_omega_rad_s, ...),
    `rho_s` (the SITL's predictive attitude horizon), and for smpc / linear_mpc any field of
    `SMPCParams` / `LinearMPCParams`. `faults`: a `sitl.faults.FaultConfig` injected by the
    SITL (as `sitl --fault`; None = none). `signing_key`: an `offboard.link.signing.SigningKey`
    both ends sign with and require (as `sitl` / `offboard run --signing-key`; never shown)."""

    mission: str = "default"
    controller: str = "predictive"
    #: predictive-law preset; None: the one tuned for the plant profile (default on px4-sih,
    #: idealised on paper), see `offboard.control.params.resolve_preset_profile`
    preset: str | None = None
    attitude_controller: str | None = None
    dynamics: str = "jsbsim"
    seed: int = 0
    disturbances: bool = True
    realtime: bool = False
    duration_s: float | None = None
    log_dir: Path | None = None
    overrides: Mapping[str, float] = field(default_factory=dict)
    timeout_s: float = 600.0
    faults: Any = None
    signing_key: Any = field(default=None, repr=False)
    #: SITL plant profile (sitl.profiles): "px4-sih" (PX4's SIH quad-X and inner loop) or "paper"
    #: (the paper's idealised plant); None = px4-sih, or paper under preset "paper" (so the
    #: paper's Table 1 / figures stay reproducible). `plant_profile` is the resolved name.
    profile: str | None = None
    #: the plant's mass relative to the profile's (1.3 = a 30 % heavier vehicle than the
    #: autopilot and the controller believe: an unmodelled payload)
    mass_scale: float = 1.0
    #: a steady wind (ENU, m/s; the profile's drag acts on airspeed); None = calm
    wind_enu_m_s: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        from sitl.faults import FaultConfig
        from sitl.profiles import check_profile

        if self.profile is not None:
            check_profile(self.profile, "--profile")
        if self.preset is not None and self.preset not in PRESETS:
            raise ConfigError(
                "--preset", f"unknown preset {self.preset!r}", "choose from " + ", ".join(PRESETS)
            )
        from offboard.control.params import resolve_preset_profile

        preset, _ = resolve_preset_profile(self.preset, self.profile)
        object.__setattr__(self, "preset", preset)
        if not (
            isinstance(self.mass_scale, (int, float))
            and math.isfinite(self.mass_scale)
            and 0.5 <= self.mass_scale <= 1.8
        ):
            raise ConfigError(
                "--mass-scale",
                f"{self.mass_scale!r} is not a factor in [0.5, 1.8]",
                "1.3 flies a vehicle 30 % heavier than the profile's",
            )
        if self.wind_enu_m_s is not None and not (
            len(self.wind_enu_m_s) == 3
            and all(math.isfinite(v) and abs(v) <= 15.0 for v in self.wind_enu_m_s)
        ):
            raise ConfigError(
                "--wind-enu-m-s",
                f"{self.wind_enu_m_s!r} is not 3 speeds within +-15 m/s",
                "e.g. --wind-enu-m-s 3 0 0 (3 m/s towards east)",
            )

        if self.faults is not None and not isinstance(self.faults, FaultConfig):
            raise ConfigError(
                "--fault",
                f"not a fault configuration: {self.faults!r}",
                "give KEY=VALUE items, e.g. --fault both.loss_pct=10",
            )
        if self.controller not in CONTROLLERS:
            raise ConfigError(
                "--controller",
                f"unknown controller {self.controller!r}",
                "choose from " + ", ".join(CONTROLLERS),
            )
        if self.preset not in PRESETS:
            raise ConfigError(
                "--preset", f"unknown preset {self.preset!r}", "choose from " + ", ".join(PRESETS)
            )
        if self.dynamics not in DYNAMICS:
            raise ConfigError("--dynamics", f"unknown dynamics {self.dynamics!r}", "choose jsbsim or rigid")
        if self.attitude_controller not in (None, "predictive", "px4"):
            raise ConfigError(
                "--attitude-controller",
                f"unknown attitude controller {self.attitude_controller!r}",
                "choose predictive or px4",
            )
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(
                "--duration",
                f"must be a positive number of seconds, got {self.duration_s!r}",
                "e.g. --duration 10",
            )
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ConfigError("--timeout", f"must be positive, got {self.timeout_s!r}")

    @property
    def plant_profile(self) -> str:
        """The SITL plant profile: as asked, else the one the preset was tuned on (paper for the
        paper and idealised presets, px4-sih for default)."""
        from offboard.control.params import resolve_preset_profile

        return resolve_preset_profile(self.preset, self.profile)[1]

    @property
    def inner_controller(self) -> str:
        """The SITL's attitude loop: as asked, else PX4's on the px4-sih profile, else px4 for
        the PX4-style cascade (a whole PX4 stack), else the paper's predictive law."""
        if self.attitude_controller is not None:
            return self.attitude_controller
        if self.plant_profile == "px4-sih":
            return "px4"
        return "px4" if self.controller == "pid" else "predictive"

    @property
    def label(self) -> str:
        name = self.controller if self.preset == "default" else f"{self.controller}/{self.preset}"
        return name


@dataclass(frozen=True)
class SimReport(Report):
    """The report of one `offboard sim` run: `offboard.evaluation.report`'s keys (REPORT_KEYS), then the
    sim's own (SIM_REPORT_KEYS): ``faults`` (null without fault injection, else ``config``: the
    fault settings that differ from none, and ``counters``: the SITL's per-direction datagram
    counts ``sent``/``lost``/``duplicated``/``reordered``/``delivered``) and ``signing`` (null
    without a key, else the frames each end rejected, by kind, and how many the daemon
    accepted) and ``solver`` (null but for the NMPC: its solver outcomes over the flight's
    control steps, `nmpc_solver_counts`)."""

    extra: Mapping[str, Any] = field(default_factory=dict)

    def __getitem__(self, key: str) -> Any:
        if key in self.extra:
            return self.extra[key]
        return self.values[key]

    def to_dict(self) -> dict[str, Any]:
        out = super().to_dict()
        out.update({k: self.extra.get(k) for k in SIM_REPORT_KEYS})
        return out


#: the keys `SimReport.to_dict` adds after REPORT_KEYS
SIM_REPORT_KEYS = ("faults", "signing", "solver")


def nmpc_solver_counts(records: Any) -> dict[str, int]:
    """The NMPC's solver outcomes over a flight's control steps (its diagnostics labels):
    `failures` (did not converge within the iteration budget), `fallback_steps` (the last
    converged plan, shifted, was flown), `brake_steps` (no plan left: braking)."""
    counts = {"steps": 0, "failures": 0, "fallback_steps": 0, "brake_steps": 0}
    for r in records:
        labels = r.active.split(";") if r.active else ()
        if not math.isfinite(r.step_us):
            continue
        counts["steps"] += 1
        counts["failures"] += "nmpc:not_converged" in labels
        counts["fallback_steps"] += "nmpc:fallback" in labels
        counts["brake_steps"] += "nmpc:brake" in labels
    return counts


def _json_number(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return "inf" if v > 0 else ("-inf" if v < 0 else "nan")
    return v


def faults_config_dict(faults: Any) -> dict[str, Any]:
    """The fields of a `FaultConfig` that differ from the default (no fault), as a JSON object;
    `seed` always; per-direction settings under ``uplink`` / ``downlink``."""
    from sitl.faults import FaultConfig, LinkFaults

    out: dict[str, Any] = {"seed": int(faults.seed)}
    none = FaultConfig()
    for f in dataclasses.fields(FaultConfig):
        if f.name == "seed":
            continue
        v = getattr(faults, f.name)
        if isinstance(v, LinkFaults):
            diff = {
                g.name: _json_number(getattr(v, g.name))
                for g in dataclasses.fields(LinkFaults)
                if getattr(v, g.name) != getattr(LinkFaults(), g.name)
            }
            if diff:
                out[f.name] = diff
        elif v != getattr(none, f.name):
            out[f.name] = list(v) if isinstance(v, tuple) else _json_number(v)
    return out


def _fault_counters(sitl: Any) -> dict[str, Any]:
    """The SITL's wire-fault pipe counts on its offboard link, per direction (None = no pipe)."""
    out: dict[str, Any] = {}
    for name, pipe in (("uplink", sitl.offboard.up), ("downlink", sitl.offboard.down)):
        out[name] = None if pipe is None else dataclasses.asdict(pipe.stats())
    return out


@dataclass
class SimResult:
    """What `run_sim` returns: the report, the trace it came from, the mission's zones and the
    limits for plotting, and the daemon's raw result."""

    report: SimReport
    trace: FlightTrace
    zones: tuple
    torque_limit_nm: tuple[float, float, float]
    thrust_max_n: float
    daemon_result: Any = None

    def plot(self, path: str | Path, title: str | None = None) -> Path:
        from offboard.evaluation.plots import PlotLimits, plot_flight

        r = self.report
        title = title or (
            f"{r['mission']}: {r['controller']} on {r['dynamics']}, seed {r['seed']}"
            f" - RMSE {r['rmse_m']:.3g} m"
            if r["rmse_m"] is not None
            else ""
        )
        return plot_flight(
            {r["controller"]: continuous_yaw(self.trace)},
            path,
            zones=self.zones,
            limits=PlotLimits(
                torque_limit_nm=self.torque_limit_nm, thrust_min_n=0.0, thrust_max_n=self.thrust_max_n
            ),
            title=title,
        )


def continuous_yaw(trace: FlightTrace) -> FlightTrace:
    """`trace` with its yaw setpoint unwrapped (no 2*pi jumps) and the measured yaw on the
    setpoint's branch (setpoint + the wrapped error), for plotting. A heading at 180 deg makes
    the wrapped Euler yaw of the setpoint flip between +180 and -180 deg from one sample to the
    next (18 flips in 0.25 s on the default mission's west leg), which a plot draws as chattering
    across the whole axis; the control loop itself works with wrapped yaw errors throughout."""
    if trace.euler_sp_rad.shape[0] == 0 or trace.euler_rad.shape[0] != trace.euler_sp_rad.shape[0]:
        return trace
    sp = np.array(trace.euler_sp_rad, dtype=float)
    meas = np.array(trace.euler_rad, dtype=float)
    sp[:, 2] = np.unwrap(sp[:, 2])
    meas[:, 2] = sp[:, 2] + np.mod(meas[:, 2] - sp[:, 2] + math.pi, 2.0 * math.pi) - math.pi
    return dataclasses.replace(trace, euler_rad=meas, euler_sp_rad=sp)


# ---------------------------------------------------------------------------------------------
# Controllers behind the daemon's Controller interface
# ---------------------------------------------------------------------------------------------


def _control_output(out) -> Any:
    """PositionOutput (control core) -> ControlOutput (interface), as PredictiveController does."""
    from offboard.control.interface import ControlOutput, Diagnostics
    from offboard.control.types import AttitudeTarget

    diag = Diagnostics(
        out.active,
        out.multipliers,
        out.thrust_limited,
        out.tilt_limited,
        out.tilt_relaxed,
        out.infeasible,
        out.zone_slack_m_s2,
        out.clearance_m,
        out.accel_demand_enu_m_s2,
        out.valid,
    )
    return ControlOutput(AttitudeTarget(out.q_enu_flu, out.thrust_norm), out.accel_enu_m_s2, diag)


class _StepController:
    """Adapter: an object with `step(state, ref) -> PositionOutput` as a `Controller`."""

    def __init__(self, inner: Any, zones: tuple) -> None:
        self.inner = inner
        self.zones = zones
        self.hover_thrust_norm = inner.position_params.hover_thrust_norm

    def reset(self) -> None:
        if hasattr(self.inner, "reset"):
            self.inner.reset()

    def update(self, state, ref):
        from offboard.control.interface import hover_output
        from offboard.geometry import min_clearance

        try:
            return _control_output(self.inner.step(state, ref))
        except Exception:
            try:
                clearance = min_clearance(self.zones, state.p_enu_m)
            except Exception:
                clearance = math.nan
            return hover_output(self.hover_thrust_norm, getattr(ref, "yaw_enu_rad", 0.0), False, clearance)


class Px4CascadeController:
    """The PX4-style position/velocity cascade (`offboard.control.baselines.px4`, PX4's default
    gains and limits) behind the Controller interface. It has no zone constraint (PX4's
    position controller has none); the time step is the telemetry time step (first step: the
    control period)."""

    def __init__(self, params: Any, zones: tuple = ()) -> None:
        from offboard.control.baselines.px4 import Px4PositionState

        self.params = params
        self.zones = zones
        self._state = Px4PositionState()
        self._t_prev: float | None = None

    def reset(self) -> None:
        from offboard.control.baselines.px4 import Px4PositionState

        self._state = Px4PositionState()
        self._t_prev = None

    def update(self, state, ref):
        from offboard.control.baselines.px4 import velocity_control, velocity_setpoint
        from offboard.control.interface import ControlOutput, Diagnostics, hover_output
        from offboard.geometry import min_clearance

        try:
            dt = CONTROL_PERIOD_S if self._t_prev is None else state.t_s - self._t_prev
            if not (0.0 < dt < 1.0):
                dt = CONTROL_PERIOD_S
            self._t_prev = state.t_s
            vel_sp = velocity_setpoint(state, ref, self.params)
            att, _thr, self._state = velocity_control(
                state, vel_sp, ref.a_enu_m_s2, ref.yaw_enu_rad, self.params, self._state, dt
            )
            clearance = min_clearance(self.zones, state.p_enu_m) if self.zones else math.inf
            # the acceleration setpoint PX4's PositionControl produced (the second return value
            # is the normalized thrust vector, not an acceleration)
            acc_sp = getattr(self._state, "acc_sp_enu", None)
            a = tuple(float(x) for x in acc_sp) if acc_sp is not None else (0.0, 0.0, 0.0)
            if not all(math.isfinite(x) for x in (*att.q_enu_flu, att.thrust_norm)):
                raise ValueError("non-finite PX4 cascade output")
            return ControlOutput(att, a, Diagnostics(clearance_m=clearance))
        except Exception:
            return hover_output(self.params.thr_hover, getattr(ref, "yaw_enu_rad", 0.0), False)


_SITL_OVERRIDES = ("rho_s",)


def _split_overrides(config: SimConfig) -> dict[str, dict[str, float]]:
    """Route each override to the parameter set that has a field of that name."""
    from offboard.control.baselines.linear_mpc import LinearMPCParams
    from offboard.control.baselines.px4 import Px4PositionParams
    from offboard.control.baselines.smpc import SMPCParams
    from offboard.control.position import PositionParams

    def names(cls) -> set[str]:
        return {f.name for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_")}

    sets = {"position": names(PositionParams), "sitl": set(_SITL_OVERRIDES)}
    if config.controller == "smpc":
        sets["smpc"] = names(SMPCParams)
    elif config.controller == "linear_mpc":
        sets["linear_mpc"] = names(LinearMPCParams)
    elif config.controller == "nmpc":
        from offboard.control.baselines.nmpc import NMPCParams

        sets["nmpc"] = names(NMPCParams) - {"solver"}
    elif config.controller == "pid":
        sets = {"pid": names(Px4PositionParams), "sitl": set(_SITL_OVERRIDES)}
    out: dict[str, dict[str, float]] = {k: {} for k in sets}
    for key, value in config.overrides.items():
        for group, known in sets.items():
            if key in known:
                out[group][key] = value
                break
        else:
            allowed = sorted(set().union(*sets.values()))
            raise ConfigError(
                f"--set {key}",
                f"not a parameter of the {config.controller} controller or the SITL",
                "known: " + ", ".join(allowed),
            )
    return out


def controller_params_for(config: SimConfig):
    """The predictive-law ControllerParams of the preset with the position overrides."""
    from offboard.control.params import PRESETS as CORE_PRESETS

    base = CORE_PRESETS[config.preset]
    pos_over = _split_overrides(config).get("position", {})
    if not pos_over:
        return base
    try:
        pos = dataclasses.replace(base.position, **pos_over)
    except ConfigError as exc:
        raise ConfigError(f"--set {exc.field}", exc.problem, exc.fix) from None
    return dataclasses.replace(base, position=pos, preset=f"{config.preset}+overrides")


def make_controller_factory(config: SimConfig, zones: tuple):
    """None for the predictive controller (the daemon builds it from the params and the
    autopilot's MPC_THR_HOVER / MPC_TILTMAX_AIR), else a factory(autopilot_values) -> Controller
    for the baselines (the same autopilot values applied to the shared constraint stage)."""
    if config.controller == "predictive":
        return None
    groups = _split_overrides(config)
    if config.controller == "pid":
        from offboard.control.baselines.px4 import Px4PositionParams

        def pid_factory(values: dict[str, float]):
            over = dict(groups.get("pid", {}))
            if "MPC_THR_HOVER" in values and "thr_hover" not in over:
                over["thr_hover"] = float(values["MPC_THR_HOVER"])
            if "MPC_TILTMAX_AIR" in values and "tilt_max_rad" not in over:
                over["tilt_max_rad"] = math.radians(float(values["MPC_TILTMAX_AIR"]))
            return Px4CascadeController(Px4PositionParams(**over), zones)

        return pid_factory

    from offboard.daemon.control import position_params_with_autopilot

    params = controller_params_for(
        dataclasses.replace(config, controller="predictive", overrides=dict(groups["position"].items()))
    )
    if config.controller == "smpc":
        from offboard.control.baselines.smpc import SMPCController, SMPCParams

        smpc_params = SMPCParams(period_s=CONTROL_PERIOD_S, **groups.get("smpc", {}))

        def smpc_factory(values: dict[str, float]):
            pos, _ = position_params_with_autopilot(params, values)
            return _StepController(SMPCController(smpc_params, pos, zones), zones)

        return smpc_factory

    if config.controller == "nmpc":
        return _nmpc_factory(config, params, groups.get("nmpc", {}), zones)

    from offboard.control.baselines.linear_mpc import LinearMPCController, LinearMPCParams

    mpc_params = LinearMPCParams(**groups.get("linear_mpc", {}))

    def mpc_factory(values: dict[str, float]):
        pos, _ = position_params_with_autopilot(params, values)
        mp = dataclasses.replace(mpc_params, tilt_max_rad=math.radians(pos.tilt_max_deg))
        return _StepController(LinearMPCController(mp, pos, zones), zones)

    return mpc_factory


def _nmpc_factory(config: SimConfig, params: Any, over: dict, zones: tuple):
    """The NMPC (offboard.control.baselines.nmpc): its model constants from the plant profile
    (px4-sih: the defaults, tau 0.13 s, 45 ms, drag 1/s; paper: the preset's lag and delay, no
    drag) unless --set; the law's thrust/tilt limits with the autopilot's values."""
    from offboard.control.baselines.nmpc import NMPCController, NMPCParams, require_casadi
    from offboard.daemon.control import position_params_with_autopilot

    require_casadi()  # a clear ConfigError before the SITL starts
    model: dict[str, float] = {}
    if config.plant_profile == "paper":
        model = {
            "lag_tau_s": params.position.lag_tau_s,
            "delay_s": params.position.delay_s,
            "drag_per_s": 0.0,
        }
    try:
        nmpc_params = NMPCParams(**{**model, **over})
    except ConfigError as exc:
        raise ConfigError(f"--set {exc.field}", exc.problem, exc.fix) from None

    def nmpc_factory(values: dict[str, float]):
        pos, _ = position_params_with_autopilot(params, values)
        return NMPCController(nmpc_params, pos, zones)

    return nmpc_factory


# ---------------------------------------------------------------------------------------------
# Mission and plant
# ---------------------------------------------------------------------------------------------


class _CutTrajectory:
    """A trajectory cut at `duration_s` (the reference then rests where it was)."""

    def __init__(self, inner: Any, duration_s: float) -> None:
        self._inner = inner
        self.duration_s = min(float(inner.duration_s), duration_s)
        self.start_enu_m = inner.sample(0.0).p_enu_m
        self.end_enu_m = inner.sample(self.duration_s).p_enu_m
        self.waypoint_count = getattr(inner, "waypoint_count", 1)

    def sample(self, t_s: float):
        from offboard.control.types import Reference

        if t_s <= self.duration_s:
            return self._inner.sample(t_s)
        r = self._inner.sample(self.duration_s)
        return Reference(r.p_enu_m, yaw_enu_rad=r.yaw_enu_rad)

    def waypoint_index(self, t_s: float) -> int:
        fn = getattr(self._inner, "waypoint_index", None)
        return int(fn(min(t_s, self.duration_s))) if fn else 1


def load_sim_mission(name_or_path: str, duration_s: float | None = None):
    """A bundled mission by name or a mission file, optionally cut to `duration_s`."""
    from offboard.mission import load_mission

    mission = load_mission(name_or_path)
    if duration_s is not None and duration_s < mission.trajectory.duration_s:
        mission = dataclasses.replace(mission, trajectory=_CutTrajectory(mission.trajectory, duration_s))
    return mission


class PlantRecorder:
    """Samples the SITL plant after every inner-loop step (what it applied, when armed):
    t_s, torque (FLU, N*m), measured Euler attitude, attitude setpoint (Euler), thrust (N).
    Uses the SITL's public views only: the `after_inner_step` hook, `torque_cmd`,
    `attitude_setpoint_q_enu_flu` and `thrust_setpoint_norm`."""

    def __init__(self, sim: Any, on_time: Callable[[float], None] | None = None) -> None:
        from offboard.frames import quat_to_euler_zyx

        q2e = quat_to_euler_zyx
        self.sim = sim
        self.rows: list[tuple] = []
        rows = self.rows
        thrust_max_n = sim.model.thrust_max_n

        def recorded(sim: Any) -> None:
            if sim.armed:
                rows.append(
                    (
                        sim.t_s,
                        *sim.torque_cmd,
                        *sim.state.euler_rad,
                        *q2e(sim.attitude_setpoint_q_enu_flu),
                        sim.thrust_setpoint_norm * thrust_max_n,
                    )
                )
            if on_time is not None:
                on_time(sim.t_s)

        sim.after_inner_step = recorded


def _sitl_config(config: SimConfig, remote_port: int, gcs_remote_port: int):
    from offboard.control.params import PRESETS as CORE_PRESETS
    from sitl import autopilot as ap
    from sitl.sensors import NO_NOISE, GyroNoiseParams
    from sitl.server import SitlConfig

    sitl_over = _split_overrides(config).get("sitl", {})
    rho = sitl_over.get("rho_s", CORE_PRESETS[config.preset].attitude.rho_s)
    from sitl.disturbances import WindParams
    from sitl.profiles import profile_defaults, sim_config

    profile = config.plant_profile
    model = None
    if config.mass_scale != 1.0:
        base = profile_defaults(profile).get("model") or ap.SimConfig().model
        model = dataclasses.replace(base, mass_kg=base.mass_kg * config.mass_scale)
    wind = (
        None
        if config.wind_enu_m_s is None
        else WindParams(mean_enu_m_s=tuple(float(v) for v in config.wind_enu_m_s))
    )
    # the paper's thrust/torque disturbances belong to the paper's plant only
    sim_cfg = sim_config(
        profile,
        dynamics=config.dynamics,
        attitude_controller=config.inner_controller,
        rho_s=float(rho),
        disturbances=config.disturbances if profile == "paper" else False,
        gyro=GyroNoiseParams() if config.disturbances else NO_NOISE,
        seed=int(config.seed),
        faults=config.faults,
        model=model,
        wind=wind,
    )
    return SitlConfig(
        sim=sim_cfg,
        offboard_port=0,
        offboard_remote_port=remote_port,
        gcs_port=0,
        gcs_remote_port=gcs_remote_port,
        signing_key=config.signing_key,
        clock="realtime" if config.realtime else "lockstep",
        lockstep_period_s=CONTROL_PERIOD_S,
    )


def _trace(records: list, plant: dict[str, np.ndarray], zones: tuple) -> tuple[FlightTrace, float]:
    """FlightTrace of the mission part of the flight (plan phase "mission"), times from its
    start; returns (trace, t0 in simulated time)."""
    from offboard.geometry import signed_distance

    recs = [r for r in records if r.plan == "mission"]
    if not recs:
        return FlightTrace(
            np.zeros(0),
            np.zeros((0, 3)),
            np.zeros((0, 3)),
            np.zeros((0, len(zones))),
            tuple(_zone_names(zones)),
        ), 0.0
    t0 = recs[0].t_s
    t_end = recs[-1].t_s
    t = np.array([r.t_s - t0 for r in recs])
    p = np.array([(r.p_e_m, r.p_n_m, r.p_u_m) for r in recs])
    pr = np.array([(r.ref_p_e_m, r.ref_p_n_m, r.ref_p_u_m) for r in recs])
    clear = np.array([[signed_distance(z, tuple(pi))[0] for z in zones] for pi in p]).reshape(
        len(recs), len(zones)
    )
    sel = (plant["t_s"] >= t0) & (plant["t_s"] <= t_end + CONTROL_PERIOD_S)
    steps = np.array([r.step_us for r in recs if math.isfinite(r.step_us)])
    lat = np.array([r.latency_us / 1000.0 for r in recs if math.isfinite(r.latency_us)])
    return FlightTrace(
        t_s=t,
        p_enu_m=p,
        p_ref_enu_m=pr,
        clearance_m=clear,
        zone_names=_zone_names(zones),
        t_plant_s=plant["t_s"][sel] - t0,
        torque_flu_nm=plant["torque_flu_nm"][sel],
        euler_rad=plant["euler_rad"][sel],
        euler_sp_rad=plant["euler_sp_rad"][sel],
        thrust_n=plant["thrust_n"][sel],
        controller_step_us=steps,
        latency_ms=lat,
    ), t0


def _zone_names(zones: tuple) -> tuple[str, ...]:
    return tuple(getattr(z, "name", "") or f"zone{i}" for i, z in enumerate(zones))


#: Streams of the SITL's offboard link that the daemon does not read (name -> message id). In a
#: lockstep sim they are switched off with SET_MESSAGE_INTERVAL(id, -1) ("disabled", which PX4
#: honours too) over the daemon's own link before the daemon starts: decoding them costs the
#: daemon ~90 us each in pymavlink, about half of its work per step. `trim_streams=False`
#: (`offboard sim --all-streams`) keeps PX4's full onboard stream set.
UNUSED_STREAMS: dict[str, int] = {
    "ATTITUDE": 30,
    "GLOBAL_POSITION_INT": 33,
    "ODOMETRY": 331,
    "ATTITUDE_TARGET": 83,
    "VFR_HUD": 74,
    "GPS_RAW_INT": 24,
}

#: Lockstep: when no setpoint has come for FREE_RUN_AFTER_S wall seconds (the client is not
#: streaming: boot, the autopilot's own landing after the mission), the plant runs on its own at
#: FREE_RUN_SPEED x real time instead of 1x. Bounded on purpose: an unbounded free run floods the
#: client with telemetry faster than it can decode it.
FREE_RUN_AFTER_S = 0.05
FREE_RUN_SPEED = 20.0
#: Lockstep: a client silent this long (wall s) in OFFBOARD has stopped; the plant then runs at
#: 1x real time so that the autopilot's offboard-loss failsafe can act.
STALLED_CLIENT_S = 2.0


def trim_streams(link: Any, sysid: int = 1, timeout_s: float = 2.0) -> tuple[tuple[str, ...], list]:
    """Disable UNUSED_STREAMS on the autopilot's link with SET_MESSAGE_INTERVAL(-1), waiting for
    each COMMAND_ACK on `link`. Returns (names acknowledged as ACCEPTED, the last HEARTBEAT
    received, as a one-element list, or empty) so that the caller can hand that heartbeat on to
    the daemon (see `ReplayLink`). Other messages received meanwhile are dropped."""
    from offboard.link.messages import command_long

    heartbeat: list = []
    deadline = link.now() + timeout_s
    while not heartbeat and link.now() < deadline:  # learn the autopilot's address
        for msg, t in link.poll(0.05):
            if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == sysid:
                heartbeat = [(msg, t)]
    if not heartbeat:
        return (), []
    link.set_target(sysid)
    done: list[str] = []
    for name, msgid in UNUSED_STREAMS.items():
        link.send(command_long(sysid, 1, 511, 0, (float(msgid), -1.0)))
        deadline = link.now() + timeout_s
        acked = False
        while not acked and link.now() < deadline:
            for msg, t in link.poll(0.05):
                kind = msg.get_type()
                if kind == "HEARTBEAT" and msg.get_srcSystem() == sysid:
                    heartbeat = [(msg, t)]
                elif kind == "COMMAND_ACK" and msg.command == 511 and not acked:
                    acked = True
                    if msg.result == 0:
                        done.append(name)
        if not acked:
            break
    return tuple(done), heartbeat


class ReplayLink:
    """A `Link` that first delivers `first` (messages already read from `link`, e.g. the
    autopilot's HEARTBEAT) and then everything `link` delivers; all else is `link`'s."""

    def __init__(self, link: Any, first: list) -> None:
        self._link = link
        self._first = list(first)

    def poll(self, timeout_s: float) -> list:
        if self._first:
            out, self._first = self._first, []
            return out
        return self._link.poll(timeout_s)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._link, name)


def serve_lockstep_fast(
    sitl: Any,
    should_stop: Callable[[], bool],
    extra_fds: tuple = (),
    on_extra: Callable[[], None] | None = None,
    on_tick: Callable[[float], None] | None = None,
    free_run_after_s: float = FREE_RUN_AFTER_S,
    free_run_speed: float = FREE_RUN_SPEED,
) -> None:
    """The SITL's lockstep loop with a faster free run: one control period per batch of
    SET_ATTITUDE_TARGET received on the offboard link (one per setpoint when the client keeps
    up, as `sitl`'s lockstep clock); when
    no setpoint has come for `free_run_after_s` wall seconds, the plant advances on its own at
    `free_run_speed` x real time (`sitl`'s own lockstep clock falls back to 1x), answering
    every datagram between periods. Uses the SITL's public `handle_datagram` / `step_period`."""
    import select as _select

    from sitl.autopilot import OFFBOARD

    socks = [link.sock for link in sitl.links]
    by_sock = {link.sock: link for link in sitl.links}
    fds = socks + list(extra_fds)
    period_wall = sitl.period_s / free_run_speed
    last_sp = time.monotonic()
    next_free: float | None = None
    period = sitl.period_s
    seen_setpoint = False
    was_offboard = False
    while not should_stop():
        now = time.monotonic()
        # Before the client's first setpoint: `sitl`'s own fallback (1x real time after 0.2 s),
        # so the hand-over to lockstep happens at the first state sample, deterministically.
        # After it, a silent client while the autopilot flies itself (not OFFBOARD: e.g.
        # AUTO.LAND after the mission) gets the fast free run after 50 ms; a client silent in
        # OFFBOARD for STALLED_CLIENT_S (it stopped: the failsafe must get to run) the 1x
        # fallback. A slow controller step (tens of ms) never advances the plant on its own.
        if sitl.sim.mode == OFFBOARD:
            was_offboard = True
        fast = seen_setpoint and was_offboard and sitl.sim.mode != OFFBOARD
        wait_s = free_run_after_s if fast else STALLED_CLIENT_S if seen_setpoint else 0.2
        if next_free is None and now - last_sp >= wait_s:
            period = period_wall if fast else sitl.period_s
            next_free = now
        if next_free is not None and now >= next_free:
            sitl.step_period()
            next_free += period
            if now - next_free > 10 * period:
                next_free = now + period
            if on_tick is not None:
                on_tick(sitl.sim.t_s)
            continue
        wait = (next_free - now) if next_free is not None else (last_sp + wait_s - now)
        try:
            ready, _, _ = _select.select(fds, [], [], max(min(wait, 0.05), 0.0))
        except (OSError, ValueError):
            break
        got = False
        for s in ready:
            link = by_sock.get(s)
            if link is None:
                if on_extra is not None:
                    on_extra()
                continue
            ticks = 0
            while True:
                try:
                    data, addr = s.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                if sitl.handle_datagram(link, data, addr) and link is sitl.offboard:
                    ticks += 1
            if ticks:
                # One period per read of the socket, however many setpoints were queued: with
                # the client answering every state sample one to one there is never more than
                # one; more means it is answering old samples (a backlog), and stepping once
                # lets it catch up instead of keeping that delay for the rest of the flight.
                sitl.step_period()
                got = True
        if got:
            seen_setpoint = True
            last_sp = time.monotonic()
            next_free = None
            if on_tick is not None:
                on_tick(sitl.sim.t_s)


def preboot(sitl: Any, daemon_port: int, sink_port: int) -> None:
    """Run the autopilot's boot (until arming is allowed, `boot_s`) with its offboard telemetry
    going to the sink, then point the offboard link at the daemon: the companion computer starts
    against a booted autopilot, so the arming is accepted at the first try and the whole flight
    is a function of the seed alone (no wall-clock retry in it)."""
    host = sitl.cfg.remote_host
    sitl.offboard.default_remote = (host, sink_port)
    while sitl.sim.t_s < sitl.sim.cfg.boot_s + 1e-9:
        sitl.step_period()
    sitl.offboard.default_remote = (host, daemon_port)


def _sitl_child(conn: Any, config: SimConfig, daemon_port: int, gcs_port: int) -> None:
    """Worker process: the SITL on loopback, lockstep (fast free run) or real time, recording the
    plant; reports ("ready", port), ("t", sim_t) now and then, and ("done", ...) at the end."""
    import threading

    from sitl.server import Sitl

    sitl = Sitl(_sitl_config(config, daemon_port, gcs_port))
    recorder = PlantRecorder(sitl.sim)
    sitl.start()
    if not config.realtime:
        preboot(sitl, daemon_port, gcs_port)
    conn.send(("ready", sitl.offboard_port))
    stop = {"flag": False}
    last = {"t": 0.0}

    def on_extra() -> None:
        while conn.poll():
            if conn.recv() == "stop":
                stop["flag"] = True

    def on_tick(t_s: float) -> None:
        now = time.monotonic()
        if now - last["t"] > 0.25:
            last["t"] = now
            conn.send(("t", t_s))

    try:
        if config.realtime:
            th = threading.Thread(target=sitl.serve_forever, daemon=True)
            th.start()
            while not stop["flag"]:
                if conn.poll(0.25):
                    on_extra()
                conn.send(("t", sitl.sim.t_s))
            sitl.stop()
        else:
            serve_lockstep_fast(sitl, lambda: stop["flag"], (conn.fileno(),), on_extra, on_tick)
            sitl.stop()
    finally:
        m = sitl.sim.model
        conn.send(
            (
                "done",
                np.array(recorder.rows, dtype=float).reshape(-1, 11),
                sitl.sim.t_s,
                tuple(m.torque_max_nm),
                m.thrust_max_n,
                dict(sitl.counters),
                _fault_counters(sitl),
            )
        )
        conn.close()


class _SitlProcess:
    """The SITL in a spawned worker process (its own core and GIL)."""

    def __init__(
        self, config: SimConfig, daemon_port: int, gcs_port: int, on_time: Callable[[float], None] | None
    ) -> None:
        import multiprocessing
        import threading

        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_sitl_child,
            args=(child, config, daemon_port, gcs_port),
            name="offboard-sim-sitl",
            daemon=True,
        )
        self.proc.start()
        child.close()
        if not self._conn.poll(60.0):
            self.proc.kill()
            raise RuntimeError("the SITL worker did not start within 60 s")
        _kind, self.port = self._conn.recv()
        self.done: tuple | None = None
        self._on_time = on_time
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        try:
            while True:
                msg = self._conn.recv()
                if msg[0] == "t":
                    if self._on_time is not None:
                        self._on_time(msg[1])
                elif msg[0] == "done":
                    self.done = msg
                    return
        except (EOFError, OSError):
            return

    def stop(self, timeout_s: float = 30.0) -> tuple:
        with contextlib.suppress(OSError, BrokenPipeError):
            self._conn.send("stop")
        self._reader.join(timeout_s)
        self.proc.join(timeout_s)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5.0)
        if self.done is None:
            raise RuntimeError(f"the SITL worker ended without its records (exit code {self.proc.exitcode})")
        return self.done


class _SitlThread:
    """The SITL in a thread of this process (shares the GIL with the daemon)."""

    def __init__(
        self, config: SimConfig, daemon_port: int, gcs_port: int, on_time: Callable[[float], None] | None
    ) -> None:
        import threading

        from sitl.server import Sitl

        self.sitl = Sitl(_sitl_config(config, daemon_port, gcs_port))
        self.recorder = PlantRecorder(self.sitl.sim, on_time)
        self.sitl.start()
        if not config.realtime:
            preboot(self.sitl, daemon_port, gcs_port)
        self.port = self.sitl.offboard_port
        self._stop = threading.Event()
        if config.realtime:
            self._thread = threading.Thread(target=self.sitl.serve_forever, daemon=True)
        else:
            self._thread = threading.Thread(
                target=serve_lockstep_fast, args=(self.sitl, self._stop.is_set), daemon=True
            )
        self._thread.start()

    def stop(self, timeout_s: float = 30.0) -> tuple:
        self._stop.set()
        self.sitl.stop()
        self._thread.join(timeout_s)
        m = self.sitl.sim.model
        rows = np.array(self.recorder.rows, dtype=float).reshape(-1, 11)
        return (
            "done",
            rows,
            self.sitl.sim.t_s,
            tuple(m.torque_max_nm),
            m.thrust_max_n,
            dict(self.sitl.counters),
            _fault_counters(self.sitl),
        )


def _plant_arrays(rows: np.ndarray) -> dict[str, np.ndarray]:
    return {
        "t_s": rows[:, 0],
        "torque_flu_nm": rows[:, 1:4],
        "euler_rad": rows[:, 4:7],
        "euler_sp_rad": rows[:, 7:10],
        "thrust_n": rows[:, 10],
    }


def run_sim(
    config: SimConfig,
    progress: ProgressBar | None = None,
    clock: Callable[[], float] = time.perf_counter,
    sitl_in: str = "auto",
    trim: bool = True,
) -> SimResult:
    """Fly `config.mission` with the bundled SITL and the daemon over loopback UDP.

    `sitl_in`: "thread" (the SITL server in a thread of this process), "process" (a spawned
    worker process with its own interpreter) or "auto" (default: thread in lockstep, process in
    real time). Measured on the default mission (2 cores, loaded): lockstep thread 13-21x real
    time (median ~19.6x), process 15-20x (median ~15.6x): the two ends alternate, so a second
    core buys nothing and the process costs a ~1 s interpreter start. In real time the thread
    starves the SITL's wall-clock loop (a 28 s flight took 58 s), the process keeps 0.98x.
    `trim`: switch off the offboard-link streams the daemon does not read (see UNUSED_STREAMS)."""
    from offboard.daemon.core import DaemonOptions
    from offboard.daemon.runner import run_mission
    from offboard.daemon.supervisor import SupervisorConfig
    from offboard.link.address import parse_connection
    from offboard.link.protocol import ProtocolConfig
    from offboard.link.signing import secure_transport
    from offboard.link.transport import MavlinkTransport

    if sitl_in == "auto":
        sitl_in = "process" if config.realtime else "thread"
    if sitl_in not in ("process", "thread"):
        raise ConfigError("--sitl-in", f"unknown {sitl_in!r}", "choose auto, process or thread")
    mission = load_sim_mission(config.mission, config.duration_s)
    zones = tuple(mission.zones)
    factory = make_controller_factory(config, zones)
    params = controller_params_for(config) if config.controller == "predictive" else None
    log_dir = Path(config.log_dir) if config.log_dir is not None else None
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
    # In lockstep a wall-clock second is many simulated seconds: retry a refused arm sooner, and
    # switch off the daemon's wall-clock setpoint watchdog: every resend would be one more
    # plant period, at a moment set by the machine's load (a 50 ms stall), not by the flight,
    # and the run would no longer be a function of the seed. (The plant cannot lose the stream
    # in lockstep: it does not advance without setpoints.)
    protocol = (
        ProtocolConfig() if config.realtime else ProtocolConfig(rejected_retry_s=0.1, watchdog_period_s=1e9)
    )
    # Likewise the supervisor's wall-clock link checks: in lockstep the telemetry cannot stop
    # unless the daemon itself stalls (a loaded machine, a slow first controller step), so they
    # are relaxed to 10 s / 30 s; a hung SITL is still caught by `timeout_s`.
    supervisor = (
        SupervisorConfig()
        if config.realtime
        else SupervisorConfig(telemetry_timeout_s=10.0, heartbeat_timeout_s=30.0)
    )
    options = DaemonOptions(
        arm=True,
        keep_records=True,
        log_dir=log_dir,
        status_line=False,
        max_wall_s=config.timeout_s,
        heartbeat_timeout_s=30.0,
        protocol=protocol,
        supervisor=supervisor,
    )
    expected = 3.0 + 15.0 + float(mission.trajectory.duration_s)
    on_time = None
    if progress is not None:
        progress.total = expected
        on_time = lambda t: progress.update(min(t, expected))  # noqa: E731
    t_wall0 = clock()
    link_kw = dict(
        source_system=options.source_system,
        source_component=options.source_component,
        tlog_path=(log_dir / "flight.tlog") if log_dir else None,
    )
    spec = parse_connection("udpin://127.0.0.1:0")
    # with a key: sign everything, accept only validly signed frames (as `offboard run`)
    link = (
        secure_transport(spec, config.signing_key, **link_kw)
        if config.signing_key is not None
        else MavlinkTransport(spec, **link_kw)
    )
    # The ground-station link's telemetry goes to a sink socket nobody reads (its datagrams are
    # dropped when the buffer is full): only the offboard link reaches the daemon.
    import socket as _socket

    sink = _socket.socket(_socket.AF_INET, _socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    server = None
    done = None
    try:
        daemon_port = link.local_address[1]
        server = (_SitlProcess if sitl_in == "process" else _SitlThread)(
            config, daemon_port, sink.getsockname()[1], on_time
        )
        daemon_link: Any = link
        if trim and not config.realtime:
            _trimmed, first = trim_streams(link)
            daemon_link = ReplayLink(link, first)
        result = run_mission(
            daemon_link, mission, None, options, controller_params=params, controller_factory=factory
        )
    finally:
        if server is not None:
            done = server.stop()
        link.close()
        sink.close()
    wall = clock() - t_wall0
    _, rows, sim_time_s, torque_max, thrust_max, sitl_counters, fault_counters = done
    trace, _ = _trace(list(result.records), _plant_arrays(rows), zones)
    reason = result.exit_reason.value + (f": {result.detail}" if result.detail else "")
    base = build_report(
        trace,
        completed=result.completed,
        exit_reason=reason,
        mission=mission.name,
        controller=config.label,
        dynamics=config.dynamics,
        seed=config.seed,
        wall_time_s=wall,
        sim_time_s=float(sim_time_s),
        profile=config.plant_profile,
    )
    extra: dict[str, Any] = {"faults": None, "signing": None, "solver": None}
    if config.controller == "nmpc":
        extra["solver"] = nmpc_solver_counts(result.records)
    if config.faults is not None:
        extra["faults"] = {"config": faults_config_dict(config.faults), "counters": fault_counters}
    if config.signing_key is not None:
        ver = getattr(link, "verifier", None)
        extra["signing"] = {
            "sitl_rejected": {k: v for k, v in sitl_counters.items() if ": signing: " in k},
            "daemon_rejected": dict(ver.counters) if ver is not None else {},
            "daemon_accepted": int(ver.accepted) if ver is not None else 0,
        }
    report = SimReport(values=base.values, extra=extra)
    return SimResult(
        report=report,
        trace=trace,
        zones=zones,
        torque_limit_nm=tuple(torque_max),
        thrust_max_n=float(thrust_max),
        daemon_result=result,
    )
