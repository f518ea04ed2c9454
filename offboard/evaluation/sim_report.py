"""What one `offboard sim` run gives back: the `SimReport` (the report's keys, then ``faults``,
``signing``, ``solver``), the `SimResult` with the trace it came from, and the pieces that build
them: the mission part of the daemon's records joined with the plant's records on simulated time
(`_trace`), the NMPC solver counts, the fault settings and counters as JSON."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from offboard.evaluation import plots
from offboard.evaluation.report import FlightTrace, Report
from offboard.evaluation.sim_config import CONTROL_PERIOD_S
from offboard.geometry import signed_distance
from sitl.faults import FaultConfig, LinkFaults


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
        r = self.report
        title = title or (
            f"{r['mission']}: {r['controller']} on {r['dynamics']}, seed {r['seed']}"
            f" - RMSE {r['rmse_m']:.3g} m"
            if r["rmse_m"] is not None
            else ""
        )
        return plots.plot_flight(
            {r["controller"]: continuous_yaw(self.trace)},
            path,
            zones=self.zones,
            limits=plots.PlotLimits(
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


def _trace(records: list, plant: dict[str, np.ndarray], zones: tuple) -> tuple[FlightTrace, float]:
    """FlightTrace of the mission part of the flight (plan phase "mission"), times from its
    start; returns (trace, t0 in simulated time)."""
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


def _plant_arrays(rows: np.ndarray) -> dict[str, np.ndarray]:
    return {
        "t_s": rows[:, 0],
        "torque_flu_nm": rows[:, 1:4],
        "euler_rad": rows[:, 4:7],
        "euler_sp_rad": rows[:, 7:10],
        "thrust_n": rows[:, 10],
    }
