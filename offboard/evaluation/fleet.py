"""`offboard fleet`: several vehicles in the bundled SITL on one lockstep clock, each flown by
its own daemon with the others (and any intruders) as traffic.

Per vehicle i (fleet file order): a SITL instance i (system id i + 1, its own ports, its home the
fleet origin moved to the vehicle's start, so the geodetic positions on the wire agree with the
fleet frame under PX4's map projection) and a daemon flying the vehicle's mission moved into its
own frame: in a forked process of its own where that is safe (`FleetRun.daemons_in`: this
process has no other thread, as under `offboard fleet`; the daemons then run on every core, not
one interpreter), else in a thread of this process (a campaign's Ray worker). All SITLs advance together
(`sitl.clock.serve_fleet_lockstep`). What the daemons see of each other is what a MAVLink router
would forward: every other vehicle's GLOBAL_POSITION_INT (its own estimate, as PX4 sends it, with
its system id) at 10 Hz on each vehicle's link; the intruders arrive as ADSB_VEHICLE from each
vehicle's own autopilot (as PX4 forwards a transponder's traffic), 5 Hz. Fleet vehicles are
declared cooperative to each other (reciprocal share); intruders are not.

The report (`FLEET_REPORT_KEYS`): completed (all vehicles), separation_m, min_margin_m (over every
pair, vehicles and intruders, and every period: true distance minus the required one, from the
plants' truth and the intruders' tracks; >= 0: no loss), separation_losses (pair-episodes below
the required distance), vehicles (per vehicle: completed, rmse_m, max_error_m, min_clearance_m,
delay_s = its arrival at its last waypoint, counted from its arming, minus that of the same
mission flown alone, same seed), and the
closest approach. `DIR/fleet.csv`: t_s, vehicle, e_m, n_m, u_m of every vehicle (and intruder)
at every control period, t_s from the fleet's start.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import multiprocessing
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from offboard.control.traffic import TrafficParams
from offboard.daemon.runner import run_mission
from offboard.errors import ConfigError
from offboard.evaluation.controllers import controller_params_for
from offboard.evaluation.sim import _daemon_options, _report, _Setup
from offboard.evaluation.sim_config import SimConfig
from offboard.evaluation.sitl_host import PlantRecorder, _plant_done, _sitl_config, flight_end_s, preboot
from offboard.frames import unproject_ne
from offboard.link.address import parse_connection
from offboard.link.transport import MavlinkTransport
from offboard.mission.fleet import Fleet, FleetVehicle, Intruder
from sitl.autopilot import OFFBOARD
from sitl.clock import serve_fleet_lockstep
from sitl.server import Sitl

#: the fleet frame's geodetic origin (PX4 SITL's default home)
FLEET_ORIGIN = (47.397742, 8.545594, 488.0)
FLEET_REPORT_KEYS = (
    "completed",
    "separation_m",
    "min_margin_m",
    "separation_losses",
    "vehicles",
    "closest",
    "fleet",
    "profile",
    "seed",
    "deconfliction",
    "sim_time_s",
    "wall_time_s",
    "realtime_factor",
)
VEHICLE_REPORT_KEYS = ("completed", "rmse_m", "max_error_m", "min_clearance_m", "delay_s", "exit_reason")
_TRAFFIC_PERIOD_S = 0.1
_ADSB_PERIOD_S = 0.2
#: ADSB_FLAGS: coords, altitude, heading, velocity, vertical velocity valid; simulated
_ADSB_FLAGS = 1 | 2 | 4 | 8 | 512 | 64


@dataclass(frozen=True)
class FleetRun:
    """How to fly a fleet. `traffic`: the law's traffic settings (its separation_m is replaced by
    the fleet file's); `solo`: also fly each mission alone for `delay_s`."""

    profile: str | None = None
    seed: int = 0
    deconfliction: bool = True
    log_dir: Path | None = None
    traffic: TrafficParams = field(default_factory=TrafficParams)
    solo: bool = True
    dynamics: str = "rigid"
    timeout_s: float = 900.0
    #: False: each SITL's ground-station link (its datagrams go to a sink) streams only its
    #: HEARTBEAT (`--no-gcs-streams`; the same flights)
    gcs_streams: bool = True
    #: where the daemons run: "process" (one forked process each), "thread" (threads of this
    #: process) or "auto": processes where forking is safe (`_can_fork`), else threads. The same
    #: flights either way (the lockstep clock paces them)
    daemons_in: str = "auto"

    def __post_init__(self) -> None:
        if self.daemons_in not in ("auto", "process", "thread"):
            raise ConfigError(
                "FleetRun.daemons_in", f"unknown {self.daemons_in!r}", "choose auto, process or thread"
            )


@dataclass
class FleetResult:
    report: dict[str, Any]
    #: (t_s, name, e, n, u) rows of fleet.csv
    rows: list[tuple[float, str, float, float, float]]
    closest: tuple[float, str, str, float] | None


def _home(start_m: tuple[float, float, float]) -> tuple[float, float]:
    return unproject_ne(start_m[1], start_m[0], FLEET_ORIGIN[0], FLEET_ORIGIN[1])


class _Vehicle:
    """One SITL + daemon of the fleet."""

    def __init__(
        self, i: int, fv: FleetVehicle, run: FleetRun, fleet: Fleet, sysids: tuple[int, ...]
    ) -> None:
        self.i, self.fv = i, fv
        self.sysid = i + 1
        self.config = SimConfig(
            mission=str(fv.mission_path),
            seed=run.seed * 1000 + i,
            profile=run.profile,
            dynamics=run.dynamics,
            log_dir=(run.log_dir / fv.name) if run.log_dir is not None else None,
            gcs_streams=run.gcs_streams,
        )
        self.link = MavlinkTransport(parse_connection("udpin://127.0.0.1:0"))
        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.bind(("127.0.0.1", 0))
        bound = self.link.local_address
        assert bound is not None
        lat, lon = _home(fv.start_m)
        cfg = dataclasses.replace(
            _sitl_config(self.config, bound[1], self.sink.getsockname()[1]),
            instance=i,
            home_lat_deg=lat,
            home_lon_deg=lon,
            home_alt_m=FLEET_ORIGIN[2],
        )
        self.sitl = Sitl(cfg)
        self.recorder = PlantRecorder(self.sitl.sim, None)
        self.sitl.start()
        preboot(self.sitl, bound[1], self.sink.getsockname()[1])
        log_dir = self.config.log_dir
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)
        traffic = (
            dataclasses.replace(run.traffic, separation_m=fleet.separation_m) if run.deconfliction else None
        )
        options = dataclasses.replace(
            _daemon_options(self.config, log_dir),
            sysid=self.sysid,
            traffic=traffic,
            cooperative_sysids=tuple(s for s in sysids if s != self.sysid),
        )
        self.setup = _Setup(
            mission=fv.mission,
            zones=tuple(fv.mission.zones),
            factory=None,
            params=controller_params_for(self.config),
            log_dir=log_dir,
            options=options,
            expected_s=0.0,
        )
        self.result: Any = None
        #: why the daemon failed ("ValueError: ..."), from its thread or its process
        self.error: str | None = None
        self.thread = threading.Thread(target=self._fly, name=f"daemon-{fv.name}", daemon=True)
        self.proc: Any = None  # the daemon's process (`start(in_process=True)`)
        self._conn: Any = None  # the read end of its pipe: ("result", Result) or ("error", text)
        #: the daemon's process has sent its result or ended (either lasts: seen once, kept)
        self._ended = False
        self.was_offboard = False

    def _fly(self) -> None:
        try:
            self.result = run_mission(
                self.link, self.setup.mission, None, self.setup.options, controller_params=self.setup.params
            )
        except BaseException as exc:  # reported by the fleet, never lost in the thread
            self.error = f"{type(exc).__name__}: {exc}"

    def start(self, in_process: bool) -> None:
        """Start the daemon: in a forked process that sends its result back through a pipe, or
        in a thread."""
        if not in_process:
            self.thread.start()
            return
        ctx = multiprocessing.get_context("fork")
        r, w = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(
            target=_daemon_process,
            args=(w, self.link, self.setup.mission, self.setup.options, self.setup.params),
            name=f"daemon-{self.fv.name}",
            daemon=True,
        )
        self.proc.start()
        w.close()
        self._conn = r

    def running(self) -> bool:
        """The daemon has not finished (a process whose result is in the pipe has). The fleet's
        clock asks this of every vehicle several times a period: one `select` on the pipe
        (readable once the result is in it, or at its end-of-file when the process has ended
        without one: the child holds its only write end), ~1.1 us on the 2-core VM against
        ~5.2 us for `Connection.poll` (a selector built and closed each call) and
        `Process.is_alive` (a `waitpid`); an end, once seen, is kept."""
        if self.proc is None:
            return self.thread.is_alive()
        if not self._ended:
            self._ended = bool(select.select([self._conn], [], [], 0.0)[0])
        return not self._ended

    def finish(self, timeout_s: float) -> None:
        """Wait for the daemon's end; a process's result (or its error) is read back here."""
        if self.proc is None:
            self.thread.join(timeout=timeout_s)
            return
        try:
            if self._conn.poll(timeout_s):
                kind, value = self._conn.recv()
                if kind == "result":
                    self.result = value
                else:
                    self.error = str(value)
            else:
                self.error = f"the daemon's process sent no result within {timeout_s:g} s"
        except (EOFError, OSError):
            self.error = f"the daemon's process ended without a result (exit code {self.proc.exitcode})"
        finally:
            self.proc.join(timeout=5.0)
            if self.proc.is_alive():
                self.proc.kill()
                self.proc.join(timeout=5.0)
            self._conn.close()

    def awaited(self) -> bool:
        """The clock waits for this vehicle's setpoint: its daemon runs and has not left
        OFFBOARD after flying in it (then the autopilot flies alone: hold or land)."""
        if not self.running():
            return False
        offboard = self.sitl.sim.mode == OFFBOARD
        if offboard:
            self.was_offboard = True
        return offboard or not self.was_offboard

    def truth_fleet(self) -> tuple[float, float, float]:
        p = self.sitl.sim.state.p_enu_m
        s = self.fv.start_m
        return (s[0] + p[0], s[1] + p[1], s[2] + p[2])

    def global_position_int(self) -> bytes:
        """This vehicle's GLOBAL_POSITION_INT as its autopilot sends it (its estimate): the
        SITL's own frame, framed on its ground-station link (whose datagrams go to a sink, so
        the sequence numbers it uses up are nobody's)."""
        return bytes(self.sitl._encode(self.sitl.gcs, "GLOBAL_POSITION_INT"))

    def close(self) -> None:
        if self.proc is not None and self.proc.is_alive():  # an error in the fleet: stop it
            self.proc.kill()
            self.proc.join(timeout=5.0)
        self.link.close()
        self.sink.close()


def _daemon_process(conn: Any, link: Any, mission: Any, options: Any, params: Any) -> None:
    """A fleet daemon's forked process: fly, then send ("result", Result) or ("error", text)."""
    try:
        result = run_mission(link, mission, None, options, controller_params=params)
        conn.send(("result", result))
    except BaseException as exc:  # the parent reports it; nothing may be lost in the child
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def _can_fork() -> bool:
    """Forking is safe here: the platform has it, this process runs no other thread (a child
    forked beside a running thread can inherit a lock that thread holds) and may have children
    (a daemonic worker process may not)."""
    return (
        "fork" in multiprocessing.get_all_start_methods()
        and threading.active_count() == 1
        and not multiprocessing.current_process().daemon
    )


def _adsb(encoder: Any, k: int, intr: Intruder, p: tuple[float, float, float]) -> bytes:
    lat, lon = unproject_ne(p[1], p[0], FLEET_ORIGIN[0], FLEET_ORIGIN[1])
    ve, vn, vu = intr.velocity_m_s
    hdg = math.degrees(math.atan2(ve, vn)) % 360.0
    msg = mavlink2.MAVLink_adsb_vehicle_message(
        0xC00000 + k,
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        1,  # ADSB_ALTITUDE_TYPE_GEOMETRIC
        int(round((FLEET_ORIGIN[2] + p[2]) * 1000)),
        int(round(hdg * 100)) % 36000,
        int(round(math.hypot(ve, vn) * 100)),
        int(round(vu * 100)),
        f"INTR{k}".encode(),
        14,  # ADSB_EMITTER_TYPE_UAV
        0,
        _ADSB_FLAGS,
        0,
    )
    return bytes(msg.pack(encoder))


def _separation(rows: list[tuple[float, str, float, float, float]], fleet: Fleet) -> _Separation:
    """The separation over the record `rows` (one row per member and period, period by period)."""
    sep = _Separation()
    by_period: dict[float, list[tuple[str, tuple[float, float, float]]]] = {}
    for t, name, e, n, u in rows:
        by_period.setdefault(t, []).append((name, (e, n, u)))
    for t, members in by_period.items():  # in period order (dicts keep insertion order)
        sep.update(t, members, fleet.required_m)
    return sep


class _Separation:
    """Distances between every pair at every period: the smallest margin and the episodes."""

    def __init__(self) -> None:
        self.min_margin = math.inf
        self.closest: tuple[float, str, str, float] | None = None
        self.losses = 0
        self._below: set[tuple[str, str]] = set()

    def update(
        self, t: float, members: list[tuple[str, tuple[float, float, float]]], required: Callable
    ) -> None:
        for a in range(len(members)):
            na, pa = members[a]
            for b in range(a + 1, len(members)):
                nb, pb = members[b]
                d = math.dist(pa, pb)
                m = d - required(na, nb)
                if m < self.min_margin:
                    self.min_margin = m
                    self.closest = (t, na, nb, d)
                key = (na, nb)
                if m < 0.0:
                    if key not in self._below:
                        self._below.add(key)
                        self.losses += 1
                else:
                    self._below.discard(key)


def _fly_fleet(fleet: Fleet, run: FleetRun, progress: Callable[[float], None] | None = None):
    """Fly `fleet` once; returns (vehicles, rows, separation, t0, t_end, wall_s, stalls): stalls
    = the lockstep periods stepped on a wall-clock stall, without every daemon's setpoint (a
    starved or stopped process: 0 in a healthy run, whose flight is then a function of the seed)."""
    sysids = tuple(i + 1 for i in range(len(fleet.vehicles)))
    vehicles: list[_Vehicle] = []
    try:
        for i, fv in enumerate(fleet.vehicles):
            vehicles.append(_Vehicle(i, fv, run, fleet, sysids))
        rows: list[tuple[float, str, float, float, float]] = []
        clock: dict[str, Any] = {"t0": None, "n": 0}
        traffic_every = max(1, round(_TRAFFIC_PERIOD_S / vehicles[0].sitl.period_s))
        adsb_every = max(1, round(_ADSB_PERIOD_S / vehicles[0].sitl.period_s))
        adsb_enc = [mavlink2.MAVLink(None, srcSystem=v.sysid, srcComponent=1) for v in vehicles]

        def before_emit_for(v: _Vehicle) -> Callable[[Any], None]:
            def hook(sitl: Any) -> None:
                t0 = clock["t0"]
                if t0 is None:
                    return
                n = clock["n"]
                if n % traffic_every == 0:
                    for o in vehicles:
                        if o is not v:
                            sitl.offboard.send(o.global_position_int())
                if fleet.intruders and n % adsb_every == 0:
                    t_rel = sitl.sim.t_s - t0
                    for k, intr in enumerate(fleet.intruders):
                        p = intr.position_at(t_rel)
                        if p is not None:
                            sitl.offboard.send(_adsb(adsb_enc[v.i], k, intr, p))

            return hook

        for v in vehicles:
            v.sitl.before_emit = before_emit_for(v)
        in_process = run.daemons_in == "process" or (run.daemons_in == "auto" and _can_fork())
        for v in vehicles:
            v.start(in_process)
        t_start = time.monotonic()

        def on_period(t: float) -> None:
            if clock["t0"] is None:
                clock["t0"] = t - vehicles[0].sitl.period_s
            t_rel = t - clock["t0"]
            clock["n"] += 1
            for v in vehicles:
                rows.append((t_rel, v.fv.name, *v.truth_fleet()))
            for intr in fleet.intruders:
                q = intr.position_at(t_rel)
                if q is not None:
                    rows.append((t_rel, intr.name, *q))
            if progress is not None and clock["n"] % 50 == 0:
                progress(t_rel)

        def should_stop() -> bool:
            if time.monotonic() - t_start > run.timeout_s:
                return True
            return not any(v.running() for v in vehicles)

        stats: dict[str, int] = {}
        serve_fleet_lockstep(
            [v.sitl for v in vehicles], lambda i: vehicles[i].awaited(), should_stop, on_period, stats=stats
        )
        for v in vehicles:
            v.finish(30.0)
        wall_s = time.monotonic() - t_start
        t0 = clock["t0"] if clock["t0"] is not None else vehicles[0].sitl.sim.t_s
        # the last vehicle's end (disarm or last setpoint): a function of the seed, unlike the
        # clock's reading when the last daemon thread is seen to have stopped
        t_end = max(flight_end_s(v.sitl.sim) for v in vehicles) - t0
        # the record ends there too: the clock runs on until the last daemon is seen to have
        # stopped, a number of periods set by the machine's load (the vehicles hold meanwhile)
        rows = [r for r in rows if r[0] <= t_end + 1e-6]
        return vehicles, rows, _separation(rows, fleet), t0, t_end, wall_s, stats.get("stalled_periods", 0)
    finally:
        for v in vehicles:
            v.sitl.stop()
            v.close()


#: a vehicle has arrived when its estimate is this close to its mission's last waypoint (m)
ARRIVED_M = 0.5


def _arrival_s(v: _Vehicle, t0: float) -> float:
    """Seconds from the vehicle's arming to its arrival: the first sample of its mission whose
    estimate is within ARRIVED_M of the mission's last waypoint (the reference runs on its own
    timeline, so a vehicle that yielded arrives late); the flight's end if it never did."""
    sim = v.sitl.sim
    armed = sim.armed_at_s if sim.armed_at_s >= 0.0 else t0
    wps = v.fv.mission.waypoints
    records = getattr(v.result, "records", None) or ()
    if wps:
        gx, gy, gz = wps[-1].position_enu_m
        for r in records:
            if r.plan == "mission" and math.dist((r.p_e_m, r.p_n_m, r.p_u_m), (gx, gy, gz)) < ARRIVED_M:
                return float(r.t_s) - armed
    return flight_end_s(sim) - armed


def _vehicle_report(v: _Vehicle, t0: float, wall_s: float) -> tuple[dict[str, Any], float]:
    """(the vehicle's report entry, its arrival time from arming (`_arrival_s`), which the same
    mission flown alone is compared with)."""
    done_t = _arrival_s(v, t0)
    if v.result is None:
        reason = f"daemon failed: {v.error}" if v.error else "daemon did not finish"
        return {
            "completed": False,
            "rmse_m": None,
            "max_error_m": None,
            "min_clearance_m": None,
            "delay_s": None,
            "exit_reason": reason,
        }, done_t
    done = _plant_done(v.sitl, v.recorder)
    rep = _report(v.config, v.setup, v.result, done, v.link, wall_s).report.to_dict()
    return {
        "completed": bool(rep["completed"]),
        "rmse_m": rep["rmse_m"],
        "max_error_m": rep["max_error_m"],
        "min_clearance_m": rep["min_clearance_m"],
        "delay_s": None,
        "exit_reason": rep["exit_reason"],
    }, done_t


def run_fleet(
    fleet: Fleet, run: FleetRun, progress: Callable[[str, float], None] | None = None
) -> FleetResult:
    """Fly `fleet` (and, with `run.solo`, each of its missions alone) and report."""

    def fleet_progress(t: float) -> None:
        if progress is not None:
            progress("fleet", t)

    vehicles, rows, sep, t0, t_end, wall_s, stalls = _fly_fleet(fleet, run, fleet_progress)
    entries: dict[str, dict[str, Any]] = {}
    done_at: dict[str, float] = {}
    for v in vehicles:
        entries[v.fv.name], done_at[v.fv.name] = _vehicle_report(v, t0, wall_s)
    if run.solo:
        for fv in fleet.vehicles:
            alone = dataclasses.replace(fleet, vehicles=(fv,), intruders=())
            solo_run = dataclasses.replace(run, log_dir=None, solo=False)
            if progress is not None:
                progress(f"{fv.name} alone", 0.0)
            sv, _, _, s0, _, s_wall, s_stalls = _fly_fleet(alone, solo_run)
            stalls += s_stalls
            _, solo_t = _vehicle_report(sv[0], s0, s_wall)
            if entries[fv.name]["completed"]:
                entries[fv.name]["delay_s"] = round(done_at[fv.name] - solo_t, 3)
    if run.log_dir is not None:
        write_fleet_csv(run.log_dir / "fleet.csv", rows)
    closest = sep.closest
    report = {
        "completed": all(e["completed"] for e in entries.values()),
        "separation_m": fleet.separation_m,
        "min_margin_m": None if not math.isfinite(sep.min_margin) else round(sep.min_margin, 4),
        "separation_losses": sep.losses,
        "vehicles": entries,
        "closest": None
        if closest is None
        else {
            "t_s": round(closest[0], 3),
            "pair": [closest[1], closest[2]],
            "distance_m": round(closest[3], 4),
        },
        "fleet": fleet.name,
        "profile": vehicles[0].config.plant_profile,
        "seed": run.seed,
        "deconfliction": run.deconfliction,
        "sim_time_s": round(t_end, 3),
        "wall_time_s": round(wall_s, 3),
        "realtime_factor": round(t_end / wall_s, 3) if wall_s > 0 else None,
        # periods the clock stepped on a wall-clock stall (the fleet's and the solo flights'):
        # 0 unless a process was starved or stopped; then the figures above are not the seed's
        "lockstep_stalls": stalls,
    }
    return FleetResult(report, rows, closest)


def write_fleet_csv(path: Path, rows: list[tuple[float, str, float, float, float]]) -> None:
    """fleet.csv: t_s, vehicle, e_m, n_m, u_m (fleet frame, the plants' truth)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "vehicle", "e_m", "n_m", "u_m"])
        for t, name, e, n, u in rows:
            w.writerow([f"{t:.3f}", name, f"{e:.4f}", f"{n:.4f}", f"{u:.4f}"])


def plot_fleet(result: FleetResult, fleet: Fleet, path: Path) -> None:
    """Top view (east, north) of every track, the starts, and the closest approach."""
    import matplotlib  # optional: the plot extra

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # optional: the plot extra

    tracks: dict[str, list[tuple[float, float]]] = {}
    for _, name, e, n, _u in result.rows:
        tracks.setdefault(name, []).append((e, n))
    fig, ax = plt.subplots(figsize=(7, 7))
    intruders = {i.name for i in fleet.intruders}
    for name, pts in tracks.items():
        xs, ys = zip(*pts)
        ax.plot(xs, ys, "--" if name in intruders else "-", label=name)
        ax.plot(xs[0], ys[0], "o", color=ax.lines[-1].get_color())
    c = result.closest
    if c is not None:
        t, a, b, d = c
        pa = min((r for r in result.rows if r[1] == a), key=lambda r: abs(r[0] - t))
        pb = min((r for r in result.rows if r[1] == b), key=lambda r: abs(r[0] - t))
        ax.plot([pa[2], pb[2]], [pa[3], pb[3]], "k-", lw=2)
        ax.annotate(f"closest {d:.2f} m at {t:.1f} s", ((pa[2] + pb[2]) / 2, (pa[3] + pb[3]) / 2))
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal")
    ax.grid(True)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{fleet.name}: separation {fleet.separation_m:g} m")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


__all__ = ["FLEET_REPORT_KEYS", "FleetResult", "FleetRun", "plot_fleet", "run_fleet", "write_fleet_csv"]
