"""The bundled SITL hosted for `offboard sim`: its configuration from a `SimConfig`, the plant
recording (`PlantRecorder`), the autopilot's boot before the daemon starts (`preboot`), the
offboard-link streams the daemon does not read switched off over its own link (`trim_streams`,
`ReplayLink`), and the SITL serving in a thread of this process (`_SitlThread`) or in a spawned
worker process (`_SitlProcess`). Either way it is the SITL's own `serve_forever()` (its lockstep
clock with `sitl.clock.SIM_FREE_RUN`), what `sitl --clock lockstep` runs."""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from offboard.control.params import PRESETS as CORE_PRESETS
from offboard.evaluation.controllers import _split_overrides
from offboard.evaluation.sim_config import CONTROL_PERIOD_S, SimConfig
from offboard.evaluation.sim_report import _fault_counters
from offboard.frames import quat_to_euler_zyx, vec3
from offboard.link.messages import command_long
from sitl import autopilot as ap
from sitl.clock import SIM_FREE_RUN
from sitl.disturbances import WindParams
from sitl.profiles import profile_defaults, sim_config
from sitl.sensors import NO_NOISE
from sitl.server import Sitl, SitlConfig


class PlantRecorder:
    """Samples the SITL plant after every inner-loop step (what it applied, when armed):
    t_s, torque (FLU, N*m: what the actuators applied, after the plant's own clamp, not what the
    inner law asked for), measured Euler attitude, attitude setpoint (Euler), thrust (N).
    Uses the SITL's public views only: the `after_inner_step` hook (and `after_inner_steps`,
    the same rows for several steps at once), `torque_applied_flu_nm`,
    `attitude_setpoint_q_enu_flu` and `thrust_setpoint_norm`."""

    def __init__(self, sim: Any, on_time: Callable[[float], None] | None = None) -> None:
        q2e = quat_to_euler_zyx
        self.sim = sim
        self.rows: list[tuple] = []
        append = self.rows.append
        thrust_max_n = sim.model.thrust_max_n
        # The setpoint's Euler angles, converted once per setpoint: the plant publishes the
        # setpoint as an immutable tuple that changes at most once per control period or outer
        # step, and this hook runs after each of the 4 inner steps of a period (1.3 us a
        # conversion, a fifth of this hook's cost).
        sp_q: Any = None
        sp_euler: tuple = ()

        def recorded(sim: Any) -> None:
            nonlocal sp_q, sp_euler
            if sim.armed:
                q = sim.attitude_setpoint_q_enu_flu
                if q is not sp_q:
                    sp_q, sp_euler = q, q2e(q)
                append(
                    (
                        sim.t_s,
                        *sim.torque_applied_flu_nm,
                        *sim.state.euler_rad,
                        *sp_euler,
                        sim.thrust_setpoint_norm * thrust_max_n,
                    )
                )
            if on_time is not None:
                on_time(sim.t_s)

        def recorded_steps(sim: Any, steps: list[list[float]]) -> None:
            # several steps on one setpoint (the rigid plant's compiled steps): rows of the
            # same numbers (time, applied torque, Euler angles), the setpoint's once
            nonlocal sp_q, sp_euler
            if sim.armed:
                q = sim.attitude_setpoint_q_enu_flu
                if q is not sp_q:
                    sp_q, sp_euler = q, q2e(q)
                thrust_n = sim.thrust_setpoint_norm * thrust_max_n
                for r in steps:
                    append((r[0], r[1], r[2], r[3], r[4], r[5], r[6], *sp_euler, thrust_n))
            if on_time is not None:
                on_time(sim.t_s)

        sim.after_inner_step = recorded
        sim.after_inner_steps = recorded_steps


def _sitl_config(config: SimConfig, remote_port: int, gcs_remote_port: int):
    sitl_over = _split_overrides(config).get("sitl", {})
    rho = sitl_over.get("rho_s", CORE_PRESETS[config.preset_name].attitude.rho_s)
    profile = config.plant_profile
    model = None
    if config.mass_scale != 1.0:
        base = profile_defaults(profile).get("model") or ap.SimConfig().model
        model = dataclasses.replace(base, mass_kg=base.mass_kg * config.mass_scale)
    wind = None if config.wind_enu_m_s is None else WindParams(mean_enu_m_s=vec3(config.wind_enu_m_s))
    # the paper's thrust/torque disturbances belong to the paper's plant only
    sim_cfg = sim_config(
        profile,
        dynamics=config.dynamics,
        attitude_controller=config.inner_controller,
        rho_s=float(rho),
        disturbances=config.disturbances if profile == "paper" else False,
        gyro=None if config.disturbances else NO_NOISE,  # None: the profile's gyro (px4-sih: SIH's)
        seed=int(config.seed),
        faults=config.faults,
        model=model,
        wind=wind,
    )
    return SitlConfig(
        sim=sim_cfg,
        offboard_port=0,
        offboard_remote_port=remote_port,
        gcs_port=0,
        gcs_remote_port=gcs_remote_port,
        signing_key=config.signing_key,
        clock="realtime" if config.realtime else "lockstep",
        lockstep_period_s=CONTROL_PERIOD_S,
        free_run=SIM_FREE_RUN,
        gcs_streams=config.gcs_streams,
    )


#: Streams of the SITL's offboard link that the daemon does not read (name -> message id). In a
#: lockstep sim they are switched off with SET_MESSAGE_INTERVAL(id, -1) ("disabled", which PX4
#: honours too) over the daemon's own link before the daemon starts: decoding them costs the
#: daemon ~90 us each in pymavlink, about half of its work per step. `trim_streams=False`
#: (`offboard sim --all-streams`) keeps PX4's full onboard stream set.
UNUSED_STREAMS: dict[str, int] = {
    "ATTITUDE": 30,
    "GLOBAL_POSITION_INT": 33,
    "ODOMETRY": 331,
    "ATTITUDE_TARGET": 83,
    "VFR_HUD": 74,
    "GPS_RAW_INT": 24,
}


def trim_streams(link: Any, sysid: int = 1, timeout_s: float = 2.0) -> tuple[tuple[str, ...], list]:
    """Disable UNUSED_STREAMS on the autopilot's link with SET_MESSAGE_INTERVAL(-1), waiting for
    each COMMAND_ACK on `link`. Returns (names acknowledged as ACCEPTED, the last HEARTBEAT
    received, as a one-element list, or empty) so that the caller can hand that heartbeat on to
    the daemon (see `ReplayLink`). Other messages received meanwhile are dropped."""
    heartbeat: list = []
    deadline = link.now() + timeout_s
    while not heartbeat and link.now() < deadline:  # learn the autopilot's address
        for msg, t in link.poll(0.05):
            if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == sysid:
                heartbeat = [(msg, t)]
    if not heartbeat:
        return (), []
    link.set_target(sysid)
    done: list[str] = []
    for name, msgid in UNUSED_STREAMS.items():
        link.send(command_long(sysid, 1, 511, 0, (float(msgid), -1.0)))
        deadline = link.now() + timeout_s
        acked = False
        while not acked and link.now() < deadline:
            for msg, t in link.poll(0.05):
                kind = msg.get_type()
                if kind == "HEARTBEAT" and msg.get_srcSystem() == sysid:
                    heartbeat = [(msg, t)]
                elif kind == "COMMAND_ACK" and msg.command == 511 and not acked:
                    acked = True
                    if msg.result == 0:
                        done.append(name)
        if not acked:
            break
    return tuple(done), heartbeat


class ReplayLink:
    """A `Link` that first delivers `first` (messages already read from `link`, e.g. the
    autopilot's HEARTBEAT) and then everything `link` delivers; all else is `link`'s."""

    def __init__(self, link: Any, first: list) -> None:
        self._link = link
        self._first = list(first)

    def poll(self, timeout_s: float) -> list:
        if self._first:
            out, self._first = self._first, []
            return out
        return self._link.poll(timeout_s)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._link, name)


def preboot(sitl: Any, daemon_port: int, sink_port: int) -> None:
    """Run the autopilot's boot (until arming is allowed, `boot_s`) with its offboard telemetry
    going to the sink, then point the offboard link at the daemon: the companion computer starts
    against a booted autopilot, so the arming is accepted at the first try and the whole flight
    is a function of the seed alone (no wall-clock retry in it)."""
    host = sitl.cfg.remote_host
    sitl.offboard.default_remote = (host, sink_port)
    while sitl.sim.t_s < sitl.sim.cfg.boot_s + 1e-9:
        sitl.step_period()
    sitl.offboard.default_remote = (host, daemon_port)


def _start_sitl(
    config: SimConfig, daemon_port: int, gcs_port: int, on_time: Callable[[float], None] | None
) -> tuple[Sitl, PlantRecorder]:
    """The SITL bound on loopback, recording the plant, booted (in lockstep) and not yet served."""
    sitl = Sitl(_sitl_config(config, daemon_port, gcs_port))
    recorder = PlantRecorder(sitl.sim, on_time)
    sitl.start()
    if not config.realtime:
        preboot(sitl, daemon_port, gcs_port)
    return sitl, recorder


def flight_end_s(sim: Any) -> float:
    """The simulated instant the flight ended: the disarm, if the vehicle is disarmed after
    having flown; else its switch out of OFFBOARD (the daemon handed it to Hold); else the last
    setpoint the daemon sent; else now. A function of the seed in lockstep: the SITL's clock when
    it is stopped is not (after the daemon leaves OFFBOARD the plant free-runs on the wall clock,
    `sitl.clock.SIM_FREE_RUN`), nor is the last setpoint once the mode has changed (how many the
    daemon streams before it sees the ACK depends on its thread's timing)."""
    if not sim.armed and sim.disarmed_at_s is not None:
        return float(sim.disarmed_at_s)
    if sim.left_offboard_at_s is not None and sim.mode != ap.OFFBOARD:
        return float(sim.left_offboard_at_s)
    if sim.last_setpoint is not None:
        return float(sim.last_setpoint.t_s)
    return float(sim.t_s)


def _plant_done(sitl: Sitl, recorder: PlantRecorder) -> tuple:
    """("done", plant rows, sim time, torque limits, thrust limit, SITL counters, fault counters)."""
    m = sitl.sim.model
    return (
        "done",
        np.array(recorder.rows, dtype=float).reshape(-1, 11),
        flight_end_s(sitl.sim),
        tuple(m.torque_max_nm),
        m.thrust_max_n,
        dict(sitl.counters),
        _fault_counters(sitl),
    )


def _sitl_child(conn: Any, config: SimConfig, daemon_port: int, gcs_port: int) -> None:
    """Worker process: the SITL serving in a thread (its own clock), recording the plant; reports
    ("ready", port), ("t", sim_t) every 0.25 s until told "stop", then ("done", ...)."""
    sitl, recorder = _start_sitl(config, daemon_port, gcs_port, None)
    conn.send(("ready", sitl.offboard_port))
    try:
        sitl.start_thread()
        while True:
            try:
                if conn.poll(0.25) and conn.recv() == "stop":
                    break
            except (EOFError, OSError):
                break  # the parent went away
            conn.send(("t", sitl.sim.t_s))
        sitl.stop()
    finally:
        conn.send(_plant_done(sitl, recorder))
        conn.close()


class _SitlProcess:
    """The SITL in a spawned worker process (its own core and GIL)."""

    def __init__(
        self, config: SimConfig, daemon_port: int, gcs_port: int, on_time: Callable[[float], None] | None
    ) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_sitl_child,
            args=(child, config, daemon_port, gcs_port),
            name="offboard-sim-sitl",
            daemon=True,
        )
        self.proc.start()
        child.close()
        if not self._conn.poll(60.0):
            self.proc.kill()
            raise RuntimeError("the SITL worker did not start within 60 s")
        _kind, self.port = self._conn.recv()
        self.done: tuple | None = None
        self._on_time = on_time
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        try:
            while True:
                msg = self._conn.recv()
                if msg[0] == "t":
                    if self._on_time is not None:
                        self._on_time(msg[1])
                elif msg[0] == "done":
                    self.done = msg
                    return
        except (EOFError, OSError):
            return

    def stop(self, timeout_s: float = 30.0) -> tuple:
        with contextlib.suppress(OSError, BrokenPipeError):
            self._conn.send("stop")
        self._reader.join(timeout_s)
        self.proc.join(timeout_s)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5.0)
        if self.done is None:
            raise RuntimeError(f"the SITL worker ended without its records (exit code {self.proc.exitcode})")
        return self.done


class _SitlThread:
    """The SITL in a thread of this process (shares the GIL with the daemon)."""

    def __init__(
        self, config: SimConfig, daemon_port: int, gcs_port: int, on_time: Callable[[float], None] | None
    ) -> None:
        self.sitl, self.recorder = _start_sitl(config, daemon_port, gcs_port, on_time)
        self.port = self.sitl.offboard_port
        self.sitl.start_thread()

    def stop(self, timeout_s: float = 30.0) -> tuple:
        self.sitl.stop()
        return _plant_done(self.sitl, self.recorder)
