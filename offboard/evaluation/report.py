"""Closed-loop metrics and the report JSON of `offboard sim`, computed from per-sample arrays.

Pure: numpy in, plain Python numbers out. No clocks, no sockets; the caller records the samples.

Definitions (every key of `Report.to_dict()`; SI units):

* Position error per outer-loop sample i: ``e_i = ||p_i - p_ref_i||`` (3-D Euclidean, metres),
  with ``p_ref_i`` the reference the controller was asked to track at that sample's time.
  Samples are taken at the (fixed) control rate, so a plain mean over samples is a time mean.
* ``mse_m2`` = mean(e_i^2); ``rmse_m`` = sqrt(mse_m2) (as in the paper, RMSE = sqrt(MSE));
  ``mae_m`` = mean(e_i) (mean of the 3-D Euclidean error); ``max_error_m`` = max(e_i).
* ``mae_axis_m`` = [mean|e_x|, mean|e_y|, mean|e_z|] and ``mae_axis_mean_m`` = their mean: the
  per-axis mean absolute error. The paper does not say how its MAE is computed; its MAE is 8x
  below its RMSE, which a Euclidean MAE can only reach with a very heavy-tailed error (the
  Euclidean MAE is always <= RMSE, and the per-axis one is further below it by up to sqrt(3)).
  We keep both: ``mae_m`` is the 3-D Euclidean one the issue asks for; ``mae_axis_mean_m`` is
  the closest reading of the paper's column.
* ``rmse_ss_m``: the RMSE over samples with ``t_s >= t0 + ss_start_s`` (default 5 s after the
  first sample), so start-up transients do not hide steady-state quality. ``null`` if the run
  is shorter than that.
* ``min_clearance_m``: the smallest signed distance from the vehicle to any no-fly-zone surface
  over the run (negative = inside); ``min_clearance_per_zone_m`` per zone; ``null`` with no zones.
* ``zone_violation_s``: time spent inside any zone, zero-order hold: sample i counts for
  ``t_{i+1} - t_i`` when its clearance to some zone is < 0 (the last sample counts for the
  median sample interval).
* ``max_abs_torque_nm``: [max|tau_x|, max|tau_y|, max|tau_z|] of the torque the plant applied
  (the inner loop's output, FLU body axes, N*m), over the inner-loop samples.
* ``control_effort``: per-axis RMS of that torque, [rms tau_x, rms tau_y, rms tau_z] in N*m
  (``control_effort_unit`` says so). The paper's Table 1 gives [0.44, 0.43, 0.49] with a torque
  limit of 0.2 N*m, so its number cannot be an RMS or a mean of the torque; it does not define
  it. Ours is comparable between our controllers, not with the paper's absolute values.
* ``controller_step_us``: {median, p99} of the offboard controller's compute time per step, us.
* ``latency_ms``: {median, p99} telemetry-received -> setpoint-sent latency, ms.
* ``sim_time_s`` (simulated seconds flown: from the SITL's start to the disarm, or to the
  daemon's handing over to Hold, or its last setpoint; a function of the seed in lockstep),
  ``wall_time_s``, ``realtime_factor`` = sim_time_s / wall_time_s.
* ``completed``, ``exit_reason``, ``controller``, ``dynamics``, ``seed``, ``mission``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: Keys every report has, in the order the JSON lists them.
REPORT_KEYS: tuple[str, ...] = (
    "completed",
    "exit_reason",
    "mission",
    "controller",
    "dynamics",
    "profile",
    "seed",
    "sim_time_s",
    "wall_time_s",
    "realtime_factor",
    "rmse_m",
    "mse_m2",
    "mae_m",
    "mae_axis_m",
    "mae_axis_mean_m",
    "max_error_m",
    "rmse_ss_m",
    "min_clearance_m",
    "min_clearance_per_zone_m",
    "zone_violation_s",
    "max_abs_torque_nm",
    "control_effort",
    "control_effort_unit",
    "controller_step_us",
    "latency_ms",
    "samples",
)

CONTROL_EFFORT_UNIT = "per-axis RMS torque [x, y, z], N*m (FLU body axes)"


def _as_array(name: str, value: Any, ndim: int, width: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1 and ndim == 2 and arr.size == 0:
        arr = arr.reshape(0, width or 0)
    if arr.ndim != ndim or (width is not None and arr.shape[1] != width):
        shape = "(N,)" if ndim == 1 else f"(N, {width if width is not None else 'K'})"
        raise ValueError(f"{name}: expected an array of shape {shape}, got {arr.shape}")
    return arr


@dataclass(frozen=True)
class FlightTrace:
    """Per-sample record of one flight, in the control frame (world ENU, body FLU).

    Outer-loop samples (one per controller step, vehicle time):
      ``t_s`` (N,), ``p_enu_m`` (N, 3), ``p_ref_enu_m`` (N, 3), ``clearance_m`` (N, K) signed
      distance to each of the K zones (negative = inside), ``zone_names`` (K,).
    Plant / inner-loop samples (what the SITL applied; may be empty when the plant does not
    expose them): ``t_plant_s`` (M,), ``torque_flu_nm`` (M, 3), ``euler_rad`` (M, 3) measured
    (roll, pitch, yaw), ``euler_sp_rad`` (M, 3) the attitude setpoint, ``thrust_n`` (M,).
    Timing: ``controller_step_us`` and ``latency_ms`` (any length).
    """

    t_s: np.ndarray
    p_enu_m: np.ndarray
    p_ref_enu_m: np.ndarray
    clearance_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    zone_names: tuple[str, ...] = ()
    t_plant_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    torque_flu_nm: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    euler_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    euler_sp_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    thrust_n: np.ndarray = field(default_factory=lambda: np.zeros(0))
    controller_step_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    latency_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        t = _as_array("t_s", self.t_s, 1)
        n = t.shape[0]
        p = _as_array("p_enu_m", self.p_enu_m, 2, 3)
        pr = _as_array("p_ref_enu_m", self.p_ref_enu_m, 2, 3)
        k = len(self.zone_names)
        c = np.asarray(self.clearance_m, dtype=float)
        if c.size == 0:
            c = np.zeros((n, k))
        c = _as_array("clearance_m", c, 2, k)
        for name, arr in (("p_enu_m", p), ("p_ref_enu_m", pr), ("clearance_m", c)):
            if arr.shape[0] != n:
                raise ValueError(f"{name}: {arr.shape[0]} rows, expected {n} (one per t_s sample)")
        if n > 1 and np.any(np.diff(t) < 0):
            raise ValueError("t_s: sample times must not decrease")
        tp = _as_array("t_plant_s", self.t_plant_s, 1)
        m = tp.shape[0]
        tau = _as_array("torque_flu_nm", self.torque_flu_nm, 2, 3)
        eu = _as_array("euler_rad", self.euler_rad, 2, 3)
        eusp = _as_array("euler_sp_rad", self.euler_sp_rad, 2, 3)
        thr = _as_array("thrust_n", self.thrust_n, 1)
        for name, arr in (
            ("torque_flu_nm", tau),
            ("euler_rad", eu),
            ("euler_sp_rad", eusp),
            ("thrust_n", thr),
        ):
            if arr.shape[0] not in (0, m):
                raise ValueError(f"{name}: {arr.shape[0]} rows, expected {m} (one per t_plant_s)")
        for name, arr in (
            ("t_s", t),
            ("p_enu_m", p),
            ("p_ref_enu_m", pr),
            ("t_plant_s", tp),
            ("controller_step_us", np.asarray(self.controller_step_us, float)),
            ("latency_ms", np.asarray(self.latency_ms, float)),
        ):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name}: contains NaN or inf")
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "p_enu_m", p)
        object.__setattr__(self, "p_ref_enu_m", pr)
        object.__setattr__(self, "clearance_m", c)
        object.__setattr__(self, "zone_names", tuple(self.zone_names))
        object.__setattr__(self, "t_plant_s", tp)
        object.__setattr__(self, "torque_flu_nm", tau)
        object.__setattr__(self, "euler_rad", eu)
        object.__setattr__(self, "euler_sp_rad", eusp)
        object.__setattr__(self, "thrust_n", thr)
        object.__setattr__(
            self, "controller_step_us", np.asarray(self.controller_step_us, dtype=float).ravel()
        )
        object.__setattr__(self, "latency_ms", np.asarray(self.latency_ms, dtype=float).ravel())

    @property
    def error_m(self) -> np.ndarray:
        """3-D Euclidean position error per outer-loop sample (N,)."""
        return np.linalg.norm(self.p_enu_m - self.p_ref_enu_m, axis=1)


def _f(x: float | np.floating | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _vec(a: np.ndarray) -> list[float] | None:
    return None if a is None else [float(v) for v in a]


def percentiles(values: Sequence[float] | np.ndarray) -> dict[str, float | None]:
    """{median, p99} of `values` (numpy's linear interpolation); nulls when empty."""
    arr = np.asarray(values, dtype=float).ravel()
    if arr.size == 0:
        return {"median": None, "p99": None}
    return {"median": float(np.median(arr)), "p99": float(np.percentile(arr, 99))}


def hold_durations_s(t_s: np.ndarray) -> np.ndarray:
    """Zero-order-hold duration of each sample: t_{i+1} - t_i, the last one the median step."""
    t = np.asarray(t_s, dtype=float)
    if t.size == 0:
        return t.copy()
    if t.size == 1:
        return np.zeros(1)
    d = np.diff(t)
    return np.append(d, np.median(d))


def tracking_metrics(trace: FlightTrace, ss_start_s: float = 5.0) -> dict[str, Any]:
    """Position-error metrics (see the module docstring for each definition)."""
    n = trace.t_s.shape[0]
    if n == 0:
        return {
            "rmse_m": None,
            "mse_m2": None,
            "mae_m": None,
            "mae_axis_m": None,
            "mae_axis_mean_m": None,
            "max_error_m": None,
            "rmse_ss_m": None,
        }
    diff = trace.p_enu_m - trace.p_ref_enu_m
    err = np.linalg.norm(diff, axis=1)
    mse = float(np.mean(err * err))
    mae_axis = np.mean(np.abs(diff), axis=0)
    ss = trace.t_s >= trace.t_s[0] + ss_start_s
    rmse_ss = float(np.sqrt(np.mean(err[ss] ** 2))) if np.any(ss) else None
    return {
        "rmse_m": math.sqrt(mse),
        "mse_m2": mse,
        "mae_m": float(np.mean(err)),
        "mae_axis_m": _vec(mae_axis),
        "mae_axis_mean_m": float(np.mean(mae_axis)),
        "max_error_m": float(np.max(err)),
        "rmse_ss_m": rmse_ss,
    }


def zone_metrics(trace: FlightTrace) -> dict[str, Any]:
    """Clearance and violation time (see the module docstring)."""
    c = trace.clearance_m
    if c.shape[1] == 0 or c.shape[0] == 0:
        return {"min_clearance_m": None, "min_clearance_per_zone_m": {}, "zone_violation_s": 0.0}
    per_zone = np.min(c, axis=0)
    inside = np.any(c < 0.0, axis=1)
    violation = float(np.sum(hold_durations_s(trace.t_s)[inside]))
    return {
        "min_clearance_m": float(np.min(per_zone)),
        "min_clearance_per_zone_m": {name: float(v) for name, v in zip(trace.zone_names, per_zone)},
        "zone_violation_s": violation,
    }


def torque_metrics(trace: FlightTrace) -> dict[str, Any]:
    """Max |torque| and per-axis RMS torque (control effort), N*m; nulls when not recorded."""
    tau = trace.torque_flu_nm
    if tau.shape[0] == 0:
        return {"max_abs_torque_nm": None, "control_effort": None, "control_effort_unit": CONTROL_EFFORT_UNIT}
    return {
        "max_abs_torque_nm": _vec(np.max(np.abs(tau), axis=0)),
        "control_effort": _vec(np.sqrt(np.mean(tau * tau, axis=0))),
        "control_effort_unit": CONTROL_EFFORT_UNIT,
    }


@dataclass(frozen=True)
class Report:
    """The report of one closed-loop run; `to_dict()` gives the JSON object (REPORT_KEYS)."""

    values: Mapping[str, Any]

    def __getitem__(self, key: str) -> Any:
        return self.values[key]

    def to_dict(self) -> dict[str, Any]:
        return {k: self.values[k] for k in REPORT_KEYS}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=False)

    def write(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_json() + "\n")
        return path


def build_report(
    trace: FlightTrace,
    *,
    completed: bool,
    exit_reason: str,
    mission: str,
    controller: str,
    dynamics: str,
    seed: int | None,
    wall_time_s: float,
    sim_time_s: float | None = None,
    ss_start_s: float = 5.0,
    profile: str | None = None,
) -> Report:
    """All metrics of one run. `sim_time_s` defaults to the span of the outer-loop samples."""
    if sim_time_s is None:
        sim_time_s = float(trace.t_s[-1] - trace.t_s[0]) if trace.t_s.size > 1 else 0.0
    rtf = sim_time_s / wall_time_s if wall_time_s > 0 else None
    values: dict[str, Any] = {
        "completed": bool(completed),
        "exit_reason": str(exit_reason),
        "mission": str(mission),
        "controller": str(controller),
        "dynamics": str(dynamics),
        "profile": None if profile is None else str(profile),  # SITL plant profile (null: not a SITL run)
        "seed": None if seed is None else int(seed),
        "sim_time_s": float(sim_time_s),
        "wall_time_s": float(wall_time_s),
        "realtime_factor": _f(rtf),
        "controller_step_us": percentiles(trace.controller_step_us),
        "latency_ms": percentiles(trace.latency_ms),
        "samples": int(trace.t_s.shape[0]),
    }
    values.update(tracking_metrics(trace, ss_start_s))
    values.update(zone_metrics(trace))
    values.update(torque_metrics(trace))
    return Report(values)


def load_report(path: str | Path) -> dict[str, Any]:
    """Read a report JSON written by `Report.write`."""
    return json.loads(Path(path).read_text())


# ---------------------------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------------------------


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v == 0.0:
            return "0"
        if abs(v) >= 1e4 or abs(v) < 10**-(digits):
            return f"{v:.{digits - 1}e}"
        return f"{v:.{digits}g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x, digits) for x in v) + "]"
    if isinstance(v, dict):
        if set(v) == {"median", "p99"}:
            return f"{_fmt(v['median'], 3)} / {_fmt(v['p99'], 3)}"
        return ", ".join(f"{k}: {_fmt(x, digits)}" for k, x in v.items())
    return str(v)


#: (label, key) rows of the summary table `offboard sim` prints.
SUMMARY_ROWS: tuple[tuple[str, str], ...] = (
    ("completed", "completed"),
    ("exit reason", "exit_reason"),
    ("mission", "mission"),
    ("controller", "controller"),
    ("dynamics", "dynamics"),
    ("plant profile", "profile"),
    ("seed", "seed"),
    ("sim time [s]", "sim_time_s"),
    ("wall time [s]", "wall_time_s"),
    ("real-time factor", "realtime_factor"),
    ("RMSE [m]", "rmse_m"),
    ("RMSE after 5 s [m]", "rmse_ss_m"),
    ("MSE [m^2]", "mse_m2"),
    ("MAE 3-D [m]", "mae_m"),
    ("MAE per axis mean [m]", "mae_axis_mean_m"),
    ("max error [m]", "max_error_m"),
    ("min clearance [m]", "min_clearance_m"),
    ("zone violation [s]", "zone_violation_s"),
    ("max |torque| xyz [N m]", "max_abs_torque_nm"),
    ("RMS torque xyz [N m]", "control_effort"),
    ("controller step med/p99 [us]", "controller_step_us"),
    ("latency med/p99 [ms]", "latency_ms"),
)


def summary_table(report: Mapping[str, Any]) -> str:
    """Two-column plain-text table of one report."""
    rows = [(label, _fmt(report.get(key))) for label, key in SUMMARY_ROWS]
    w = max(len(label) for label, _ in rows)
    return "\n".join(f"{label.ljust(w)}  {value}" for label, value in rows)


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub Markdown table; cells formatted like the summary table."""
    cells = [[c if isinstance(c, str) else _fmt(c) for c in row] for row in rows]
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in cells]
    return "\n".join(out)


def text_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A fixed-width plain-text table for terminals."""
    cells = [[c if isinstance(c, str) else _fmt(c) for c in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    line = "  ".join(h.ljust(w) for h, w in zip(headers, widths))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in cells]
    return "\n".join([line, sep, *body])
