"""The SITL's MAVLink endpoint: two UDP links (offboard/API and ground station) in front of the
emulated PX4 (`sitl.autopilot.Simulation`): configuration, lifecycle, stepping and the dispatch of
what arrives (commands, parameters, setpoints, the mission protocol).

Split by job: the links and their sockets are `sitl.link`, the streams and payloads
`sitl.telemetry`, the clocks (the serving loops, realtime and lockstep) `sitl.clock`.

Link behaviour (docs/PX4-WIRE-FACTS.md): sysid = instance + 1, compid 1, MAVLink 2 from the first
packet. Each link binds its port and, until it hears a client, sends to its default remote port;
it latches the first client address it hears and keeps sending there (a second source port gets
nothing back, though its messages are still handled). ACKs and requested messages go only to the
link that asked. STATUSTEXT goes only to links that heard a GCS-type HEARTBEAT, split into
50-character chunks with a shared id. Client HEARTBEATs and broadcast (0/0) commands are
forwarded to the other link. Commands aimed at another system or component are ignored (no ACK).

Streams: the offboard link carries PX4's "onboard" rates, the ground-station link the "normal"
rates (per simulated second); SET_MESSAGE_INTERVAL changes a stream on the asking link only.
EXTENDED_SYS_STATE also goes out at once when the landed state changes (the recorded PX4 showed
IN_AIR 0.13-0.21 s after arming in every run, sooner than its 5 Hz stream alone would).
Every timestamp (time_boot_ms, time_usec) is simulated time.

Clocks (`sitl.clock`): `realtime` steps the plant one period every period / speed wall seconds.
`lockstep` steps one period per SET_ATTITUDE_TARGET received on the offboard link and emits the
telemetry due in it; commands, parameters and requests are answered at once without advancing
time; when no setpoint has come for `lockstep_timeout_s` wall seconds (before the first one: no
datagram at all), it advances on its own at real time (`SitlConfig.free_run` refines that free
run per situation).
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from offboard.errors import ConfigError
from offboard.jit import warm_up
from offboard.link.signing import Signer, SigningKey, Verifier
from sitl.autopilot import SimConfig, Simulation
from sitl.clock import FreeRun, serve_lockstep, serve_realtime
from sitl.commands import Commands
from sitl.faults import FaultyPipe
from sitl.link import MAX_DATAGRAM, MSG_SET_ATTITUDE_TARGET, Link, _setpoint_time_ms
from sitl.missions import MissionServer
from sitl.params import SPECS
from sitl.profiles import DEFAULT_PROFILE, sim_config
from sitl.telemetry import MSG, NORMAL_RATES, ONBOARD_RATES, STREAMABLE
from sitl.wire import FORMATS, crc_mcrf4xx

log = logging.getLogger("sitl")

__all__ = [
    "MAX_DATAGRAM",
    "MSG",
    "NORMAL_RATES",
    "ONBOARD_RATES",
    "STREAMABLE",
    "FreeRun",
    "Link",
    "Sitl",
    "SitlConfig",
]

MAV_TYPE_GCS = 6
_SAT = FORMATS["SET_ATTITUDE_TARGET"]


def _default_sim() -> SimConfig:
    return sim_config(DEFAULT_PROFILE)


@dataclass(frozen=True, slots=True)
class SitlConfig:
    """Endpoint and clock settings. Ports: None = PX4's default for the instance, 0 = free.
    `sim`: the plant and emulated autopilot; default: the default plant profile (px4-sih,
    `sitl.profiles`), as the `sitl` command serves."""

    sim: SimConfig = field(default_factory=_default_sim)
    instance: int = 0
    bind_host: str = "127.0.0.1"
    remote_host: str = "127.0.0.1"
    offboard_port: int | None = None
    offboard_remote_port: int | None = None
    gcs_port: int | None = None
    gcs_remote_port: int | None = None
    clock: str = "realtime"
    speed: float = 1.0
    lockstep_period_s: float = 0.01
    lockstep_timeout_s: float = 0.2
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    battery_capacity_mah: float = 5000.0
    #: MAVLink 2 signing (`offboard.link.signing.SigningKey`): with a key both links sign what
    #: they send and drop (and count) every unsigned, wrongly signed or replayed frame
    signing_key: SigningKey | None = None
    #: lockstep: how the plant runs while no setpoint comes (`sitl.clock.FreeRun`; the default:
    #: after `lockstep_timeout_s`, at real time; `offboard sim` uses `sitl.clock.SIM_FREE_RUN`)
    free_run: FreeRun = field(default_factory=FreeRun)
    #: False: the ground-station link streams only HEARTBEAT (1 Hz), not PX4's "normal" set
    #: (~260 messages/s), for a run where nothing reads that link (`offboard sim`/`fleet`
    #: `--no-gcs-streams`); it still answers what it is sent, SET_MESSAGE_INTERVAL included
    gcs_streams: bool = True

    def __post_init__(self) -> None:
        if self.clock not in ("realtime", "lockstep"):
            raise ConfigError("--clock", f"unknown clock {self.clock!r}", "choose realtime or lockstep")
        if not (0 <= self.instance < 250):
            raise ConfigError("--instance", f"must be in 0..249, got {self.instance}")
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise ConfigError("--speed", f"must be a positive factor, got {self.speed!r}", "1 = real time")
        steps = self.lockstep_period_s * self.sim.inner_hz
        if not (self.lockstep_period_s > 0 and abs(steps - round(steps)) < 1e-6 and round(steps) >= 1):
            raise ConfigError(
                "--lockstep-period-s",
                f"{self.lockstep_period_s!r} s is not a whole number of inner-loop steps "
                f"at {self.sim.inner_hz:g} Hz",
                "e.g. 0.01 s at 300 Hz (3 steps)",
            )
        if not (self.lockstep_timeout_s > 0):
            raise ConfigError("--lockstep-timeout-s", "must be positive", "0.2 s is the default")
        for name in ("offboard_port", "offboard_remote_port", "gcs_port", "gcs_remote_port"):
            v = getattr(self, name)
            if v is not None and not (0 <= v <= 65535):
                raise ConfigError("--" + name.replace("_", "-"), f"{v} is not a UDP port", "use 0..65535")

    @property
    def sysid(self) -> int:
        return self.instance + 1


class Sitl(Commands):
    """The SITL server. `start()` binds, `serve_forever()` / `start_thread()` run it, `stop()` ends
    it; `step_period()` advances one control period by hand (for embedding)."""

    def __init__(self, config: SitlConfig | None = None) -> None:
        self.cfg = config or SitlConfig()
        self.sim = Simulation(self.cfg.sim)
        self.faults = self.cfg.sim.faults
        #: lockstep with downlink faults: a period whose datagrams were all lost or held back is
        #: followed at once by the next (time passes for the plant while the client waits, as in
        #: real time), at most this many in a row
        self.max_catch_up = 100
        self.period_s = self.cfg.lockstep_period_s
        self.links: list[Link] = []
        self.counters: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._statustext_id = 0
        self._home_set = False
        self._consumed_mah = 0.0
        self._lat0 = math.radians(self.cfg.home_lat_deg)
        self.steps = 0
        #: called at the start of each period's emission (`emit_period`), with this SITL
        self.before_emit: Callable[[Sitl], None] | None = None
        self._cache_t = None
        self._cache = None
        self._pl_t = None
        self._pl_cache: dict[str, Any] = {}
        self._kbufs: dict[str, tuple[Any, Any]] = {}
        #: mission, fence and rally plans and the mission-protocol server (sitl.missions)
        self.missions = MissionServer(self.cfg.sysid)
        self._mission_current_due_s = 0.0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Sitl:
        # the compiled plant is loaded (or compiled, after an install) now, not while serving
        warm_up()
        c = self.cfg
        i = c.instance

        def port(v, default):
            return default + i if v is None else v

        off = self._bind(port(c.offboard_port, 14580), "--offboard-port")
        gcs = self._bind(port(c.gcs_port, 18570), "--gcs-port")
        signers: list[Signer | None] = [None, None]
        if c.signing_key is not None:
            signers = [Signer(c.signing_key, link_id=0), Signer(c.signing_key, link_id=1)]
        self.offboard = Link(
            "offboard",
            off,
            (c.remote_host, port(c.offboard_remote_port, 14540)),
            c.sysid,
            ONBOARD_RATES,
            signers[0],
        )
        gcs_rates = NORMAL_RATES if c.gcs_streams else {"HEARTBEAT": NORMAL_RATES["HEARTBEAT"]}
        self.gcs = Link(
            "gcs", gcs, (c.remote_host, port(c.gcs_remote_port, 14550)), c.sysid, gcs_rates, signers[1]
        )
        self.links = [self.offboard, self.gcs]
        if c.signing_key is not None:
            for link in self.links:
                link.verifier = Verifier(c.signing_key)
        fc = self.faults
        if fc is not None and fc.wire_active:
            # wire faults act on the offboard (companion) link only; the ground station's radio
            # is another path
            self.offboard.now_s = lambda: self.sim.t_s
            if fc.downlink.active:
                self.offboard.down = FaultyPipe(fc.downlink, fc.seed * 2 + 1)
            if fc.uplink.active:
                self.offboard.up = FaultyPipe(fc.uplink, fc.seed * 2 + 2)
        self._emit_telemetry()
        for link in self.links:
            link.flush()
        return self

    def _bind(self, port: int, flag: str) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((self.cfg.bind_host, port))
        except OSError as exc:
            s.close()
            raise ConfigError(
                flag,
                f"cannot bind UDP {self.cfg.bind_host}:{port}: {exc.strerror}",
                "another SITL or PX4 may be running; pick another port or 0 for a free one",
            ) from None
        s.setblocking(False)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        return s

    @property
    def offboard_port(self) -> int:
        return self.offboard.port

    @property
    def gcs_port(self) -> int:
        return self.gcs.port

    def ready_line(self) -> str:
        h = self.cfg.bind_host
        return f"SITL READY offboard={h}:{self.offboard_port} gcs={h}:{self.gcs_port} sysid={self.cfg.sysid}"

    def start_thread(self, on_period: Callable[[float], None] | None = None) -> Sitl:
        """Serve in a thread (`serve_forever(on_period)`) until `stop()`."""
        if not self.links:
            self.start()
        self._thread = threading.Thread(
            target=self.serve_forever, args=(on_period,), name="sitl", daemon=True
        )
        self._thread.start()
        return self

    def request_stop(self) -> None:
        """Make the serving loop return (from any thread, or from a hook it runs); `stop()` also
        waits for the serving thread and closes the sockets."""
        self._stop.set()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        for link in self.links:
            with contextlib.suppress(OSError):
                link.sock.close()
        if self.counters or self.sim.counters:
            log.warning("input counters: %s", {**self.counters, **self.sim.counters})

    def __enter__(self) -> Sitl:
        return self.start() if not self.links else self

    def __exit__(self, *exc) -> None:
        self.stop()

    def count(self, what: str, warn: bool = True) -> None:
        n = self.counters.get(what, 0) + 1
        self.counters[what] = n
        if n == 1 and warn:
            log.warning("input problem: %s (counted; later ones silently)", what)

    # ------------------------------------------------------------------ main loops
    def serve_forever(
        self,
        on_period: Callable[[float], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> None:
        """Run the configured clock (`sitl.clock`) until `stop()` / `request_stop()` or, when
        given, `should_stop()` returns True. Lockstep: `on_period(sim_t_s)` runs after each
        period the loop advanced (see `sitl.clock.serve_lockstep`)."""
        stop = self._stop.is_set
        if should_stop is not None:
            ask = should_stop

            def stop() -> bool:
                return self._stop.is_set() or ask()

        # everything built so far (the plant, JSBSim, pymavlink's tables) lives as long as the
        # server: out of the collector's way, so that a full collection cannot stall a period
        gc.collect()
        gc.freeze()
        if self.cfg.clock == "lockstep":
            serve_lockstep(self, stop, on_period)
        else:
            serve_realtime(self, stop)

    def poll(self, timeout_s: float = 0.0, step_on_setpoint: bool = False) -> int:
        """Handle every datagram waiting (waiting up to `timeout_s` for the first) without running
        a clock: for embedding and tests that drive time with `step_period()`. With
        `step_on_setpoint` each offboard SET_ATTITUDE_TARGET also steps one period (lockstep by
        hand). Returns the number of periods stepped."""
        socks = [link.sock for link in self.links]
        steps0 = self.steps
        r, _, _ = select.select(socks, [], [], max(timeout_s, 0.0))
        for s in r:
            self._drain(s, lockstep=step_on_setpoint)
        return self.steps - steps0

    def _drain(self, sock: socket.socket, lockstep: bool, per_read: bool = False) -> bool:
        """Read every queued datagram; returns True if a lockstep setpoint advanced time. In
        lockstep each offboard setpoint steps one period, or with `per_read` only the read's
        first one does (`sitl.clock.FreeRun.step_per_read`). Either way the step follows the
        setpoint at once, so a datagram sent after it (a command) is handled after the step
        whether it came in the same read or the next: the instant it takes effect does not
        depend on the wall clock."""
        link = self.offboard if sock is self.offboard.sock else self.gcs
        ticks = 0
        if per_read and lockstep:
            # what was queued when the read began; a reply to this read's step comes in the next
            for data, addr in self._read_queued(sock):
                if self.handle_datagram(link, data, addr):
                    ticks += 1
                    if ticks == 1:
                        self.step_period()
            return ticks > 0
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                if sock.fileno() < 0:
                    break  # closed by stop()
                continue  # ICMP errors from earlier sends
            if self.handle_datagram(link, data, addr) and lockstep:
                ticks += 1
                self.step_period()
        return ticks > 0

    @staticmethod
    def _read_queued(sock: socket.socket) -> list[tuple[bytes, Any]]:
        """Every datagram queued on `sock` now, in order."""
        out: list[tuple[bytes, Any]] = []
        while True:
            try:
                out.append(sock.recvfrom(65535))
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                if sock.fileno() < 0:
                    return out  # closed by stop()
                continue  # ICMP errors from earlier sends

    # ------------------------------------------------------------------ stepping
    def step_period(self) -> None:
        """Advance the plant by one control period and emit what falls due. In lockstep with
        downlink faults, periods whose offboard datagrams were all lost or delayed are followed
        at once by further periods (up to `max_catch_up`) until one reaches the client."""
        off = self.offboard
        if off.down is None or self.cfg.clock != "lockstep":
            self._step_once()
            return
        for _ in range(self.max_catch_up + 1):
            sent0, newest0 = off.down.sent, off.newest_lpn_ms
            self._step_once()
            if off.newest_lpn_ms != newest0 or off.down.sent == sent0:
                return  # a new state sample reached the client, or nothing was sent (a freeze)

    def _step_once(self) -> None:
        self.advance_period()
        self.emit_period()

    def advance_period(self) -> None:
        """The first half of a period: the plant and the autopilot advance (nothing is sent).
        `offboard fleet` advances every vehicle's SITL before any of them emits, so that each
        one's telemetry and the traffic it carries describe the same instant."""
        sim = self.sim
        for link in self.links:
            if link.up is not None:
                for data, addr in link.up.due(sim.t_s):
                    self._handle_now(link, data, addr)
        sim.advance(self.period_s)
        self.steps += 1
        if not self._home_set and sim.t_s >= sim.cfg.boot_s:
            self._home_set = True
            self._home_time_us = int(sim.t_s * 1e6)
        # battery: current ~ 1 A per N of thrust (+0.5 A avionics)
        self._consumed_mah += self._current_a() * self.period_s / 3.6

    def emit_period(self) -> None:
        """The second half of a period: what falls due is sent (telemetry, mission protocol,
        status text; `before_emit(self)` first, e.g. the traffic a router would forward)."""
        if self.before_emit is not None:
            self.before_emit(self)
        self._emit_telemetry()
        self._emit_missions()
        self._flush_statustext()
        # ground-station datagram first: the offboard one wakes the client that paces lockstep
        self.gcs.flush()
        self.offboard.flush()
        self.offboard.release()

    # ------------------------------------------------------------------ input
    def handle_datagram(self, link: Link, data: bytes, addr) -> bool:
        """Handle one datagram; returns True if it carried a SET_ATTITUDE_TARGET for us on the
        offboard link (the lockstep tick). With uplink faults the datagram goes through the fault
        pipe first (the tick still counts: the client did send it)."""
        sp_ms = None
        if link.up is not None:
            sp_ms = _setpoint_time_ms(data) if link is self.offboard else None
            tick = sp_ms is not None
            link.up.submit((data, addr), self.sim.t_s)
            for d, a in link.up.due(self.sim.t_s):
                self._handle_now(link, d, a)
        else:
            tick = self._handle_now(link, data, addr)
        if tick and link.down is not None and self.cfg.clock == "lockstep":
            # Lossy/jittery downlink in lockstep: time advances once per delivered state sample,
            # on the setpoint that answers the newest one (the client stamps a setpoint with the
            # time_boot_ms of the sample it was computed from, as the bundled daemon does);
            # setpoints answering older samples, and repeats, are applied but do not advance
            # time. (A client that stamps otherwise falls back to the free run.)
            if sp_ms is None:
                sp_ms = _setpoint_time_ms(data)
            if sp_ms != link.newest_lpn_ms or sp_ms == link.ticked_lpn_ms:
                return False
            link.ticked_lpn_ms = sp_ms
        return tick

    def _handle_now(self, link: Link, data: bytes, addr) -> bool:
        self._pl_t = self._cache_t = None  # input may change what telemetry says
        if link.verifier is not None:
            ver = link.verifier
            before = dict(ver.counters)
            data = ver.filter(data)
            for kind, n in ver.counters.items():
                if n != before.get(kind, 0):
                    self.count(f"{link.name}: signing: {kind}", warn=False)
            if not data:
                return False
        if link.remote is None:
            link.remote = addr
        if (
            len(data) > 12
            and data[0] == 0xFD
            and data[7] == MSG_SET_ATTITUDE_TARGET
            and not data[8]
            and not data[9]
            and not data[2]
            and len(data) == 12 + data[1]
        ):
            fast = self._fast_setpoint(link, data)
            if fast is not None:
                return fast
        parser = link.parser
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input even when robust
            msgs = None
        if parser.buf_index < len(parser.buf) or msgs is None:
            # a datagram holds whole frames: drop a partial one instead of letting it swallow
            # the start of the next datagram
            parser.buf = bytearray()
            parser.buf_index = 0
            parser.expected_length = mavlink.HEADER_LEN_V1 + 2
            parser.have_prefix_error = False
        if msgs is None:
            self.count(f"{link.name}: malformed datagram")
            return False
        if not msgs:
            self.count(f"{link.name}: datagram without a complete MAVLink message")
        tick = False
        for msg in msgs:
            try:
                if self._handle_message(link, msg):
                    tick = True
            except Exception as exc:  # never let a bad message kill the loop
                self.count(f"{link.name}: error handling {msg.get_type()}: {type(exc).__name__}")
        self._flush_statustext()
        for lk in self.links:
            lk.flush()
        return tick

    def _fast_setpoint(self, link: Link, data: bytes) -> bool | None:
        """SET_ATTITUDE_TARGET alone in a datagram (the lockstep hot path): checked and unpacked
        directly, without pymavlink's generic parser (16 us -> 3 us). None = take the slow path."""
        plen = data[1]
        if plen > _SAT.struct.size:
            return None
        crc = crc_mcrf4xx(data[1 : 10 + plen] + _SAT.crc_extra_byte)
        if crc != data[10 + plen] | (data[11 + plen] << 8):
            return None
        if data[5] == self.cfg.sysid and data[6] == 1:
            return False
        (stamp_ms, q0, q1, q2, q3, rr, pr, yr, thrust, ts, tc, tm) = _SAT.struct.unpack(
            data[10 : 10 + plen] + bytes(_SAT.struct.size - plen)
        )
        if not self._for_us(ts, tc):
            self.count(f"{link.name}: SET_ATTITUDE_TARGET for another system")
            return False
        why = self.sim.setpoint((q0, q1, q2, q3), thrust, tm, (rr, pr, yr), None, stamp_ms)
        if why is not None:
            self.count(f"setpoint ignored: {why}")
        return link is self.offboard

    def _for_us(self, ts: int, tc: int) -> bool:
        return ts == self.cfg.sysid and tc in (0, 1)

    def _handle_message(self, link: Link, msg) -> bool:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.count(f"{link.name}: bad data (CRC or framing)")
            return False
        if msg.get_srcSystem() == self.cfg.sysid and msg.get_srcComponent() == 1:
            return False  # our own echo
        if mtype == "HEARTBEAT":
            if msg.type == MAV_TYPE_GCS:
                link.gcs_heard = True
            link.client_ids = (msg.get_srcSystem(), msg.get_srcComponent())
            self._forward(link, msg)
            return False
        if mtype == "SET_ATTITUDE_TARGET":
            if not self._for_us(msg.target_system, msg.target_component):
                self.count(f"{link.name}: SET_ATTITUDE_TARGET for another system")
                return False
            tb = getattr(msg, "thrust_body", None)
            why = self.sim.setpoint(
                msg.q,
                msg.thrust,
                msg.type_mask,
                (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
                tb,
                msg.time_boot_ms,
            )
            if why is not None:
                self.count(f"setpoint ignored: {why}")
            return link is self.offboard
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._handle_command(link, msg)
            return False
        if mtype == "PARAM_REQUEST_READ":
            if self._for_us(msg.target_system, msg.target_component):
                self._param_read(link, msg)
            return False
        if mtype == "PARAM_REQUEST_LIST":
            if self._for_us(msg.target_system, msg.target_component) or msg.target_system == 0:
                for i in range(len(SPECS)):
                    self._send_param(link, i)
            return False
        if mtype == "PARAM_SET":
            if self._for_us(msg.target_system, msg.target_component):
                self._param_set(link, msg)
            return False
        if mtype.startswith("MISSION_"):  # the mission protocol: sitl.missions (PX4's rules)
            self._missions_reply(link, self.missions.handle(msg, link.name, time.monotonic()))
            return False
        if mtype == "PING":
            if msg.target_system == 0:  # a request: answer as PX4 does, to the asker
                link.send(
                    link.framer.pack(
                        "PING", msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                )
            return False
        if mtype == "TIMESYNC":
            if msg.tc1 == 0:  # a request: answer with our (simulated) clock in ns
                link.send(link.framer.pack("TIMESYNC", int(self.sim.t_s * 1e9), msg.ts1))
            return False
        if mtype.startswith("UNKNOWN"):
            self.count(f"{link.name}: unknown message id")
            return False
        # other valid messages (SYSTEM_TIME, MANUAL_CONTROL, REQUEST_DATA_STREAM, FTP, ...) are not
        # used by the SITL: counted, not warned about
        self.count(f"{link.name}: ignored {mtype}", warn=False)
        return False

    def _missions_reply(self, link: Link, replies) -> None:
        for r in replies:
            link.send(link.framer.frame(r.fmt, r.payload))
        for note in self.missions.notes:
            self.count(f"{link.name}: {note}", warn=False)
        self.missions.notes.clear()
        if self.missions.plan_changed:
            self.missions.plan_changed = False
            self._mission_current_due_s = self.sim.t_s  # announce the new plan ids at once
            self._emit_missions()

    def _emit_missions(self) -> None:
        """Mission re-requests (timeouts) and MISSION_CURRENT on every link at 1 Hz of simulated
        time and at once after a plan change (PX4's mission manager)."""
        missions = self.missions
        if missions.t.state != "idle":  # an idle server's tick does nothing (every period: skipped)
            name, replies = missions.tick(time.monotonic())
            for link in self.links:
                if link.name == name and replies:
                    self._missions_reply(link, replies)
        if self.sim.t_s + 1e-9 >= self._mission_current_due_s:
            self._mission_current_due_s = self.sim.t_s + 1.0
            r = self.missions.mission_current()
            for link in self.links:
                link.send(link.framer.frame(r.fmt, r.payload))

    def _forward(self, link: Link, msg) -> None:
        other = self.gcs if link is self.offboard else self.offboard
        try:
            other.send(msg.get_msgbuf())
        except OSError:
            # a ground station that went away must not stop the offboard link: counted, dropped
            self.count(f"{other.name}: heartbeat forward failed", warn=False)
