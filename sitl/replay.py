"""`sitl replay RECORD.json`: feed a recorded PX4 setpoint stream to the SITL and compare.

The record (e.g. tests/sitl/data/px4-sih-response.json, the real PX4 SIH answering
SET_ATTITUDE_TARGET steps) holds what was sent (`sent`: [t_s, label, qw, qx, qy, qz (NED/FRD),
thrust] on PX4's clock) and what PX4 reported (`att_q`: [t_s, q w x y z, roll/pitch/yaw rate FRD],
`lpn`: [t_s, x y z NED, vx vy vz]). The replay drives `sitl.autopilot.Simulation` directly in
lockstep (no sockets): armed in OFFBOARD, each sent setpoint applied at its time (type_mask 7:
attitude + thrust), one inner step at a time. Each labelled segment (roll+10, level, ...) starts
from the record's state at the segment's start (attitude and body rates from att_q, velocity
from lpn, horizontal position from lpn, an altitude 20 m above ground) so open-loop drift does not
carry from one segment to the next; controller memory (integrators, filters, rotor lag) carries
on, and a warm-up second before the first segment is flown but not scored. Sent rows take their
segment's clock offset; a row that then lands past the next segment's start is dropped (PX4 had
it before that segment's first row). `--bias-window-s S` (default off) also starts each segment
with the record's unexplained horizontal acceleration over the S seconds before it.

Errors, time-aligned by linear interpolation of the simulated wire state (`Simulation.wire_state`,
what the SITL's telemetry would say) at the record's sample times: attitude error = angle of the
quaternion difference (deg; all three axes in one number), velocity error = norm of the 3-D
velocity difference (m/s); RMS per segment and over all segments' samples. The yaw step's peak
is compared with PX4's. Pure core (`replay`) plus a thin CLI (`main`); it reports, it does not
judge (exit 0 when it ran, 2 with a ConfigError for a missing or malformed record).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from bisect import bisect_left
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from offboard.errors import ConfigError, OffboardError
from offboard.frames import (
    frd_to_flu,
    ned_to_enu,
    q_enu_flu_from_q_ned_frd,
    q_ned_frd_from_q_enu_flu,
    quat_normalize,
    quat_rotate,
    quat_to_euler_zyx,
)
from sitl import autopilot as ap
from sitl.profiles import DEFAULT_PROFILE, PROFILES, PX4_SIH_ESTIMATOR, check_profile, sim_config
from sitl.sensors import NO_NOISE

SEGMENT_LABELS = (
    "roll+10",
    "level",
    "pitch+10",
    "roll-20",
    "yaw+45",
    "yaw0",
    "thrust+0.1",
    "thrust-0.1",
    "hold",
)
TYPE_MASK_ATTITUDE_THRUST = 7  # body rates ignored, as the recording client sent
REPLAY_ALTITUDE_M = 20.0
WARMUP_S = 1.0
PX4_YAW_STEP_DEG = 45.0


@dataclass(frozen=True, slots=True)
class SegmentResult:
    label: str
    t0_s: float  # PX4 boot time of the segment's first setpoint
    duration_s: float
    att_rms_deg: float
    vel_rms_m_s: float
    n_att: int
    n_vel: int


@dataclass(frozen=True, slots=True)
class ReplayResult:
    profile: str
    dynamics: str
    segments: tuple[SegmentResult, ...]
    att_rms_deg: float
    vel_rms_m_s: float
    yaw_peak_deg: float | None  # simulated peak NED yaw in the yaw+45 segment
    px4_yaw_peak_deg: float | None  # the record's
    sim_steps: int = 0
    #: with keep_trace: (t_record_s, q_ned_frd, v_ned_m_s) of every inner step, else empty
    trace: tuple = field(default=(), repr=False)

    @property
    def yaw_overshoot_ratio(self) -> float | None:
        """Simulated yaw overshoot over PX4's (1 = the same; overshoot above the 45 deg step)."""
        if self.yaw_peak_deg is None or self.px4_yaw_peak_deg is None:
            return None
        px4 = self.px4_yaw_peak_deg - PX4_YAW_STEP_DEG
        return (self.yaw_peak_deg - PX4_YAW_STEP_DEG) / px4 if abs(px4) > 1e-9 else None


# ------------------------------------------------------------------------------------- record
def _bad(
    problem: str, fix: str = "give a record written like tests/sitl/data/px4-sih-response.json"
) -> ConfigError:
    return ConfigError("RECORD", problem, fix)


def load_record(path: str | Path) -> dict:
    """Read and check a record; ConfigError (naming RECORD) if missing or malformed."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise _bad(f"file {str(p)!r} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise _bad(f"cannot read {str(p)!r}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise _bad(f"{str(p)!r} is not JSON: {exc}") from None
    return check_record(data)


def check_record(data) -> dict:
    if not isinstance(data, dict):
        raise _bad("the top level must be a JSON object with keys sent, att_q, lpn")
    widths = {"sent": 7, "att_q": 8, "lpn": 7}
    for key, width in widths.items():
        rows = data.get(key)
        if not isinstance(rows, list) or not rows:
            raise _bad(f"key {key!r} is missing or empty")
        for i, row in enumerate(rows):
            if not isinstance(row, list) or len(row) < width:
                raise _bad(f"{key}[{i}] must be a list of at least {width} values")
            nums = row[:1] + row[2:width] if key == "sent" else row[:width]
            if not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in nums
            ):
                raise _bad(f"{key}[{i}] has a non-numeric or non-finite value")
            if key == "sent" and not isinstance(row[1], str):
                raise _bad(f"sent[{i}][1] must be the segment label (a string)")
        times = [r[0] for r in rows]
        # the sender's PX4-clock estimate jitters by a few ms (the record has 5 such steps back)
        if any(b < a - 0.05 for a, b in itertools.pairwise(times)):
            raise _bad(f"{key} times must not go back by more than 50 ms")
    if not any(r[1] in SEGMENT_LABELS for r in data["sent"]):
        raise _bad(f"no sent row carries a segment label ({', '.join(SEGMENT_LABELS)})")
    return data


def segments(sent: list) -> list[tuple[str, float, float]]:
    """(label, t0, t1) of each run of consecutive rows with a segment label; t1 is the next
    run's first time (the last run ends one sample period after its last row)."""
    runs: list[list] = []
    for row in sent:
        if not runs or runs[-1][0] != row[1]:
            runs.append([row[1], row[0], row[0]])
        else:
            runs[-1][2] = row[0]
    out = []
    for i, (label, t0, t_last) in enumerate(runs):
        if label not in SEGMENT_LABELS:
            continue
        t1 = runs[i + 1][1] if i + 1 < len(runs) else t_last + 0.01
        out.append((label, t0, t1))
    return out


def clock_offsets(record: dict, segs: list[tuple[str, float, float]]) -> list[float]:
    """Per segment: PX4's clock minus the `sent` clock, from the record's own att_target (what PX4
    reported having accepted, on PX4's clock, ~50 Hz). The sender's PX4-clock estimate is off by
    20-120 ms and drifts; the segment's setpoint took effect between the last att_target row
    before its first match and that match: the midpoint is taken. A segment whose setpoint is not
    found within 0.5 s (or a record without att_target) gets the previous segment's offset (0 at
    first)."""
    at = record.get("att_target") or []
    ok = [
        r
        for r in at
        if isinstance(r, list)
        and len(r) >= 6
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in r[:6])
    ]
    sent = sorted(record["sent"], key=lambda r: r[0])
    first_row: dict[tuple[Any, float], list[Any]] = {}
    for r in sent:
        first_row.setdefault((r[1], round(r[0], 6)), r)
    out: list[float] = []
    prev_q = None
    last = 0.0
    by_t0 = {round(r[0], 6): r for r in sent}
    for _label, t0, _t1 in segs:
        row = by_t0.get(round(t0, 6))
        off = last
        if row is not None and ok:
            q = row[2:6]
            match_q = prev_q is None or sum((a - b) ** 2 for a, b in zip(q, prev_q)) > 1e-6
            for i, a in enumerate(ok):
                if a[0] < t0 - 0.5:
                    continue
                if a[0] > t0 + 0.5:
                    break
                if match_q:
                    hit = sum((x - y) ** 2 for x, y in zip(a[1:5], q)) < 1e-6
                else:
                    hit = abs(a[5] - row[6]) < 1e-3
                if hit:
                    before = ok[i - 1][0] if i > 0 else a[0]
                    off = 0.5 * (before + a[0]) - t0
                    break
            prev_q = q
        out.append(off)
        last = off
    return out


def _interp_row(rows: list, times: list, t: float) -> list:
    i = bisect_left(times, t)
    if i <= 0:
        return rows[0]
    if i >= len(rows):
        return rows[-1]
    a, b = rows[i - 1], rows[i]
    ta, tb = a[0], b[0]
    w = 0.0 if tb <= ta else (t - ta) / (tb - ta)
    return [x + w * (y - x) for x, y in zip(a, b)]


def _angle_deg(q1, q2) -> float:
    d = abs(q1[0] * q2[0] + q1[1] * q2[1] + q1[2] * q2[2] + q1[3] * q2[3])
    return math.degrees(2.0 * math.acos(min(d, 1.0)))


# ------------------------------------------------------------------------------------- replay
def replay(
    record: dict,
    profile: str = "px4-sih",
    dynamics: str = "rigid",
    keep_trace: bool = False,
    align_clock: bool = True,
    bias_window_s: float = 0.0,
    **overrides,
) -> ReplayResult:
    """Replay `record` on profile `profile` (sitl.profiles) with backend `dynamics`; overrides
    go to `sitl.profiles.sim_config`. Pure apart from the simulation itself.

    `bias_window_s` > 0: each segment also starts with the record's unexplained horizontal
    acceleration over the `bias_window_s` before it (`unexplained_accel_ned`, causal: nothing
    from the segment itself) applied as a constant force. The record carries one of ~0.3-0.5
    m/s^2 that wanders over seconds (EKF2's tilt/velocity error: its attitude and drag do not
    explain its velocity); 0 (the default) flies the model alone."""
    check_record(record)
    # the deterministic response: the record's own sensor noise cannot be replayed, so the
    # profile's sensor noise (SIH's gyro, EKF2's errors) would only add a second, unrelated
    # realisation to the comparison; the wire keeps the small white noise it was calibrated with
    overrides = {"gyro": NO_NOISE, "estimator": PX4_SIH_ESTIMATOR, **overrides}
    cfg = sim_config(profile, dynamics=dynamics, boot_s=0.0, **overrides)
    sim = ap.Simulation(cfg)
    dt = sim.dt_s
    kv_per_s = cfg.model.drag_n_per_m_s / cfg.model.mass_kg
    sent = sorted(record["sent"], key=lambda r: r[0])  # stable: a few ms of send-time jitter
    att = record["att_q"]
    lpn = record["lpn"]
    att_t = [r[0] for r in att]
    lpn_t = [r[0] for r in lpn]
    segs = segments(sent)
    if not segs:
        raise _bad("no labelled segment found")
    if align_clock:
        offs = clock_offsets(record, segs)
    else:
        offs = [0.0] * len(segs)
    starts = [t0 for _, t0, _ in segs]
    segs = [
        (label, t0 + offs[i], (segs[i + 1][1] + offs[i + 1]) if i + 1 < len(segs) else t1 + offs[i])
        for i, (label, t0, t1) in enumerate(segs)
    ]
    # every sent row on PX4's clock: a row takes its segment's offset (rows before the first
    # segment the first one's). PX4 received the rows in send order: a row that lands at or past
    # the start of the next segment (whose offset is smaller: the sender's clock estimate jumped,
    # by up to ~0.1 s) had been superseded by then, so it is dropped rather than replayed out of
    # order (that interleaved two segments' setpoints at a phase depending on the inner rate)
    shifted = []
    for r in sent:
        j = bisect_left(starts, r[0] + 1e-9) - 1
        t = r[0] + offs[max(j, 0)]
        if j + 1 < len(segs) and t >= segs[j + 1][1] - 1e-9:
            continue
        shifted.append([t] + list(r[1:]))
    shifted.sort(key=lambda r: r[0])
    sent = shifted

    def state_at(t: float):
        a = _interp_row(att, att_t, t)
        q_ned = quat_normalize(a[1:5])
        l = _interp_row(lpn, lpn_t, t)
        p_enu = ned_to_enu(l[1:4])
        return (
            (p_enu[0], p_enu[1], REPLAY_ALTITUDE_M),
            ned_to_enu(l[4:7]),
            q_enu_flu_from_q_ned_frd(q_ned),
            frd_to_flu(a[5:8]),
        )

    # arm in OFFBOARD the way the autopilot allows: a live stream, the mode, then the arm command
    first = sent[0]
    sim.setpoint(first[2:6], first[6], TYPE_MASK_ATTITUDE_THRUST, None)
    if sim.set_mode(ap.BASE_CUSTOM, ap.MAIN_OFFBOARD, 0) != ap.RESULT_ACCEPTED:
        raise RuntimeError("the simulation refused OFFBOARD")
    t_start = segs[0][1] - WARMUP_S
    sim.set_plant_state(*state_at(t_start))
    if sim.arm_disarm(True, False) != ap.RESULT_ACCEPTED:
        raise RuntimeError("the simulation refused to arm")
    sent_t = [r[0] for r in sent]
    k = bisect_left(sent_t, t_start)
    if k > 0:
        k -= 1  # the setpoint in force at t_start
    t_rec = t_start
    steps = 0
    # the wire state along the replay: (t_record, q_ned_frd, v_ned)
    trace_t: list[float] = []
    trace_q: list = []
    trace_v: list = []
    bounds = [(t_start, segs[0][1], None)] + [(t0, t1, label) for label, t0, t1 in segs]
    seg_spans = []
    for t0, t1, label in bounds:
        if label is not None:
            sim.set_plant_state(*state_at(t0))
            if bias_window_s > 0.0:
                h = unexplained_accel_ned(att, att_t, lpn, lpn_t, t0 - bias_window_s, t0, kv_per_s)
                m = cfg.model.mass_kg
                sim.external_force_enu_n = (m * h[1], m * h[0], 0.0)
            t_rec = t0
        i_first = len(trace_t)
        while t_rec < t1 - 1e-9:
            while k < len(sent) and sent_t[k] <= t_rec + 1e-9:
                r = sent[k]
                sim.setpoint(r[2:6], r[6], TYPE_MASK_ATTITUDE_THRUST, None)
                k += 1
            sim.advance(dt)
            steps += 1
            t_rec += dt
            w = sim.wire_state
            ve = w.v_enu_m_s
            trace_t.append(t_rec)
            trace_q.append(q_ned_frd_from_q_enu_flu(w.q_enu_flu))
            trace_v.append((ve[1], ve[0], -ve[2]))
        if label is not None:
            seg_spans.append((label, t0, t1, i_first, len(trace_t)))

    results = []
    all_att: list[float] = []
    all_vel: list[float] = []
    yaw_peak = px4_yaw_peak = None
    for label, t0, t1, i0, i1 in seg_spans:
        ts = trace_t[i0:i1]
        ea = []
        for r in att:
            if t0 + dt <= r[0] <= t1 and ts:
                q = _interp_q(ts, trace_q[i0:i1], r[0])
                ea.append(_angle_deg(q, quat_normalize(r[1:5])))
        ev = []
        for r in lpn:
            if t0 + dt <= r[0] <= t1 and ts:
                v = _interp_v(ts, trace_v[i0:i1], r[0])
                ev.append(math.sqrt((v[0] - r[4]) ** 2 + (v[1] - r[5]) ** 2 + (v[2] - r[6]) ** 2))
        all_att += ea
        all_vel += ev
        results.append(SegmentResult(label, t0, t1 - t0, _rms(ea), _rms(ev), len(ea), len(ev)))
        if label == "yaw+45":
            yaw_peak = max(math.degrees(quat_to_euler_zyx(q)[2]) for q in trace_q[i0:i1])
            px4_yaw_peak = max(
                math.degrees(quat_to_euler_zyx(quat_normalize(r[1:5]))[2]) for r in att if t0 <= r[0] <= t1
            )
    return ReplayResult(
        profile,
        dynamics,
        tuple(results),
        _rms(all_att),
        _rms(all_vel),
        yaw_peak,
        px4_yaw_peak,
        steps,
        (tuple(trace_t), tuple(trace_q), tuple(trace_v)) if keep_trace else (),
    )


def unexplained_accel_ned(
    att, att_t, lpn, lpn_t, ta: float, tb: float, kv_per_s: float
) -> tuple[float, float]:
    """The record's mean horizontal acceleration (NED N, E) over [ta, tb] that its own attitude
    (thrust along the body axis, holding the weight) and the plant's drag do not explain:
    (v(tb) - v(ta) - integral of (g tilt_h - kv v) dt) / (tb - ta)."""
    i0 = bisect_left(lpn_t, ta)
    i1 = bisect_left(lpn_t, tb)
    if i1 - i0 < 3:
        return (0.0, 0.0)
    ix = iy = 0.0
    prev = None
    for r in lpn[i0:i1]:
        a = _interp_row(att, att_t, r[0])
        z = quat_rotate(quat_normalize(a[1:5]), (0.0, 0.0, -1.0))
        zv = abs(z[2]) if abs(z[2]) > 0.3 else 0.3
        gx = 9.80665 * z[0] / zv - kv_per_s * r[4]
        gy = 9.80665 * z[1] / zv - kv_per_s * r[5]
        if prev is not None:
            d = r[0] - prev[0]
            ix += 0.5 * (gx + prev[1]) * d
            iy += 0.5 * (gy + prev[2]) * d
        prev = (r[0], gx, gy)
    first, last = lpn[i0], lpn[i1 - 1]
    span = last[0] - first[0]
    return ((last[4] - first[4] - ix) / span, (last[5] - first[5] - iy) / span)


def _rms(xs: Sequence[float]) -> float:
    return math.sqrt(sum(x * x for x in xs) / len(xs)) if xs else float("nan")


def _bracket(ts, xs, t):
    """(a, b, w): the samples around `t` and the weight of b (clamped at the ends: w 0)."""
    i = bisect_left(ts, t)
    if i <= 0:
        return xs[0], xs[0], 0.0
    if i >= len(ts):
        return xs[-1], xs[-1], 0.0
    return xs[i - 1], xs[i], (t - ts[i - 1]) / (ts[i] - ts[i - 1])


def _interp_q(ts, qs, t):
    a, b, w = _bracket(ts, qs, t)
    if w == 0.0:
        return a
    if a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3] < 0.0:
        b = (-b[0], -b[1], -b[2], -b[3])
    return quat_normalize(tuple(x + w * (y - x) for x, y in zip(a, b)))


def _interp_v(ts, vs, t):
    a, b, w = _bracket(ts, vs, t)
    return tuple(x + w * (y - x) for x, y in zip(a, b))


# ------------------------------------------------------------------------------------- report
def format_report(r: ReplayResult) -> str:
    lines = [
        f"replay on profile {r.profile}, dynamics {r.dynamics} ({r.sim_steps} inner steps); errors vs the "
        "record, time-aligned: attitude = angle of the quaternion difference (deg), velocity = norm of the "
        "3-D difference (m/s)",
        f"{'segment':<12} {'t0 s':>8} {'dur s':>6} {'att RMS deg':>12} {'vel RMS m/s':>12}",
    ]
    for s in r.segments:
        lines.append(
            f"{s.label:<12} {s.t0_s:8.3f} {s.duration_s:6.2f} {s.att_rms_deg:12.3f} {s.vel_rms_m_s:12.3f}"
        )
    if r.yaw_peak_deg is not None and r.px4_yaw_peak_deg is not None:
        ratio = r.yaw_overshoot_ratio
        lines.append(
            f"yaw+45 step: peak {r.yaw_peak_deg:.1f} deg (PX4 {r.px4_yaw_peak_deg:.1f} deg); overshoot "
            f"{r.yaw_peak_deg - PX4_YAW_STEP_DEG:+.1f} deg vs PX4 {r.px4_yaw_peak_deg - PX4_YAW_STEP_DEG:+.1f}"
            f" deg" + (f" ({100.0 * (ratio - 1.0):+.0f} %)" if ratio is not None else "")
        )
    lines.append(f"attitude RMS error {r.att_rms_deg:.3f} deg, velocity RMS error {r.vel_rms_m_s:.3f} m/s")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sitl replay",
        description="Replay a recorded PX4 SET_ATTITUDE_TARGET stream (e.g. "
        "tests/sitl/data/px4-sih-response.json) on the SITL in lockstep and print, per labelled segment and "
        "overall, the RMS attitude error (deg, angle of the quaternion difference) and the RMS velocity error "
        "(m/s, 3-D norm) against the record, and the yaw step's peak against PX4's. Exit 0 when it ran.",
    )
    p.add_argument(
        "record", metavar="RECORD.json", help="the record (keys sent, att_q, lpn; times PX4 boot s)"
    )
    p.add_argument(
        "--profile",
        default=DEFAULT_PROFILE,
        help=f"plant profile: {' or '.join(PROFILES)} (default {DEFAULT_PROFILE})",
    )
    p.add_argument(
        "--dynamics",
        choices=("jsbsim", "rigid"),
        default="rigid",
        help="plant backend (default rigid: faster; jsbsim gives the same within a few 0.01 deg)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the gyro and estimator noise (default 0)")
    p.add_argument(
        "--bias-window-s",
        type=float,
        default=0.0,
        metavar="S",
        help="start each segment with the record's unexplained horizontal acceleration over the S "
        "seconds before it, as a constant force (EKF2's tilt/velocity error; default 0: off)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        check_profile(args.profile)
        if not (math.isfinite(args.bias_window_s) and 0.0 <= args.bias_window_s <= 10.0):
            raise ConfigError(
                "--bias-window-s", f"must be in [0, 10] s, got {args.bias_window_s!r}", "0 disables it"
            )
        result = replay(
            load_record(args.record),
            args.profile,
            args.dynamics,
            seed=args.seed,
            bias_window_s=args.bias_window_s,
        )
    except OffboardError as exc:
        print(f"sitl replay: error: {exc}", flush=True, file=sys.stderr)
        return exc.exit_code
    print(format_report(result))
    return 0
