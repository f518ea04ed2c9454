"""One suite run on the real PX4: a fresh PX4 SITL (SIH), the daemon over its offboard link,
the SIH ground truth over its ground-station link, and the report.

`fly_px4(spec, build_dir)` takes the same `RunSpec` as a bundled-SITL run (mission, controller,
preset, overrides) and returns a report dict with the same keys (`offboard.evaluation.report`;
errors against PX4's estimate, LOCAL_POSITION_NED, which is what the daemon flies on), plus the
ground-truth keys of `offboard.evaluation.ground_truth.truth_metrics` (`*_truth_m`), `px4`
(the build, the instance, PX4's working directory) and `source: "px4-sitl"`. It runs in real time:
one PX4 process per run, started in a fresh working directory, stopped after the flight.

Controllers: every `offboard sim` controller flies through the daemon as in `offboard run`
(SET_ATTITUDE_TARGET at the telemetry rate), and `px4` ("PX4 (own controller)") streams the
reference as SET_POSITION_TARGET_LOCAL_NED at 50 Hz (`DaemonOptions.setpoint = "position"`).
The torque keys are null (PX4's mixer output is not on the wire).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from offboard.daemon.core import DaemonOptions
from offboard.daemon.runner import run_mission
from offboard.errors import ConfigError
from offboard.evaluation.campaign import RunSpec
from offboard.evaluation.controllers import controller_params_for, make_controller_factory
from offboard.evaluation.ground_truth import GroundTruthRecorder, truth_metrics, truth_trace
from offboard.evaluation.px4_sitl import Px4Sitl
from offboard.evaluation.report import build_report
from offboard.evaluation.sim_config import SimConfig, load_sim_mission
from offboard.evaluation.sim_report import _plant_arrays, _trace
from offboard.link.address import parse_connection
from offboard.link.transport import MavlinkTransport

#: the controller that is PX4 itself (position setpoints), beside `offboard sim`'s
PX4_OWN = "px4"


def _sim_config(spec: RunSpec) -> SimConfig:
    if spec.controller == PX4_OWN:
        return SimConfig(mission=spec.mission, preset=spec.preset, realtime=True)
    return SimConfig(
        mission=spec.mission,
        controller=spec.controller,
        preset=spec.preset,
        overrides=dict(spec.overrides),
        duration_s=spec.duration_s,
        realtime=True,
    )


def fly_px4(
    spec: RunSpec,
    build_dir: str | Path,
    instance: int = 0,
    log_dir: str | Path | None = None,
    timeout_s: float = 300.0,
) -> dict[str, Any]:
    """Fly `spec` on a freshly started PX4 SITL from `build_dir` (see the module docstring)."""
    if spec.faults:
        raise ConfigError("--fault", "faults are injected by the bundled SITL", "drop them for --px4-sitl")
    config = _sim_config(spec)
    mission = load_sim_mission(spec.mission, spec.duration_s)
    zones = tuple(mission.zones)
    position_mode = spec.controller == PX4_OWN
    factory = None if position_mode else make_controller_factory(config, zones)
    params = controller_params_for(config) if spec.controller in ("predictive", PX4_OWN) else None
    log_path = Path(log_dir) if log_dir is not None else None
    options = DaemonOptions(
        arm=True,
        keep_records=True,
        log_dir=log_path,
        status_line=False,
        max_wall_s=timeout_s,
        heartbeat_timeout_s=30.0,
        setpoint="position" if position_mode else "attitude",
    )
    t_wall0 = time.perf_counter()
    px4 = Px4Sitl(build_dir, instance, workdir=(log_path / "px4") if log_path is not None else None)
    px4.start()
    gcs = None
    recorder = None
    try:
        gcs = MavlinkTransport(parse_connection(px4.ports.gcs_url), source_system=250, source_component=190)
        recorder = GroundTruthRecorder(gcs, px4.ports.sysid).start()
        result = run_mission(
            px4.ports.offboard_url,
            mission,
            None,
            options,
            controller_params=params,
            controller_factory=factory,
        )
    finally:
        samples = recorder.stop() if recorder is not None else None
        if gcs is not None:
            gcs.close()
        px4.stop()
    wall_s = time.perf_counter() - t_wall0
    records = list(result.records)
    # the bundled sim's trace of the mission records; no plant records (PX4's mixer output is
    # not on the wire)
    trace, t0 = _trace(records, _plant_arrays(np.zeros((0, 11))), zones)
    t_mission, p_ref = trace.t_s + t0, trace.p_ref_enu_m
    reason = result.exit_reason.value + (f": {result.detail}" if result.detail else "")
    label = "PX4 (own controller)" if position_mode else config.label
    report = build_report(
        trace,
        completed=result.completed,
        exit_reason=reason,
        mission=mission.name,
        controller=label,
        dynamics="px4-sih",
        seed=None,
        wall_time_s=wall_s,
        profile=None,
    ).values
    out: dict[str, Any] = dict(report)
    takeoff = next((r.t_s for r in records if r.plan == "takeoff"), None)
    truth = truth_trace(samples, takeoff) if samples is not None else None
    out.update(truth_metrics(truth, t_mission, p_ref, trace.p_enu_m, zones))
    out["source"] = "px4-sitl"
    out["preset"] = spec.preset
    out["overrides"] = dict(spec.overrides)
    out["infeasible_steps"] = int(sum(1 for r in records if r.infeasible))
    out["px4"] = {
        "build_dir": str(px4.build_dir),
        "instance": instance,
        "workdir": str(px4.workdir),
        "truth_samples": 0 if samples is None else len(samples.truth),
        "truth_error": None if recorder is None or recorder.error is None else repr(recorder.error),
    }
    if log_path is None:
        px4.remove_workdir()
    return out
