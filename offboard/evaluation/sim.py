"""`offboard sim`: the whole loop over a real wire, in one call.

`run_sim(SimConfig(...))` starts the bundled SITL (a PX4-compatible MAVLink endpoint on loopback
UDP, free ports) and the offboard daemon (a second MAVLink endpoint), lets the daemon fly the
mission against the SITL in lockstep (or real time), and returns a `SimResult`: the report
(`offboard.evaluation.report`), the per-sample trace it was computed from, and what `plot()` needs.

The two endpoints talk only MAVLink over UDP, exactly as `sitl` and `offboard run` would as two
separate programs (the SITL server runs in a thread of this process in lockstep, in a worker
process in real time), and the SITL serves with its own clock (`Sitl.serve_forever`, the one
lockstep loop, `sitl.clock`). Evaluation data comes from both ends: the daemon's per-step records
(state, reference, controller step time, latency) and the SITL's plant records (applied torque,
attitude, attitude setpoint, thrust), joined on simulated time.

What the sim adds to running the two programs, each for a stated reason (see the README's
"Evaluation" section): the autopilot boots before the daemon starts (`preboot`); in lockstep
the daemon's wall-clock setpoint watchdog is off and its wall-clock link checks are relaxed; the
offboard-link streams the daemon does not read are switched off over its own link
(`trim_streams`); the SITL's lockstep clock runs with `sitl.clock.SIM_FREE_RUN` (one period per
read of its socket, no backlog; free at 50x only after the daemon has left OFFBOARD).

Split by job: `sim_config` (SimConfig, the mission as flown), `controllers` (the controllers
behind the daemon's interface), `sitl_host` (the SITL hosted in a thread or a process, plant
recording, boot, stream trimming), `sim_report` (SimReport, SimResult, the trace), `progress`
(the progress bar). This module sets up, flies and reports (`run_sim`), and re-exports the names
the other modules and the tests import from `offboard.evaluation.sim`.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from offboard.daemon.core import DaemonOptions
from offboard.daemon.runner import run_mission
from offboard.daemon.supervisor import SupervisorConfig
from offboard.errors import ConfigError
from offboard.evaluation.controllers import (
    Px4CascadeController,
    controller_params_for,
    make_controller_factory,
)
from offboard.evaluation.progress import ProgressBar
from offboard.evaluation.report import build_report
from offboard.evaluation.sim_config import (
    CONTROL_PERIOD_S,
    CONTROLLERS,
    DYNAMICS,
    PRESETS,
    SimConfig,
    load_sim_mission,
)
from offboard.evaluation.sim_report import (
    SIM_REPORT_KEYS,
    SimReport,
    SimResult,
    _plant_arrays,
    _trace,
    continuous_yaw,
    faults_config_dict,
    nmpc_solver_counts,
)
from offboard.evaluation.sitl_host import (
    UNUSED_STREAMS,
    PlantRecorder,
    ReplayLink,
    _SitlProcess,
    _SitlThread,
    preboot,
    trim_streams,
)
from offboard.link.address import parse_connection
from offboard.link.protocol import ProtocolConfig
from offboard.link.signing import secure_transport
from offboard.link.transport import MavlinkTransport
from sitl.affinity import one_cpu

__all__ = [
    "CONTROLLERS",
    "CONTROL_PERIOD_S",
    "DYNAMICS",
    "PRESETS",
    "SIM_REPORT_KEYS",
    "UNUSED_STREAMS",
    "PlantRecorder",
    "ProgressBar",
    "Px4CascadeController",
    "ReplayLink",
    "SimConfig",
    "SimReport",
    "SimResult",
    "continuous_yaw",
    "controller_params_for",
    "faults_config_dict",
    "load_sim_mission",
    "make_controller_factory",
    "nmpc_solver_counts",
    "preboot",
    "run_sim",
    "trim_streams",
]


@dataclass
class _Setup:
    """Everything `run_sim` prepares before the flight."""

    mission: Any
    zones: tuple
    factory: Any
    params: Any
    log_dir: Path | None
    options: DaemonOptions
    expected_s: float


def _daemon_options(config: SimConfig, log_dir: Path | None) -> DaemonOptions:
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
    return DaemonOptions(
        arm=True,
        keep_records=True,
        log_dir=log_dir,
        status_line=False,
        max_wall_s=config.timeout_s,
        heartbeat_timeout_s=30.0,
        protocol=protocol,
        supervisor=supervisor,
    )


def _set_up(config: SimConfig) -> _Setup:
    """The mission, the controller and the daemon's options (nothing started yet)."""
    mission = load_sim_mission(config.mission, config.duration_s)
    zones = tuple(mission.zones)
    log_dir = Path(config.log_dir) if config.log_dir is not None else None
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
    return _Setup(
        mission=mission,
        zones=zones,
        factory=make_controller_factory(config, zones),
        params=controller_params_for(config) if config.controller == "predictive" else None,
        log_dir=log_dir,
        options=_daemon_options(config, log_dir),
        # boot, take-off and landing allowance around the mission (the progress bar's total)
        expected_s=3.0 + 15.0 + float(mission.trajectory.duration_s),
    )


def _fly(
    config: SimConfig,
    setup: _Setup,
    sitl_in: str,
    trim: bool,
    on_time: Callable[[float], None] | None,
) -> tuple[Any, tuple, Any]:
    """Start the SITL and the daemon's link, fly the mission, stop both; returns (the daemon's
    result, the SITL's "done" tuple, the daemon's link)."""
    options = setup.options
    log_dir = setup.log_dir
    link_kw: dict[str, Any] = dict(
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
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    server = None
    done = None
    try:
        bound = link.local_address
        assert bound is not None, "a udpin link is bound when opened"
        daemon_port = bound[1]
        server = (_SitlProcess if sitl_in == "process" else _SitlThread)(
            config, daemon_port, sink.getsockname()[1], on_time
        )
        daemon_link: Any = link
        if trim and not config.realtime:
            _trimmed, first = trim_streams(link)
            daemon_link = ReplayLink(link, first)
        result = run_mission(
            daemon_link,
            setup.mission,
            None,
            options,
            controller_params=setup.params,
            controller_factory=setup.factory,
        )
    finally:
        if server is not None:
            done = server.stop()
        link.close()
        sink.close()
    return result, done, link


def _report(
    config: SimConfig, setup: _Setup, result: Any, done: tuple, link: Any, wall_s: float
) -> SimResult:
    """The report of the flight: the daemon's records joined with the plant's."""
    _, rows, sim_time_s, torque_max, thrust_max, sitl_counters, fault_counters = done
    trace, _ = _trace(list(result.records), _plant_arrays(rows), setup.zones)
    reason = result.exit_reason.value + (f": {result.detail}" if result.detail else "")
    base = build_report(
        trace,
        completed=result.completed,
        exit_reason=reason,
        mission=setup.mission.name,
        controller=config.label,
        dynamics=config.dynamics,
        seed=config.seed,
        wall_time_s=wall_s,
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
    return SimResult(
        report=SimReport(values=base.values, extra=extra),
        trace=trace,
        zones=setup.zones,
        torque_limit_nm=tuple(torque_max),
        thrust_max_n=float(thrust_max),
        daemon_result=result,
    )


def run_sim(
    config: SimConfig,
    progress: ProgressBar | None = None,
    clock: Callable[[], float] = time.perf_counter,
    sitl_in: str = "auto",
    trim: bool = True,
    pin_cpu: bool = True,
) -> SimResult:
    """Fly `config.mission` with the bundled SITL and the daemon over loopback UDP.

    `sitl_in`: "thread" (the SITL server in a thread of this process), "process" (a spawned
    worker process with its own interpreter) or "auto" (default: thread in lockstep, process in
    real time). Measured on the default mission (2 cores, loaded): lockstep thread 13-21x real
    time (median ~19.6x), process 15-20x (median ~15.6x): the two ends alternate, so a second
    core buys nothing and the process costs a ~1 s interpreter start. In real time the thread
    starves the SITL's wall-clock loop (a 28 s flight took 58 s), the process keeps 0.98x.
    `trim`: switch off the offboard-link streams the daemon does not read (see UNUSED_STREAMS).
    `pin_cpu`: in lockstep, the SITL and the daemon on one CPU for the run (`sitl.affinity`: they
    take turns, and a hand-off between CPUs costs a wake-up); the calling thread's CPUs are
    restored afterwards. Real time is never pinned (the SITL keeps its own clock)."""
    if sitl_in == "auto":
        sitl_in = "process" if config.realtime else "thread"
    if sitl_in not in ("process", "thread"):
        raise ConfigError("--sitl-in", f"unknown {sitl_in!r}", "choose auto, process or thread")
    setup = _set_up(config)
    on_time = None
    if progress is not None:
        progress.total = setup.expected_s

        def on_time(t: float) -> None:
            progress.update(min(t, setup.expected_s))

    t_wall0 = clock()
    with one_cpu(pin_cpu and not config.realtime):
        result, done, link = _fly(config, setup, sitl_in, trim, on_time)
    return _report(config, setup, result, done, link, clock() - t_wall0)
