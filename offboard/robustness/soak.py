"""Soak: one long lockstep flight looping the default mission (`offboard faults soak`).

The default mission's trajectory is flown forwards and then backwards, again and again (a
"ping-pong" loop: p(t) for the first pass, p(2D - t) on the way back, so position and velocity
stay continuous at the turns, where the mission is at rest), for the asked simulated time, by the
daemon against the bundled SITL over loopback UDP (`offboard.robustness.reliability.Flight`, lockstep,
records off). Every `sample_every_s` of simulated time the process's resident memory
(/proc/self/statm) and the median controller step time of the last interval are sampled.

A soak shorter than one sample (`SAMPLE_EVERY_S`, 5 simulated minutes) has nothing to judge
memory by: `run_soak` refuses it (a ConfigError naming `--sim-hours` and the minimum), and a
verdict without samples (the flight ended before the first) says so.

Verdict: the flight completes (lands at the end), no zone is entered, and neither memory nor
per-step cost grows beyond noise: the last quarter's median vs the first quarter's (of the
samples after `WARMUP_S`, while the daemon's bounded statistics window fills) within
`MEM_GROWTH_MAX_MB` and `STEP_GROWTH_MAX` x.
"""

from __future__ import annotations

import dataclasses
import math
import os
import statistics
import time
from dataclasses import dataclass, field
from typing import Any, TextIO

from offboard.control.types import Reference
from offboard.errors import ConfigError
from offboard.evaluation.progress import ProgressBar
from offboard.evaluation.sim import load_sim_mission
from offboard.robustness.reliability import Flight

MEM_GROWTH_MAX_MB = 5.0
STEP_GROWTH_MAX = 1.5
#: samples before this much simulated time are warm-up: the daemon's statistics window
#: (offboard.daemon.core.STATS_WINDOW = 100,000 steps, 16.7 min at 100 Hz) is still filling
WARMUP_S = 1200.0
#: simulated seconds between two samples of memory and step time
SAMPLE_EVERY_S = 300.0


class PingPong:
    """A trajectory looped forwards/backwards for `duration_s`."""

    def __init__(self, inner: Any, duration_s: float) -> None:
        self._inner = inner
        self._d = float(inner.duration_s)
        self.duration_s = float(duration_s)
        self.start_enu_m = inner.sample(0.0).p_enu_m
        self.waypoint_count = getattr(inner, "waypoint_count", 1)

    def _local(self, t_s: float) -> tuple[float, bool]:
        t = min(max(t_s, 0.0), self.duration_s)
        k, r = divmod(t, self._d)
        backwards = int(k) % 2 == 1
        return (self._d - r if backwards else r), backwards

    def sample(self, t_s: float):
        tau, back = self._local(t_s)
        r = self._inner.sample(tau)
        if not back:
            return r
        v = tuple(-x for x in r.v_enu_m_s)
        return Reference(r.p_enu_m, v, r.a_enu_m_s2, r.yaw_enu_rad, -r.yaw_rate_enu_rad_s)

    @property
    def end_enu_m(self):
        return self.sample(self.duration_s).p_enu_m

    def waypoint_index(self, t_s: float) -> int:
        fn = getattr(self._inner, "waypoint_index", None)
        return int(fn(self._local(t_s)[0])) if fn else 1


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


@dataclass
class SoakResult:
    sim_s: float
    wall_s: float
    completed: bool
    exit: str
    min_clearance_m: float
    samples: list = field(default_factory=list)  # (sim_s, rss_mb, median_step_us, steps)

    def _quarters(self, idx: int) -> tuple[float, float]:
        s = [x for x in self.samples if x[0] >= WARMUP_S] or self.samples
        q = max(1, len(s) // 4)
        first = statistics.median(x[idx] for x in s[:q])
        last = statistics.median(x[idx] for x in s[-q:])
        return first, last

    @property
    def ok(self) -> bool:
        if not self.samples:
            return False
        m0, m1 = self._quarters(1)
        s0, s1 = self._quarters(2)
        return (
            self.completed
            and self.min_clearance_m > 0
            and m1 - m0 <= MEM_GROWTH_MAX_MB
            and s1 <= STEP_GROWTH_MAX * s0
        )

    def lines(self) -> list[str]:
        out = [
            f"soak: {self.sim_s / 3600:.2f} h simulated in {self.wall_s:.0f} s wall "
            f"({self.sim_s / max(self.wall_s, 1e-9):.1f}x real time); exit: {self.exit}; "
            f"min clearance {self.min_clearance_m:+.2f} m"
        ]
        if self.samples:
            m0, m1 = self._quarters(1)
            s0, s1 = self._quarters(2)
            out.append(
                f"memory (RSS) first quarter {m0:.1f} MB, last quarter {m1:.1f} MB "
                f"(growth {m1 - m0:+.1f} MB, limit {MEM_GROWTH_MAX_MB:g})"
            )
            out.append(
                f"controller step median first quarter {s0:.1f} us, last quarter {s1:.1f} us "
                f"(ratio {s1 / s0:.2f}, limit {STEP_GROWTH_MAX:g})"
            )
            out.append(
                "samples (sim min, RSS MB, step median us): "
                + "; ".join(f"{x[0] / 60:.0f} {x[1]:.1f} {x[2]:.0f}" for x in self.samples)
            )
        else:
            out.append(
                f"no memory sample: the flight ended after {self.sim_s / 60:.1f} simulated min, "
                f"before the first sample (every {SAMPLE_EVERY_S / 60:g} min), so memory and step "
                "time could not be judged"
            )
        out.append("soak: " + ("PASS" if self.ok else "FAIL"))
        return out


def run_soak(
    sim_s: float, seed: int = 0, sample_every_s: float = SAMPLE_EVERY_S, progress: TextIO | None = None
) -> SoakResult:
    if not sim_s >= sample_every_s:
        raise ConfigError(
            "--sim-hours",
            f"{sim_s / 3600:g} h is shorter than one memory sample ({sample_every_s / 60:g} "
            "simulated minutes), so the soak could judge nothing",
            f"give at least {sample_every_s / 3600:.3g} h; 1 h (the default) gives "
            f"{int(3600 // sample_every_s)} samples",
        )
    base = load_sim_mission("default")
    mission = dataclasses.replace(base, trajectory=PingPong(base.trajectory, sim_s))
    # a 200 Ah battery: the soak is about the software, not about the battery failsafe (which a
    # 5 Ah pack triggers after ~16 simulated minutes)
    flight = Flight(
        mission=mission, seed=seed, keep_records=False, timeout_s=sim_s + 3600.0, battery_mah=200_000.0
    )
    t0 = time.perf_counter()
    bar = None if progress is None else ProgressBar(sim_s / 60.0, "soak", unit="min", stream=progress)
    flight.start()
    samples: list = []
    next_t = sample_every_s
    while flight.daemon_thread.is_alive():
        if not flight.wait(lambda: flight.sitl.sim.t_s >= next_t, 3600.0):  # noqa: B023 -- waited on at once
            break
        d = getattr(flight, "daemon", None)
        steps = list(d._steps)[-2000:] if d is not None else []  # the latest steps
        med = statistics.median(steps) * 1e6 if steps else math.nan
        samples.append((flight.sitl.sim.t_s, rss_mb(), med, len(steps)))
        if bar is not None:
            bar.update(flight.sitl.sim.t_s / 60.0)
            bar.note(
                f"soak: {flight.sitl.sim.t_s / 60:.0f} min simulated, RSS {samples[-1][1]:.1f} MB, "
                f"step {med:.0f} us"
            )
        next_t += sample_every_s
    if bar is not None:
        bar.close()
    res = flight.finish(timeout_s=600.0)
    wall = time.perf_counter() - t0
    samples = [s for s in samples if s[3] > 0]
    return SoakResult(
        sim_s=flight.sitl.sim.t_s,
        wall_s=wall,
        completed=res.completed,
        exit=f"{res.exit_reason.value}: {res.detail}",
        min_clearance_m=flight.sitl.min_clearance_m,
        samples=samples,
    )
