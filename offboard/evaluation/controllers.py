"""The controllers `offboard sim` can fly, behind the daemon's `Controller` interface: the
predictive law (built by the daemon itself from `controller_params_for`), the PX4-style cascade
(`Px4CascadeController`) and the baselines (SMPC, linear MPC, NMPC) through
`make_controller_factory`, with `--set` overrides routed to the parameter set that has a field of
that name (`_split_overrides`; `rho_s` goes to the SITL's inner loop)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from offboard.control.baselines.linear_mpc import LinearMPCController, LinearMPCParams
from offboard.control.baselines.nmpc import NMPCController, NMPCParams, require_casadi
from offboard.control.baselines.px4 import (
    Px4PositionParams,
    Px4PositionState,
    velocity_control,
    velocity_setpoint,
)
from offboard.control.baselines.smpc import SMPCController, SMPCParams
from offboard.control.interface import (
    ControlOutput,
    Diagnostics,
    control_output,
    hover_output,
    invalid_output,
)
from offboard.control.params import PRESETS as CORE_PRESETS
from offboard.control.position import PositionParams
from offboard.daemon.control import position_params_with_autopilot
from offboard.errors import ConfigError
from offboard.evaluation.sim_config import CONTROL_PERIOD_S, SimConfig
from offboard.geometry import min_clearance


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
        try:
            return control_output(self.inner.step(state, ref))
        except Exception:
            return invalid_output(self.hover_thrust_norm, self.zones, state, ref)


class Px4CascadeController:
    """The PX4-style position/velocity cascade (`offboard.control.baselines.px4`, PX4's default
    gains and limits) behind the Controller interface. It has no zone constraint (PX4's
    position controller has none); the time step is the telemetry time step (first step: the
    control period)."""

    def __init__(self, params: Any, zones: tuple = ()) -> None:
        self.params = params
        self.zones = zones
        self._state = Px4PositionState()
        self._t_prev: float | None = None

    def reset(self) -> None:
        self._state = Px4PositionState()
        self._t_prev = None

    def update(self, state, ref):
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


def _split_overrides(config: SimConfig) -> dict[str, dict[str, Any]]:
    """Route each override to the parameter set that has a field of that name."""

    def names(cls) -> set[str]:
        return {f.name for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_")}

    sets = {"position": names(PositionParams), "sitl": set(_SITL_OVERRIDES)}
    if config.controller == "smpc":
        sets["smpc"] = names(SMPCParams)
    elif config.controller == "linear_mpc":
        sets["linear_mpc"] = names(LinearMPCParams)
    elif config.controller == "nmpc":
        sets["nmpc"] = names(NMPCParams) - {"solver"}
    elif config.controller == "pid":
        sets = {"pid": names(Px4PositionParams), "sitl": set(_SITL_OVERRIDES)}
    # values are floats; Any so that they can be passed as keyword arguments of the parameter
    # dataclasses (whose other fields have other types)
    out: dict[str, dict[str, Any]] = {k: {} for k in sets}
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
    base = CORE_PRESETS[config.preset_name]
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

        def pid_factory(values: dict[str, float]):
            over = dict(groups.get("pid", {}))
            if "MPC_THR_HOVER" in values and "thr_hover" not in over:
                over["thr_hover"] = float(values["MPC_THR_HOVER"])
            if "MPC_TILTMAX_AIR" in values and "tilt_max_rad" not in over:
                over["tilt_max_rad"] = math.radians(float(values["MPC_TILTMAX_AIR"]))
            return Px4CascadeController(Px4PositionParams(**over), zones)

        return pid_factory

    params = controller_params_for(
        dataclasses.replace(config, controller="predictive", overrides=dict(groups["position"].items()))
    )
    if config.controller == "smpc":
        smpc_params = SMPCParams(period_s=CONTROL_PERIOD_S, **groups.get("smpc", {}))

        def smpc_factory(values: dict[str, float]):
            pos, _ = position_params_with_autopilot(params, values)
            return _StepController(SMPCController(smpc_params, pos, zones), zones)

        return smpc_factory

    if config.controller == "nmpc":
        return _nmpc_factory(config, params, groups.get("nmpc", {}), zones)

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
