"""The fault matrix's flight harness: the bundled SITL, observed (what reached it and what it did),
in a lockstep thread and the daemon (`offboard.daemon.run_mission`) in another, over loopback UDP.

The SITL is `sitl.server.Sitl` (lockstep, with `sitl.faults` injected through its config); the
daemon talks over `offboard.link.signing.secure_transport` (locked to the autopilot's address,
optionally signing). The rows (`offboard.robustness.rows_*`) and the soak fly through `Flight`.

This module is an I/O edge (threads, sockets, clocks); nothing in the control core depends on it.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from offboard.daemon.core import DaemonOptions
from offboard.daemon.runner import run_mission
from offboard.daemon.supervisor import SupervisorConfig
from offboard.evaluation.sim import (
    SimConfig,
    controller_params_for,
    load_sim_mission,
    make_controller_factory,
    preboot,
)
from offboard.geometry import signed_distance
from offboard.link.address import parse_connection
from offboard.link.protocol import ProtocolConfig
from offboard.link.signing import secure_transport
from sitl import autopilot as ap
from sitl.clock import SIM_FREE_RUN
from sitl.faults import FaultConfig
from sitl.profiles import DEFAULT_PROFILE, sim_config
from sitl.sensors import GyroNoiseParams
from sitl.server import Sitl, SitlConfig

#: simulated time of a point well inside the default mission (take-off ends ~7 s after boot)
MID_MISSION_S = 14.0


class ObservedSitl(Sitl):
    """The SITL with a record of what reached it and what it did (for verdicts):
    setpoint arrival times, commands, mode changes, HEARTBEATs sent on the offboard link, and the
    least clearance of the true plant position to the mission's zones while airborne."""

    def __init__(self, config: SitlConfig, zones: tuple = ()) -> None:
        super().__init__(config)
        self._sd = signed_distance
        self.zones = zones
        self.setpoint_times: list[float] = []
        self.commands: list[tuple[float, str, int, float, float, float]] = []
        self.modes: list[tuple[float, tuple[int, int], bool]] = []
        self.heartbeats_out: list[tuple[float, int]] = []
        self.min_clearance_m = math.inf
        self.max_alt_m = 0.0
        self.t_flying_s: float | None = None
        #: record every setpoint arrival time (off for soaks: memory)
        self.record_setpoints = True

    def _observe(self) -> None:
        sim = self.sim
        key = (sim.mode, sim.armed)
        if not self.modes or (self.modes[-1][1], self.modes[-1][2]) != key:
            self.modes.append((sim.t_s, sim.mode, sim.armed))
        if self.t_flying_s is None and sim.armed and sim.mode == ap.OFFBOARD:
            self.t_flying_s = sim.t_s
        p = sim.state.p_enu_m
        if sim.armed and p[2] > 0.05:
            self.max_alt_m = max(self.max_alt_m, p[2])
            for z in self.zones:
                d = self._sd(z, p)[0]
                if d < self.min_clearance_m:
                    self.min_clearance_m = d

    def _step_once(self) -> None:
        super()._step_once()
        self._observe()

    def _handle_now(self, link, data, addr) -> bool:
        tick = super()._handle_now(link, data, addr)
        if tick and self.record_setpoints:
            self.setpoint_times.append(self.sim.t_s)
        self._observe()
        return tick

    def _handle_command(self, link, msg) -> None:
        p = (msg.param1, msg.param2, msg.param3)
        self.commands.append((self.sim.t_s, link.name, int(msg.command), *p))
        super()._handle_command(link, msg)

    def _encode(self, link, name: str) -> bytes:
        if name == "HEARTBEAT" and link is self.offboard:
            self.heartbeats_out.append((self.sim.t_s, self.sim.custom_mode()))
        return super()._encode(link, name)

    def mode_at(self, t_s: float) -> tuple[int, int]:
        m = self.modes[0][1] if self.modes else ap.AUTO_LOITER
        for t, mode, _armed in self.modes:
            if t > t_s:
                break
            m = mode
        return m


def _serve(sitl: Sitl, stop: threading.Event, on_tick: Callable[[float], None] | None) -> None:
    # the SITL's own lockstep clock, with `offboard sim`'s free run (SitlConfig.free_run)
    sitl.serve_forever(on_period=on_tick, should_stop=stop.is_set)


@dataclass
class Flight:
    """One flight: a SITL (faults, signing) in a lockstep thread and the daemon in another, on
    loopback. `start()`, then `wait(...)` / act, then `finish()` returns the daemon's result."""

    faults: FaultConfig | None = None
    sitl_key: Any = None
    daemon_key: Any = None
    mission: str = "default"
    dynamics: str = "rigid"
    seed: int = 0
    telemetry_timeout_s: float = 0.5
    resume_after_takeover: bool = False
    timeout_s: float = 120.0
    keep_records: bool = True
    battery_mah: float = 5000.0
    on_tick: Callable[[float], None] | None = None
    result: Any = None
    error: BaseException | None = None
    #: set by start() (and replaced by the restart row)
    sitl: ObservedSitl = field(init=False)
    link: Any = None
    _threads: list = field(default_factory=list)

    def sitl_config(self, daemon_port: int, gcs_port: int, offboard_port: int = 0) -> SitlConfig:
        # the default plant profile (px4-sih), which the daemon's default law is tuned for
        sim = sim_config(
            DEFAULT_PROFILE,
            dynamics=self.dynamics,
            seed=self.seed,
            gyro=GyroNoiseParams(),
            faults=self.faults,
        )
        return SitlConfig(
            sim=sim,
            offboard_port=offboard_port,
            offboard_remote_port=daemon_port,
            gcs_port=0,
            gcs_remote_port=gcs_port,
            clock="lockstep",
            lockstep_period_s=0.01,
            free_run=SIM_FREE_RUN,
            signing_key=self.sitl_key,
            battery_capacity_mah=self.battery_mah,
        )

    def start(self) -> Flight:

        mission = load_sim_mission(self.mission) if isinstance(self.mission, str) else self.mission
        self.mission_obj = mission
        zones = tuple(mission.zones)
        simcfg = SimConfig(dynamics=self.dynamics, seed=self.seed)
        options = DaemonOptions(
            arm=True,
            keep_records=self.keep_records,
            status_line=False,
            max_wall_s=self.timeout_s,
            heartbeat_timeout_s=30.0,
            protocol=ProtocolConfig(rejected_retry_s=0.1),
            supervisor=SupervisorConfig(telemetry_timeout_s=self.telemetry_timeout_s),
            resume_after_takeover=self.resume_after_takeover,
        )
        self.options = options
        self.link = secure_transport(
            parse_connection("udpin://127.0.0.1:0"),
            self.daemon_key,
            source_system=options.source_system,
            source_component=options.source_component,
        )
        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.bind(("127.0.0.1", 0))
        self.daemon_port = self.link.local_address[1]
        self.sitl = ObservedSitl(self.sitl_config(self.daemon_port, self.sink.getsockname()[1]), zones)
        self.sitl.record_setpoints = self.keep_records
        self.sitl.start()
        preboot(self.sitl, self.daemon_port, self.sink.getsockname()[1])
        self._start_sitl_thread()
        factory = make_controller_factory(simcfg, zones)
        params = controller_params_for(simcfg)

        def fly() -> None:
            try:
                self.result = run_mission(
                    self.link,
                    mission,
                    None,
                    options,
                    controller_params=params,
                    controller_factory=factory,
                    on_daemon=self._keep,
                )
            except BaseException as exc:  # reported by finish()
                self.error = exc

        self.daemon_thread = threading.Thread(target=fly, name="daemon", daemon=True)
        self.daemon_thread.start()
        return self

    def _keep(self, daemon) -> None:
        self.daemon = daemon

    def _start_sitl_thread(self) -> None:
        self._stop = threading.Event()
        th = threading.Thread(
            target=_serve, args=(self.sitl, self._stop, self.on_tick), name="sitl", daemon=True
        )
        th.start()
        self._sitl_thread = th

    def stop_sitl(self) -> None:
        self._stop.set()
        self._sitl_thread.join(5.0)
        self.sitl.stop()

    def wait(self, cond: Callable[[], bool], timeout_s: float) -> bool:
        """Wait (wall, bounded) until `cond()` or the daemon has ended; True if `cond()` held."""
        deadline = time.monotonic() + timeout_s
        ev = threading.Event()
        while time.monotonic() < deadline:
            if cond():
                return True
            if not self.daemon_thread.is_alive():
                return cond()
            ev.wait(0.01)
        return False

    def wait_sim(self, t_s: float, timeout_s: float = 60.0) -> bool:
        return self.wait(lambda: self.sitl.sim.t_s >= t_s, timeout_s)

    def finish(self, timeout_s: float | None = None):
        self.daemon_thread.join(self.timeout_s if timeout_s is None else timeout_s)
        try:
            self.stop_sitl()
        finally:
            self.link.close()
            self.sink.close()
        if self.error is not None:
            raise self.error
        if self.daemon_thread.is_alive():
            raise RuntimeError("the daemon did not finish in time")
        return self.result
