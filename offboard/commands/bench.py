"""`offboard bench`: per-step cost of the control core (median and p99).

Cases:
  (0) update: what runs in flight, the figure that counts: `PredictiveController.update` of the
      default controller (the offset-free law with observer, drag estimate and dead-time
      prediction) with 4 zones, on a continuous sequence of fresh VehicleState / Reference
      records 10 ms apart, the garbage collector ON as in the daemon;
  (a) outer: one outer step (`PositionLaw.step`, what `PredictiveController.update` calls)
      with 4 no-fly zones present (two spheres, a cylinder, a polygon prism) close to the
      vehicle, the tilt/thrust limits and the attitude setpoint; states drawn so that usually
      0-3 constraints are active (the table prints how many);
  (a') outer4: the same step with 4 zones in a corridor ahead of a fast vehicle, on states where
      all 4 zone rows are violated by the demand u* (all four must be handled by the
      projection) and 3 zone constraints are active at the solution: in 3 variables at most
      3 independent constraints can be active, a 4th only in degenerate geometry;
  (b) inner: one `attitude_step` with the exact torque box, on states where the box is active
      most of the time.
Each case cycles through 1,000 pre-generated states (seeded) for `--steps` steps and times every
call alone with `time.perf_counter_ns` (the state lookup is outside the timed interval); for the
bare-law cases the garbage collector is disabled while timing (stated in the output), so that a
collection of other objects is not charged to one step; `update` keeps it on, as in flight. Progress goes to stderr only when it is a terminal.
Structure: `CASES` maps a name to a builder returning (step function, its argument tuples,
stats); `run_cases` times them; `--suite` (closed-loop comparison suite) has its own branch in
`run`.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import platform
import random
import time
from collections.abc import Callable
from typing import Any

from offboard.control.attitude import attitude_step
from offboard.control.interface import PredictiveController
from offboard.control.limits import presaturate
from offboard.control.params import DEFAULT
from offboard.control.position import PositionLaw
from offboard.control.types import Reference, VehicleState
from offboard.control.zones import zone_row
from offboard.errors import ConfigError
from offboard.evaluation.progress import ProgressBar
from offboard.evaluation.px4_suite import run_from_args as run_px4_suite_from_args
from offboard.evaluation.suite import add_suite_arguments, run_from_args
from offboard.geometry import CylinderZone, PolygonZone, SphereZone, min_clearance

STATES_PER_CASE = 1000

_Builder = Callable[[int], tuple[Callable[..., object], list[tuple], Callable[[], dict]]]


def _outer_stats(law, cases) -> Callable[[], dict]:
    def stats() -> dict:
        outs = [law.step(s, r) for s, r in cases]
        n_active = [len(o.active) for o in outs]
        n_zone = [sum(1 for a in o.active if a.startswith("zone:")) for o in outs]
        res = {
            "mean active constraints": sum(n_active) / len(n_active),
            "states with >= 1 active": sum(1 for n in n_active if n) / len(n_active),
            "mean active zone constraints": sum(n_zone) / len(n_zone),
        }
        for k in range(4):
            res[f"states with {k} zone constraints active"] = sum(1 for n in n_zone if n == k) / len(n_zone)
        res["states needing the tilt/zone slack stages"] = sum(
            1 for o in outs if o.tilt_relaxed or o.infeasible
        ) / len(outs)
        return res

    return stats


def _outer_case(seed: int):
    zones = (
        SphereZone((6.0, 0.0, 10.0), 3.0, "sphere_a"),
        SphereZone((0.0, 6.0, 12.0), 2.5, "sphere_b"),
        CylinderZone((-5.0, -4.0), 2.0, 0.0, 30.0, "cyl"),
        PolygonZone(((2.0, -8.0), (6.0, -8.0), (6.0, -4.0), (3.0, -3.0)), 0.0, 25.0, "poly"),
    )
    rng = random.Random(seed)
    law = PositionLaw(DEFAULT.position, zones)
    cases: list[tuple[Any, ...]] = []
    while len(cases) < STATES_PER_CASE:
        p = (rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0), rng.uniform(8.0, 12.0))
        if min_clearance(zones, p) < 0.3:  # flights stay outside the zones
            continue
        v = (rng.gauss(0.0, 3.0), rng.gauss(0.0, 3.0), rng.gauss(0.0, 0.5))
        # the reference pulls towards (and often into) one of the zones
        target = rng.choice(((8.0, 0.0, 10.0), (0.0, 8.0, 12.0), (-6.0, -5.0, 10.0), (4.0, -6.0, 10.0)))
        ref = Reference(target, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), rng.uniform(-math.pi, math.pi))
        cases.append((VehicleState(0.0, p, v), ref))
    return law.step, cases, _outer_stats(law, cases)


def _outer4_case(seed: int):
    # a corridor ahead (+x) of the vehicle: zones left, right, below and above the gap
    zones = (
        SphereZone((5.0, 2.6, 10.0), 2.0, "sphere_left"),
        SphereZone((5.0, -2.6, 10.0), 2.0, "sphere_right"),
        CylinderZone((5.0, 0.0), 1.5, 0.0, 8.0, "cyl_below"),
        PolygonZone(((3.5, -1.5), (6.5, -1.5), (6.5, 1.5), (3.5, 1.5)), 12.0, 30.0, "box_above"),
    )
    params = DEFAULT.position
    rng = random.Random(seed)
    law = PositionLaw(params, zones)
    cases: list[tuple[Any, ...]] = []
    tries = 0
    while len(cases) < STATES_PER_CASE and tries < 200 * STATES_PER_CASE:
        tries += 1
        p = (rng.uniform(0.0, 2.5), rng.uniform(-0.6, 0.6), rng.uniform(9.4, 10.6))
        if min_clearance(zones, p) < 0.3:
            continue
        v = (rng.uniform(2.0, 8.0), rng.gauss(0.0, 0.5), rng.gauss(0.0, 0.5))
        ref = Reference(
            (12.0, rng.gauss(0.0, 1.0), 10.0 + rng.gauss(0.0, 1.0)),
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            rng.uniform(-math.pi, math.pi),
        )
        st = VehicleState(0.0, p, v)
        out = law.step(st, ref)
        if out.tilt_relaxed or out.infeasible:
            continue
        if sum(1 for a in out.active if a.startswith("zone:")) != 3:
            continue
        # every zone row violated by the (presaturated) demand
        sat = presaturate(
            *out.accel_demand_enu_m_s2, params._t_min, params._t_max, params._tan_tilt, params.tilt_facets
        )
        viol = 0
        for z in zones:
            nx, ny, nz, b, _ = zone_row(
                z, p, v, params.zone_mode, params.h_s, params.barrier_omega_rad_s, params.zone_margin_m
            )
            if nx * sat[0] + ny * sat[1] + nz * sat[2] < b - 1e-9:
                viol += 1
        if viol == 4:
            cases.append((st, ref))
    return law.step, cases, _outer_stats(law, cases)


def _inner_case(seed: int):
    rng = random.Random(seed)
    params = DEFAULT.attitude
    cases = []
    for _ in range(STATES_PER_CASE):
        xi = (rng.gauss(0.0, 0.3), rng.gauss(0.0, 0.3), rng.uniform(-math.pi, math.pi))
        om = (rng.gauss(0.0, 1.0), rng.gauss(0.0, 1.0), rng.gauss(0.0, 0.5))
        xi_d = (xi[0] + rng.gauss(0.0, 0.05), xi[1] + rng.gauss(0.0, 0.05), xi[2] + rng.gauss(0.0, 0.05))
        cases.append((xi, om, xi_d, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), params))

    def stats() -> dict:
        sat = [any(attitude_step(*c).saturated) for c in cases]
        return {"states with the torque box active": sum(sat) / len(sat)}

    return attitude_step, cases, stats


def _update_case(seed: int):
    """The daemon's call: `PredictiveController.update(state, ref)` of the default controller
    (the offset-free law: observer, drag estimate, lag and dead-time prediction) with 4 zones,
    on a continuous flight-like sequence of samples 10 ms apart (the observer and the setpoint
    history evolve as in flight), each sample a fresh VehicleState / Reference as the telemetry
    decoder and the flight plan build them. The result is a ControlOutput with its Diagnostics,
    as the daemon receives it."""

    zones = (
        SphereZone((6.0, 0.0, 10.0), 3.0, "sphere_a"),
        SphereZone((0.0, 6.0, 12.0), 2.5, "sphere_b"),
        CylinderZone((-5.0, -4.0), 2.0, 0.0, 30.0, "cyl"),
        PolygonZone(((2.0, -8.0), (6.0, -8.0), (6.0, -4.0), (3.0, -3.0)), 0.0, 25.0, "poly"),
    )
    ctl = PredictiveController(DEFAULT, zones)
    rng = random.Random(seed)
    samples = []
    w = 0.5  # a 2 m/s circle of radius 4 m between the zones, measured with noise
    for k in range(STATES_PER_CASE):
        t = 0.01 * k
        c, s_ = math.cos(w * t), math.sin(w * t)
        p = (4.0 * c + rng.gauss(0.0, 0.05), 4.0 * s_ + rng.gauss(0.0, 0.05), 10.0 + rng.gauss(0.0, 0.02))
        v = (-2.0 * s_ + rng.gauss(0.0, 0.05), 2.0 * c + rng.gauss(0.0, 0.05), rng.gauss(0.0, 0.02))
        ref = (4.0 * c, 4.0 * s_, 10.0), (-2.0 * s_, 2.0 * c, 0.0), (-c, -s_, 0.0)
        samples.append((t, p, v, ref))
    period = 0.01 * STATES_PER_CASE
    counter = [0]
    update = ctl.update

    def make_args(i: int) -> tuple:
        # fresh records for every call, time always increasing (the sequence repeats in space)
        t, p, v, (rp, rv, ra) = samples[i % STATES_PER_CASE]
        t += period * (i // STATES_PER_CASE)
        counter[0] += 1
        return (
            VehicleState(t, p, v, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
            Reference(rp, rv, ra, 1.5707963, 0.0),
        )

    def stats() -> dict:
        probe = PredictiveController(DEFAULT, zones)
        outs = [probe.update(*make_args(i)) for i in range(STATES_PER_CASE)]
        n_active = [len(o.diagnostics.active_constraints) for o in outs]
        return {
            "mean active constraints": sum(n_active) / len(n_active),
            "states with >= 1 active": sum(1 for n in n_active if n) / len(n_active),
        }

    return update, make_args, stats


def _update_traffic_case(seed: int):
    """`_update_case` with 3 nearby aircraft as well: each call first hands the controller the
    tracks (`set_traffic`, as the daemon does every sample with its picture's tracks: the same
    records until the next report, built anew at 10 Hz, the reports 0-90 ms old) and then calls
    `update`. The aircraft fly the same circle with the vehicle, one 4.5 m ahead (its row
    active), one crossing it, one 9 m out."""
    from offboard.control.traffic import TrafficParams, TrafficTrack  # lazy: this case only

    update, make_args, _ = _update_case(seed)
    ctl = update.__self__
    params = TrafficParams()
    w = 0.5

    last: list = [None, ()]  # the report time and its tracks

    def tracks_at(t: float) -> tuple:
        t_rep = math.floor(t * 10.0) / 10.0  # reports at 10 Hz
        if t_rep == last[0]:
            return last[1]  # no new report: the picture hands over the same records
        out = []
        for k, (dphi, r, z) in enumerate(((1.2, 4.0, 10.0), (-0.6, 6.0, 10.5), (2.5, 9.0, 9.0))):
            a = w * t_rep + dphi
            sign = -1.0 if k == 1 else 1.0
            p = (r * math.cos(a), r * math.sin(a), z)
            v = (-sign * w * r * math.sin(a), sign * w * r * math.cos(a), 0.0)
            out.append(TrafficTrack(f"traffic:sys:{k + 2}", p, v, t_rep, 4.5, 0.5, 0.5))
        last[0], last[1] = t_rep, tuple(out)
        return last[1]

    def step(state, ref):
        ctl.set_traffic(tracks_at(state.t_s), params)
        return update(state, ref)

    def stats() -> dict:
        probe = PredictiveController(DEFAULT, ctl.zones)
        outs = []
        for i in range(STATES_PER_CASE):
            st, ref = make_args(i)
            probe.set_traffic(tracks_at(st.t_s), params)
            outs.append(probe.update(st, ref))
        n_traffic = [
            sum(1 for a in o.diagnostics.active_constraints if a.startswith("traffic:")) for o in outs
        ]
        return {
            "mean active traffic rows": sum(n_traffic) / len(n_traffic),
            "states with >= 1 traffic row active": sum(1 for n in n_traffic if n) / len(n_traffic),
        }

    return step, make_args, stats


#: name -> (description, builder(seed) -> (step function, argument tuples, stats))
CASES: dict[str, tuple[str, _Builder]] = {
    "update": (
        "PredictiveController.update (default: offset-free law), 4 zones, GC ON, as the daemon calls it",
        _update_case,
    ),
    "update_traffic": (
        "PredictiveController.update with 4 zones and 3 nearby aircraft (set_traffic each "
        "call, as the daemon does), GC ON",
        _update_traffic_case,
    ),
    "outer": ("PositionLaw.step: 4 zones present + tilt/thrust limits + attitude setpoint", _outer_case),
    "outer4": ("PositionLaw.step: 4 zone rows violated by u*, 3 zones active at the solution", _outer4_case),
    "inner": ("attitude_step, exact torque box", _inner_case),
}

#: cases timed with the garbage collector on, as in flight (the others time the bare law)
GC_ON_CASES = frozenset({"update", "update_traffic"})


def time_steps(
    step: Callable[..., object],
    args: list[tuple] | Callable[[int], tuple],
    n: int,
    progress: Callable[[int], None] | None = None,
    gc_on: bool = False,
    between: Callable[[], object] | None = None,
) -> list[int]:
    """Per-call wall time in ns of step(*args[i % len(args)]) for n calls (after a warm-up of
    1 % of n, at least 10 calls); `args` may be a function of the call index that builds the
    arguments (outside the timed interval). Only the call is inside the timed interval; the
    garbage collector is disabled during the loop (and restored after) unless `gc_on` (as in
    flight: a collection that falls in a call is charged to it). `between` runs before every
    timed call, outside its interval (`cache_evictor`: each call starts cold, as in flight)."""
    clock = time.perf_counter_ns
    build = args if callable(args) else None
    # `args` is a list when `build` is None (mypy cannot narrow the union through `build`)
    m = 0 if build is not None else len(args)  # type: ignore[arg-type]
    n_warm = max(n // 100, 10)
    for i in range(n_warm):
        step(*(build(i) if build is not None else args[i % m]))  # type: ignore[index]  # a list, as above
    out = [0] * n
    chunk = max(n // 20, 1)
    gc_was_enabled = gc.isenabled()
    gc.collect()
    if not gc_on:
        gc.disable()
    try:
        for i in range(n):
            a = build(n_warm + i) if build is not None else args[i % m]  # type: ignore[index]  # as above
            if between is not None:
                between()
            t0 = clock()
            step(*a)
            out[i] = clock() - t0
            if progress is not None and i % chunk == 0:
                progress(i)
    finally:
        if gc_was_enabled:
            gc.enable()
    return out


def cache_evictor(mb: int) -> Callable[[], object]:
    """A function that writes one byte in every 64-byte line of `mb` MiB of memory: run between
    two timed calls, it leaves the CPU caches holding that memory instead of the law's code and
    data, as the plant, the link and the rest of the daemon leave them between two steps in
    flight (where the step costs several times what a hot loop gives)."""
    junk = bytearray(mb << 20)
    zeros = bytes(len(junk[::64]))

    def evict() -> None:
        junk[::64] = zeros

    return evict


def percentile(sorted_ns: list[int], q: float) -> float:
    """Nearest-rank percentile (q in [0, 100]) of sorted samples."""
    k = min(len(sorted_ns) - 1, max(0, math.ceil(q / 100.0 * len(sorted_ns)) - 1))
    return float(sorted_ns[k])


def run_cases(
    names: list[str], steps: int, seed: int, show_progress: bool = True, evict_mb: int = 0
) -> dict[str, dict]:
    results = {}
    between = cache_evictor(evict_mb) if evict_mb > 0 else None
    for name in names:
        desc, builder = CASES[name]
        step, args, stats = builder(seed)

        # a bar on a terminal; off one, a plain line every 5 s (a case runs for seconds)
        bar = ProgressBar(
            steps,
            f"  {name}",
            unit="steps",
            enabled=None if show_progress else False,
            lines_every_s=5.0 if show_progress else None,
        )
        gc_on = name in GC_ON_CASES
        ns = sorted(time_steps(step, args, steps, bar.update if show_progress else None, gc_on, between))
        if show_progress:
            bar.update(steps)
        bar.close()
        results[name] = {
            "description": desc,
            "median_us": percentile(ns, 50) / 1e3,
            "p99_us": percentile(ns, 99) / 1e3,
            "max_us": ns[-1] / 1e3,
            "steps": steps,
            "states": STATES_PER_CASE if callable(args) else len(args),
            "gc": "on" if gc_on else "off",
            "evict_mb": evict_mb,
            **stats(),
        }
    return results


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "bench",
        help="time the control core per step (median, p99)",
        description=(
            "Time the control core per step: (update) what runs in flight, "
            "PredictiveController.update of the default controller (the offset-free law: "
            "observer, drag estimate, lag and dead-time prediction) with 4 zones, on fresh "
            "state and reference records 10 ms apart, garbage collector ON as in the daemon; "
            "(update_traffic) the same with 3 nearby aircraft handed over every call "
            "(set_traffic), as with `offboard run` traffic or in a fleet; "
            "(outer) the bare outer predictive position step with 4 no-fly zones present "
            "near the vehicle, tilt/thrust limits and the attitude setpoint; (outer4) the "
            "same on states where all 4 zone rows bind the demand and 3 zone constraints "
            "are active at the solution; (inner) the inner predictive attitude step with "
            "the exact torque box. outer, outer4 and inner run with the garbage collector "
            "off while timing. Prints the median, 99th percentile and maximum in "
            "microseconds over --steps calls each and how many constraints were active. "
            "With --suite: the closed-loop suite (controllers x scenarios in the SITL) "
            "instead; its options are below."
        ),
    )
    p.add_argument(
        "--steps", type=int, default=100_000, help="calls timed per case (default 100000; at least 1000)"
    )
    p.add_argument(
        "--case", choices=sorted(CASES), action="append", help="only this case (repeatable; default: all)"
    )
    p.add_argument("--seed", type=int, default=1, help="seed of the generated states (default 1)")
    p.add_argument(
        "--evict-mb",
        type=int,
        default=0,
        metavar="MiB",
        help="before every timed call, write over this many MiB of memory (outside the timed "
        "interval) so that each call starts with cold CPU caches, as a step does in flight "
        "(default 0: a hot loop; 8 covers this machine's L3; use fewer --steps, each call then "
        "costs ~0.2 ms more of wall time)",
    )
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="do not print progress to stderr (a bar on a terminal, a line every 5 s per case elsewhere)",
    )
    add_suite_arguments(p)  # the closed-loop suite (offboard/evaluation/suite.py)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "suite", False):
        if getattr(args, "px4_sitl", None):
            return run_px4_suite_from_args(args)
        return run_from_args(args)
    if getattr(args, "px4_sitl", None):
        raise ConfigError("--px4-sitl", "only goes with --suite", "add --suite")
    if args.steps < 1000:
        raise ConfigError("--steps", f"{args.steps} is too few", "give at least 1000 steps")
    if not 0 <= args.evict_mb <= 4096:
        raise ConfigError("--evict-mb", f"{args.evict_mb} MiB is out of range", "give 0 to 4096")
    names = args.case or list(CASES)
    print(
        f"offboard bench: {args.steps} steps per case, Python {platform.python_version()} "
        f"({platform.python_implementation()}), {platform.machine()}, {os.cpu_count()} CPUs, "
        f"load average {os.getloadavg()[0]:.2f}; 'update' is the daemon's call "
        "(PredictiveController.update on fresh records, garbage collector ON as in flight); "
        "the other cases time the bare laws with the garbage collector off"
        + (
            f"; {args.evict_mb} MiB written over before every call (cold caches, as in flight)"
            if args.evict_mb
            else ""
        )
    )
    show = not args.no_progress
    res = run_cases(names, args.steps, args.seed, show_progress=show, evict_mb=args.evict_mb)
    print(f"{'case':<7} {'median us':>10} {'p99 us':>9} {'max us':>9} {'gc':>3}  what")
    for name in names:
        r = res[name]
        print(
            f"{name:<7} {r['median_us']:10.2f} {r['p99_us']:9.2f} {r['max_us']:9.1f} {r['gc']:>3}  "
            f"{r['description']}"
        )
    for name in names:
        extra = {
            k: v
            for k, v in res[name].items()
            if k not in ("description", "median_us", "p99_us", "max_us", "steps", "states", "gc", "evict_mb")
        }
        print(f"  {name}: distinct states cycled: {res[name]['states']}")
        for k, v in extra.items():
            print(f"  {name}: {k}: {v:.2f}")
    return 0
