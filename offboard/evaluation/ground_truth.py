"""The SIH plant's ground truth beside PX4's estimate: recorded on PX4's ground-station link.

PX4 SIH publishes its true state and PX4's MAVLink stream HIL_STATE_QUATERNION (id 115) carries
it (lat/lon 1e-7 deg, alt mm AMSL, velocity cm/s NED, attitude quaternion), off by default on
the GCS link; MAV_CMD_SET_MESSAGE_INTERVAL turns it on (`../shared/PX4-WIRE-FACTS.md`, addendum
of 2026-12-23). Its `time_usec` is 0 in PX4's stream, so samples are stamped on arrival and put
on PX4's clock through the LOCAL_POSITION_NED samples of the same link (arrival vs
time_boot_ms, a least-squares line: PX4's SITL clock runs ~2 % slow of the wall clock under
load, so an offset alone would drift by a second over a flight).

Two parts:

* `TruthLog`, the protocol as a pure state machine: it takes each message with its arrival time
  (`on_message`) and the time (`tick`), answers with the messages to send (a GCS heartbeat at
  1 Hz; SET_MESSAGE_INTERVAL for the truth and the estimate, REQUEST_MESSAGE for
  GPS_GLOBAL_ORIGIN, each repeated until COMMAND_ACK, at most `tries` times), and keeps the
  samples. Tested with a fake link.
* `GroundTruthRecorder`, a thread that runs a `TruthLog` over a real `Link`.

And the pure conversion: `truth_local_enu` projects the truth about the estimator's origin
(GPS_GLOBAL_ORIGIN, the origin of LOCAL_POSITION_NED) with PX4's azimuthal-equidistant map
projection (`offboard.frames.project_ne`), so truth and estimate share one frame;
`truth_metrics` gives the report's `*_truth_m` keys.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offboard import frames
from offboard.evaluation.report import FlightTrace, tracking_metrics, zone_metrics
from offboard.evaluation.sim_report import _zone_names
from offboard.geometry import signed_distance
from offboard.link import messages, px4

#: the rates asked for on the GCS link (Hz): truth and estimate at the same rate
TRUTH_RATE_HZ = 50.0
#: the message ids the listener decodes: HEARTBEAT, GPS_GLOBAL_ORIGIN, LOCAL_POSITION_NED,
#: COMMAND_ACK, HIL_STATE_QUATERNION
RECORDED_IDS = (
    0,
    px4.MSG_ID_GPS_GLOBAL_ORIGIN,
    px4.MSG_ID_LOCAL_POSITION_NED,
    77,
    px4.MSG_ID_HIL_STATE_QUATERNION,
)
#: truth samples before the first armed state with a true speed below this are "at rest" (m/s)
_REST_SPEED_M_S = 0.05


@dataclass
class TruthSamples:
    """What a `TruthLog` recorded. Rows (all times in seconds on the receiver's clock unless
    named): `lpn` [arrival, time_boot, x, y, z, vx, vy, vz] (NED, m, m/s), `truth` [arrival,
    lat_deg, lon_deg, alt_amsl_m, vn, ve, vd, qw, qx, qy, qz], `origin` (lat_deg, lon_deg,
    alt_amsl_m) of the estimator's local frame, or None if PX4 never sent it."""

    lpn: list[list[float]] = field(default_factory=list)
    truth: list[list[float]] = field(default_factory=list)
    origin: tuple[float, float, float] | None = None
    acks: dict[int, int] = field(default_factory=dict)


class TruthLog:
    """The ground-truth listener's protocol (see the module docstring); time is passed in."""

    def __init__(self, target_system: int, tries: int = 5, retry_s: float = 0.5) -> None:
        self.target_system = int(target_system)
        self.samples = TruthSamples()
        self._tries = int(tries)
        self._retry_s = float(retry_s)
        self._last_hb = -math.inf
        us = round(1e6 / TRUTH_RATE_HZ)
        #: command -> (params, tries used, next due time); done when acknowledged
        self._pending: dict[tuple[int, int], list[Any]] = {
            (px4.MAV_CMD_SET_MESSAGE_INTERVAL, px4.MSG_ID_HIL_STATE_QUATERNION): [
                (px4.MSG_ID_HIL_STATE_QUATERNION, us),
                0,
                -math.inf,
            ],
            (px4.MAV_CMD_SET_MESSAGE_INTERVAL, px4.MSG_ID_LOCAL_POSITION_NED): [
                (px4.MSG_ID_LOCAL_POSITION_NED, us),
                0,
                -math.inf,
            ],
            (px4.MAV_CMD_REQUEST_MESSAGE, px4.MSG_ID_GPS_GLOBAL_ORIGIN): [
                (px4.MSG_ID_GPS_GLOBAL_ORIGIN,),
                0,
                -math.inf,
            ],
        }
        self._heard = False

    def tick(self, now_s: float) -> list[Any]:
        """Messages due at `now_s`: the heartbeat, and commands not yet acknowledged."""
        out: list[Any] = []
        if now_s - self._last_hb >= 1.0:
            self._last_hb = now_s
            out.append(messages.heartbeat(gcs=True))
        if not self._heard:
            return out
        for (cmd, _mid), item in self._pending.items():
            params, used, due = item
            if used < self._tries and now_s >= due:
                item[1], item[2] = used + 1, now_s + self._retry_s
                out.append(messages.command_long(self.target_system, 1, cmd, used, params))
        return out

    def on_message(self, msg: Any, arrival_s: float) -> None:
        """Record one message that arrived at `arrival_s`."""
        if msg.get_srcSystem() != self.target_system:
            return
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            self.samples.lpn.append(
                [arrival_s, msg.time_boot_ms / 1000.0, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz]
            )
        elif kind == "HIL_STATE_QUATERNION":
            q = msg.attitude_quaternion
            self.samples.truth.append(
                [
                    arrival_s,
                    msg.lat * 1e-7,
                    msg.lon * 1e-7,
                    msg.alt * 1e-3,
                    msg.vx / 100.0,
                    msg.vy / 100.0,
                    msg.vz / 100.0,
                    float(q[0]),
                    float(q[1]),
                    float(q[2]),
                    float(q[3]),
                ]
            )
        elif kind == "GPS_GLOBAL_ORIGIN":
            self.samples.origin = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
            self._pending.pop((px4.MAV_CMD_REQUEST_MESSAGE, px4.MSG_ID_GPS_GLOBAL_ORIGIN), None)
        elif kind == "COMMAND_ACK":
            self.samples.acks[int(msg.command)] = int(msg.result)
            if msg.result == px4.MAV_RESULT_ACCEPTED:
                # SET_MESSAGE_INTERVAL answers both requests alike: drop the oldest one pending
                for key in list(self._pending):
                    if key[0] == msg.command and key[1] != px4.MSG_ID_GPS_GLOBAL_ORIGIN:
                        self._pending.pop(key)
                        break
        elif kind == "HEARTBEAT":
            self._heard = True

    @property
    def streaming(self) -> bool:
        """True once truth samples arrive."""
        return bool(self.samples.truth)


class GroundTruthRecorder:
    """Runs a `TruthLog` over `link` in a thread until `stop()` (which returns the samples)."""

    def __init__(self, link: Any, target_system: int) -> None:
        self.link = link
        self.log = TruthLog(target_system)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ground-truth", daemon=True)
        self.error: BaseException | None = None

    def start(self) -> GroundTruthRecorder:
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            self.link.set_target(self.log.target_system)
            # PX4's GCS link carries hundreds of messages a second; decode only these (the
            # daemon shares the interpreter: every decode here is time its control step waits)
            set_filter = getattr(self.link, "set_message_filter", None)
            if set_filter is not None:
                set_filter(set(RECORDED_IDS))
            while not self._stop.is_set():
                for m in self.log.tick(self.link.now()):
                    self.link.send(m)
                for msg, t in self.link.poll(0.05):
                    self.log.on_message(msg, t)
        except BaseException as exc:  # reported by stop(); the flight goes on without truth
            self.error = exc

    def stop(self, timeout_s: float = 5.0) -> TruthSamples:
        self._stop.set()
        self._thread.join(timeout_s)
        return self.log.samples


# -------------------------------------------------------------------------------------------
# Conversion and metrics (pure)
# -------------------------------------------------------------------------------------------


def boot_time_fit(lpn: np.ndarray) -> tuple[float, float]:
    """(slope, intercept) of time_boot = slope * arrival + intercept, from LPN rows."""
    if lpn.shape[0] < 2:
        raise ValueError("need at least two LOCAL_POSITION_NED samples to align the clocks")
    slope, intercept = np.polyfit(lpn[:, 0], lpn[:, 1], 1)
    return float(slope), float(intercept)


def truth_local_enu(truth: np.ndarray, origin: Sequence[float]) -> np.ndarray:
    """(N, 3) ENU positions of truth rows [arrival, lat, lon, alt, ...] about `origin` (lat,
    lon, alt AMSL) with PX4's map projection: the frame of LOCAL_POSITION_NED."""
    out = np.empty((truth.shape[0], 3))
    for i, row in enumerate(truth):
        n, e = frames.project_ne(row[1], row[2], origin[0], origin[1])
        out[i] = (e, n, row[3] - origin[2])
    return out


@dataclass(frozen=True)
class TruthTrace:
    """The truth on PX4's clock and in the estimate's frame: `t_boot_s` (N,), `p_enu_m` (N, 3),
    `v_enu_m_s` (N, 3), and `estimate_offset_enu_m`: the estimate's mean offset from the truth
    at rest before take-off (removed from `p_enu_m`: the estimator's origin is a noisy GPS fix,
    a constant choice of frame, not a tracking error)."""

    t_boot_s: np.ndarray
    p_enu_m: np.ndarray
    v_enu_m_s: np.ndarray
    estimate_offset_enu_m: np.ndarray


def truth_trace(samples: TruthSamples, t_takeoff_s: float | None = None) -> TruthTrace | None:
    """The recorded truth as a `TruthTrace`; None without truth, estimate or origin."""
    if not samples.truth or len(samples.lpn) < 2 or samples.origin is None:
        return None
    lpn = np.asarray(samples.lpn, dtype=float)
    tr = np.asarray(samples.truth, dtype=float)
    slope, icpt = boot_time_fit(lpn)
    tb = slope * tr[:, 0] + icpt
    p = truth_local_enu(tr, samples.origin)
    v = np.column_stack([tr[:, 5], tr[:, 4], -tr[:, 6]])
    est = np.column_stack([np.interp(tb, lpn[:, 1], lpn[:, c]) for c in (3, 2, 4)])
    est[:, 2] = -est[:, 2]
    rest = np.linalg.norm(v, axis=1) < _REST_SPEED_M_S
    if t_takeoff_s is not None:
        rest &= tb < t_takeoff_s
    rest &= (tb >= lpn[0, 1]) & (tb <= lpn[-1, 1])
    offset = (est[rest] - p[rest]).mean(axis=0) if np.any(rest) else np.zeros(3)
    return TruthTrace(tb, p + offset, v, offset)


def truth_metrics(
    truth: TruthTrace | None,
    t_s: np.ndarray,
    p_ref_enu_m: np.ndarray,
    p_est_enu_m: np.ndarray,
    zones: tuple,
    ss_start_s: float = 5.0,
) -> dict[str, Any]:
    """The report's truth keys over the mission samples (`t_s`: the daemon's mission records'
    vehicle times, the reference and the estimate at them): the tracking metrics of the true
    position against the reference (truth interpolated at each record's time), the smallest
    true clearance, and the RMS of estimate - truth (`estimate_error_rms_truth_m`). All None
    without truth."""
    keys = (
        "rmse_truth_m",
        "rmse_ss_truth_m",
        "mae_truth_m",
        "max_error_truth_m",
        "min_clearance_truth_m",
        "estimate_error_rms_truth_m",
    )
    if truth is None or t_s.size == 0:
        return dict.fromkeys(keys)
    inside = (t_s >= truth.t_boot_s[0]) & (t_s <= truth.t_boot_s[-1])
    if not np.any(inside):
        return dict.fromkeys(keys)
    t = t_s[inside]
    p_true = np.column_stack([np.interp(t, truth.t_boot_s, truth.p_enu_m[:, i]) for i in range(3)])
    clear = np.array([[signed_distance(z, tuple(pi))[0] for z in zones] for pi in p_true]).reshape(
        len(t), len(zones)
    )
    names = _zone_names(zones)
    trace = FlightTrace(
        t_s=t - t_s[0], p_enu_m=p_true, p_ref_enu_m=p_ref_enu_m[inside], clearance_m=clear, zone_names=names
    )
    tm = tracking_metrics(trace, ss_start_s)
    zm = zone_metrics(trace)
    est_err = p_est_enu_m[inside] - p_true
    return {
        "rmse_truth_m": tm["rmse_m"],
        "rmse_ss_truth_m": tm["rmse_ss_m"],
        "mae_truth_m": tm["mae_m"],
        "max_error_truth_m": tm["max_error_m"],
        "min_clearance_truth_m": zm["min_clearance_m"],
        "estimate_error_rms_truth_m": float(np.sqrt(np.mean(np.sum(est_err**2, axis=1)))),
    }
