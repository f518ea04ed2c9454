"""`offboard run --controller`: which position controller the daemon flies with.

`predictive` (default): the paper's law from the run config's [controller] table, with the
autopilot's MPC_THR_HOVER / MPC_TILTMAX_AIR (`offboard.daemon.control`). `nmpc`: the nonlinear
MPC baseline (`offboard.control.baselines.nmpc`, extra `nmpc`) with the same thrust/tilt limits
and zone margin, its model constants at their defaults (PX4 SIH: attitude lag 0.13 s, 45 ms dead
time, drag 1/s). It runs in the daemon's loop at whatever rate it sustains: one solve per
telemetry sample, so the achieved control rate is what `control_rate_line` prints after the
flight (ask for a lower --telemetry-rate-hz when the solver cannot keep up). `px4`: no law of
this project: the daemon streams the mission's reference as SET_POSITION_TARGET_LOCAL_NED
(position, velocity and acceleration feed-forward, yaw) at 50 Hz and PX4's own position
controller flies it (`DaemonOptions.setpoint = "position"`): the baseline a PX4 user has.
"""

from __future__ import annotations

import math
from typing import Any

from offboard.daemon.control import position_params_with_autopilot
from offboard.errors import ConfigError

RUN_CONTROLLERS = ("predictive", "nmpc", "px4")


def run_controller_factory(name: str, controller_params: Any, zones: tuple):
    """None for the predictive law (the daemon builds it), else factory(autopilot values)."""
    if name in ("predictive", "px4"):  # px4: no controller here (position setpoints)
        return None
    if name != "nmpc":
        raise ConfigError(
            "--controller", f"unknown controller {name!r}", "choose from " + ", ".join(RUN_CONTROLLERS)
        )
    # the predictive default must not import the NMPC baseline: it needs casadi and SciPy,
    # optional dependencies (extra `nmpc`)
    from offboard.control.baselines.nmpc import NMPCController, NMPCParams, require_casadi

    require_casadi()
    params = NMPCParams()

    def factory(values: dict[str, float]):
        pos, _ = position_params_with_autopilot(controller_params, values)
        return NMPCController(params, pos, tuple(zones))

    return factory


def control_rate_line(result: Any, telemetry_rate_hz: float) -> str:
    """'controller step p50/p99, the rate it sustains, the rate achieved in flight'."""
    st = result.controller_step
    if not st.n:
        return "controller: no control steps"
    sustain = 1e6 / st.p50_us if st.p50_us > 0 else math.inf
    line = f"controller step p50 {st.p50_us:.0f} us p99 {st.p99_us:.0f} us (sustains ~{sustain:.0f} Hz)"
    if result.flight_time_s > 0 and result.setpoints_sent:
        achieved = min(st.n, result.setpoints_sent) / result.flight_time_s
        line += (
            f", achieved {achieved:.0f} Hz over the {result.flight_time_s:.1f} s flight "
            f"(telemetry asked at {telemetry_rate_hz:g} Hz)"
        )
    return line
