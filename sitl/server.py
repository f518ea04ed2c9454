"""The SITL's MAVLink endpoint: two UDP links (offboard/API and ground station) in front of the
emulated PX4 (`sitl.autopilot.Simulation`), with the clocks.

Link behaviour (PX4-WIRE-FACTS.md): sysid = instance + 1, compid 1, MAVLink 2 from the first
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

Clocks: `realtime` steps the plant one period every period / speed wall seconds. `lockstep`
steps one period per SET_ATTITUDE_TARGET received on the offboard link and emits the telemetry
due in it; commands, parameters and requests are answered at once without advancing time; when
no setpoint has come for `lockstep_timeout_s` wall seconds, it advances on its own at real time.
"""

from __future__ import annotations

import contextlib
import logging
import math
import select
import socket
import threading
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from offboard.errors import ConfigError
from offboard.frames import (
    enu_to_ned,
    euler_zyx_to_quat,
    flu_to_frd,
    q_ned_frd_from_q_enu_flu,
    yaw_ned_from_enu,
)
from sitl import autopilot as ap
from sitl.autopilot import SimConfig, Simulation
from sitl.faults import FaultyPipe
from sitl.params import INDEX, SPECS, decode_value, encode_value
from sitl.wire import FORMATS, Framer, crc_mcrf4xx

log = logging.getLogger("sitl")

# message ids
MSG = {name: FORMATS[name].msgid for name in FORMATS}
MSG_HEARTBEAT = 0
MSG_SET_ATTITUDE_TARGET = 82
MSG_AUTOPILOT_VERSION = 148
MSG_HOME_POSITION = 242

# commands
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520

MAV_TYPE_GCS = 6
EARTH_RADIUS_M = 6378137.0

#: AUTOPILOT_VERSION as recorded (capabilities 0xE8FF, version 1.17.0 dev)
CAPABILITIES = 0xE8FF
FLIGHT_SW_VERSION = 0x01110000

#: default streams, Hz per simulated second (PX4 "onboard" on the offboard link, "normal" on GCS)
ONBOARD_RATES = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ODOMETRY": 30.0,
    "GLOBAL_POSITION_INT": 50.0,
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
    "ATTITUDE_TARGET": 10.0,
    "VFR_HUD": 10.0,
    "GPS_RAW_INT": 8.0,
}
NORMAL_RATES = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "ATTITUDE_TARGET": 50.0,
    "GLOBAL_POSITION_INT": 50.0,
    "LOCAL_POSITION_NED": 50.0,
    "GPS_RAW_INT": 5.0,
    "VFR_HUD": 4.0,
    "EXTENDED_SYS_STATE": 1.0,
    "SYS_STATUS": 1.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
}
STREAMABLE = set(ONBOARD_RATES) | set(NORMAL_RATES)

NAN = float("nan")
MAX_DATAGRAM = 1400  # bytes of MAVLink frames per UDP datagram
_SAT = FORMATS["SET_ATTITUDE_TARGET"]


def _default_sim() -> SimConfig:
    from sitl.profiles import DEFAULT_PROFILE, sim_config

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
    signing_key: object = None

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


class Link:
    def __init__(
        self,
        name: str,
        sock: socket.socket,
        default_remote: tuple[str, int],
        sysid: int,
        rates: dict[str, float],
        signer=None,
    ) -> None:
        self.name = name
        self.sock = sock
        self.port = sock.getsockname()[1]
        self.default_remote = default_remote
        self.remote: tuple[str, int] | None = None
        self.framer = Framer(sysid, 1, signer)
        #: fault injection (sitl.faults): datagrams out through `down`, in through `up`
        self.down: FaultyPipe | None = None
        self.up: FaultyPipe | None = None
        self.now_s = lambda: 0.0
        self.released = 0
        #: lockstep with downlink faults: time_boot_ms of the newest LOCAL_POSITION_NED
        #: delivered, and of the newest one a setpoint has already advanced time for
        self.newest_lpn_ms = -1
        self.ticked_lpn_ms = -1
        #: `offboard.link.signing.Verifier` when signing is required on this link
        self.verifier = None
        self.parser = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser.robust_parsing = True
        self.gcs_heard = False
        self.client_ids: tuple[int, int] | None = None
        self.interval_s = {name: 1.0 / hz for name, hz in rates.items()}
        self.default_interval_s = dict(self.interval_s)
        self.next_due = dict.fromkeys(rates, 0.0)
        self.tx_count = 0
        self.landed_sent = None
        self._out: list[bytes] = []
        self._out_len = 0

    def send(self, data: bytes) -> None:
        """Queue one frame; frames are sent together, several per datagram, by `flush` (PX4
        fills its UDP buffer the same way and sends it once per loop, up to the MTU)."""
        if self._out_len + len(data) > MAX_DATAGRAM:
            self.flush()
        self._out.append(data)
        self._out_len += len(data)
        self.tx_count += 1

    def flush(self) -> None:
        if not self._out:
            return
        data = b"".join(self._out)
        self._out.clear()
        self._out_len = 0
        if self.down is not None:
            self.down.submit(data, self.now_s())
            self.release()
            return
        self._sendto(data)

    def release(self) -> None:
        """Send the datagrams the downlink fault pipe has made due (fault injection only)."""
        if self.down is not None:
            for d in self.down.due(self.now_s()):
                self.released += 1
                ms = _lpn_time_ms(d)
                if ms is not None and ms > self.newest_lpn_ms:
                    self.newest_lpn_ms = ms
                self._sendto(d)

    def _sendto(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.remote or self.default_remote)
        except OSError:
            pass  # nobody listening (ICMP unreachable) or buffer full: UDP drops, as PX4's would


class Sitl:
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
        self._cache_t = None
        self._cache = None
        self._pl_t = None
        self._pl_cache: dict[str, bytes] = {}
        from sitl.missions import MissionServer

        #: mission, fence and rally plans and the mission-protocol server (sitl.missions)
        self.missions = MissionServer(self.cfg.sysid)
        self._mission_current_due_s = 0.0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Sitl:
        c = self.cfg
        i = c.instance

        def port(v, default):
            return default + i if v is None else v

        off = self._bind(port(c.offboard_port, 14580), "--offboard-port")
        gcs = self._bind(port(c.gcs_port, 18570), "--gcs-port")
        signers = [None, None]
        if c.signing_key is not None:
            from offboard.link.signing import Signer, Verifier

            signers = [Signer(c.signing_key, link_id=0), Signer(c.signing_key, link_id=1)]
        self.offboard = Link(
            "offboard",
            off,
            (c.remote_host, port(c.offboard_remote_port, 14540)),
            c.sysid,
            ONBOARD_RATES,
            signers[0],
        )
        self.gcs = Link(
            "gcs", gcs, (c.remote_host, port(c.gcs_remote_port, 14550)), c.sysid, NORMAL_RATES, signers[1]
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

    def start_thread(self) -> Sitl:
        if not self.links:
            self.start()
        self._thread = threading.Thread(target=self.serve_forever, name="sitl", daemon=True)
        self._thread.start()
        return self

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
    def serve_forever(self) -> None:
        if self.cfg.clock == "lockstep":
            self._serve_lockstep()
        else:
            self._serve_realtime()

    def _serve_realtime(self) -> None:
        wall_period = self.period_s / self.cfg.speed
        socks = [l.sock for l in self.links]
        next_step = time.monotonic() + wall_period
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_step:
                self.step_period()
                next_step += wall_period
                if now - next_step > 10 * wall_period:  # far behind: do not try to catch up
                    next_step = now + wall_period
                continue
            try:
                r, _, _ = select.select(socks, [], [], min(next_step - now, 0.05))
            except (OSError, ValueError):
                break
            for s in r:
                self._drain(s, lockstep=False)

    def _serve_lockstep(self) -> None:
        socks = [l.sock for l in self.links]
        timeout = self.cfg.lockstep_timeout_s
        last_setpoint = time.monotonic()
        next_free = None
        while not self._stop.is_set():
            now = time.monotonic()
            if next_free is None and now - last_setpoint >= timeout:
                next_free = now  # silent client: run at real time
            if next_free is not None and now >= next_free:
                self.step_period()
                next_free += self.period_s
                if now - next_free > 10 * self.period_s:
                    next_free = now + self.period_s
                continue
            wait = (next_free - now) if next_free is not None else (last_setpoint + timeout - now)
            try:
                r, _, _ = select.select(socks, [], [], max(min(wait, 0.05), 0.0))
            except (OSError, ValueError):
                break
            for s in r:
                if self._drain(s, lockstep=True):
                    last_setpoint = time.monotonic()
                    next_free = None

    def poll(self, timeout_s: float = 0.0, step_on_setpoint: bool = False) -> int:
        """Handle every datagram waiting (waiting up to `timeout_s` for the first) without running
        a clock: for embedding and tests that drive time with `step_period()`. With
        `step_on_setpoint` each offboard SET_ATTITUDE_TARGET also steps one period (lockstep by
        hand). Returns the number of periods stepped."""
        socks = [l.sock for l in self.links]
        steps0 = self.steps
        r, _, _ = select.select(socks, [], [], max(timeout_s, 0.0))
        for s in r:
            self._drain(s, lockstep=step_on_setpoint)
        return self.steps - steps0

    def _drain(self, sock: socket.socket, lockstep: bool) -> bool:
        """Read every queued datagram; returns True if a lockstep setpoint advanced time."""
        link = self.offboard if sock is self.offboard.sock else self.gcs
        stepped = False
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue  # ICMP errors from earlier sends
            if self.handle_datagram(link, data, addr) and lockstep:
                self.step_period()
                stepped = True
        return stepped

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
        self._emit_telemetry()
        self._emit_missions()
        self._flush_statustext()
        # ground-station datagram first: the offboard one wakes the client that paces lockstep
        self.gcs.flush()
        self.offboard.flush()
        self.offboard.release()

    def _current_a(self) -> float:
        s = self.sim
        return 0.5 + (s._thrust_sp * s.model.thrust_max_n if s.armed else 0.0)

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
        name, replies = self.missions.tick(time.monotonic())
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

    # ------------------------------------------------------------------ commands
    def _ack(self, link: Link, msg, command: int, result: int) -> None:
        link.send(
            link.framer.pack(
                "COMMAND_ACK", command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _handle_command(self, link: Link, msg) -> None:
        ts, tc = msg.target_system, msg.target_component
        if ts == 0:
            self._forward(link, msg)  # broadcast: forwarded, not answered (as recorded)
            return
        if not self._for_us(ts, tc):
            self.count(f"{link.name}: command for another system/component")
            return
        cmd = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            p += [msg.x / 1e7, msg.y / 1e7, msg.z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        sim = self.sim
        result = ap.RESULT_UNSUPPORTED
        if cmd == CMD_COMPONENT_ARM_DISARM:
            result = sim.arm_disarm(
                p[0] > 0.5, int(round(p[1])) == ap.FORCE_MAGIC if math.isfinite(p[1]) else False
            )
        elif cmd == CMD_DO_SET_MODE:
            if all(math.isfinite(v) for v in p[:3]):
                result = sim.set_mode(int(p[0]), int(p[1]), int(p[2]))
            else:
                result = ap.RESULT_DENIED
        elif cmd == CMD_NAV_TAKEOFF:
            result = sim.takeoff(p[6], self.cfg.home_alt_m)
        elif cmd == CMD_NAV_LAND:
            result = sim.land()
        elif cmd == CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(link, p[0], p[1])
        elif cmd == CMD_GET_MESSAGE_INTERVAL:
            name = self._stream_name(p[0])
            if name is None:
                result = ap.RESULT_DENIED
            else:
                iv = link.interval_s.get(name)
                us = -1 if iv is None else int(round(iv * 1e6))
                link.send(link.framer.pack("MESSAGE_INTERVAL", us, MSG[name]))
                result = ap.RESULT_ACCEPTED
        elif cmd == CMD_REQUEST_MESSAGE:
            result = self._request_message(link, p[0])
        elif cmd == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = self._request_message(link, MSG_AUTOPILOT_VERSION)
        self._ack(link, msg, cmd, result)

    def _stream_name(self, msgid: float) -> str | None:
        if not math.isfinite(msgid):
            return None
        for name, mid in MSG.items():
            if mid == int(msgid) and name in STREAMABLE:
                return name
        return None

    def _set_interval(self, link: Link, msgid: float, interval_us: float) -> int:
        name = self._stream_name(msgid)
        if name is None or not math.isfinite(interval_us):
            return ap.RESULT_DENIED
        if interval_us < 0:
            link.interval_s.pop(name, None)
            link.next_due.pop(name, None)
        elif interval_us == 0:
            if name in link.default_interval_s:
                link.interval_s[name] = link.default_interval_s[name]
                link.next_due[name] = self.sim.t_s
            else:
                link.interval_s.pop(name, None)
                link.next_due.pop(name, None)
        else:
            link.interval_s[name] = interval_us / 1e6
            link.next_due[name] = self.sim.t_s
        return ap.RESULT_ACCEPTED

    def _request_message(self, link: Link, msgid: float) -> int:
        if not math.isfinite(msgid):
            return ap.RESULT_DENIED
        mid = int(msgid)
        if mid == MSG_AUTOPILOT_VERSION:
            link.send(self._autopilot_version(link))
            return ap.RESULT_ACCEPTED
        name = self._stream_name(mid)
        if name is None:
            return ap.RESULT_UNSUPPORTED
        link.send(self._encode(link, name))
        return ap.RESULT_ACCEPTED

    def _autopilot_version(self, link: Link) -> bytes:
        uid = 0x5349544C00000000 | self.cfg.instance  # "SITL" + instance
        custom = bytes(8)
        return link.framer.pack(
            "AUTOPILOT_VERSION",
            CAPABILITIES,
            uid,
            FLIGHT_SW_VERSION,
            FLIGHT_SW_VERSION,
            0,
            1,
            0,
            0,
            *custom,
            *custom,
            *custom,
            *bytes(18),
        )

    # ------------------------------------------------------------------ parameters
    def _send_param(self, link: Link, index: int) -> None:
        spec = SPECS[index]
        value = encode_value(spec, self.sim.params[spec.name])
        link.send(link.framer.pack("PARAM_VALUE", value, len(SPECS), index, spec.name.encode(), spec.type))

    def _param_read(self, link: Link, msg) -> None:
        if msg.param_index >= 0:
            if msg.param_index < len(SPECS):
                self._send_param(link, msg.param_index)
            return
        name = (
            msg.param_id.rstrip("\x00")
            if isinstance(msg.param_id, str)
            else msg.param_id.decode(errors="replace")
        )
        i = INDEX.get(name)
        if i is not None:
            self._send_param(link, i)  # unknown names get no answer at all, as recorded

    def _param_set(self, link: Link, msg) -> None:
        name = (
            msg.param_id.rstrip("\x00")
            if isinstance(msg.param_id, str)
            else msg.param_id.decode(errors="replace")
        )
        i = INDEX.get(name)
        if i is None:
            self.count("PARAM_SET of an unknown parameter")
            return
        v = decode_value(SPECS[i], msg.param_value, msg.param_type)
        if v is None:
            self.count(f"PARAM_SET {name}: value rejected")
        else:
            self.sim.params.values[name] = v
        self._send_param(link, i)

    # ------------------------------------------------------------------ telemetry
    def _emit_telemetry(self) -> None:
        t = self.sim.t_s + 1e-9
        landed = self.sim.landed_state
        encode = self._encode
        fc = self.faults
        frozen_link = self.offboard if fc is not None and fc.frozen(self.sim.t_s) else None
        for link in self.links:
            nd = link.next_due
            if link is frozen_link:  # telemetry freeze: only HEARTBEAT goes out
                for name, iv in link.interval_s.items():
                    if t >= nd[name]:
                        if name == "HEARTBEAT":
                            link.send(encode(link, name))
                        due = nd[name] + iv
                        nd[name] = due if due > t else t - 1e-9 + iv
                continue
            if landed != link.landed_sent and "EXTENDED_SYS_STATE" in link.interval_s:
                nd["EXTENDED_SYS_STATE"] = t - 1e-9  # a landed-state change goes out at once
            if t < min(nd.values(), default=t + 1.0):
                continue
            for name, iv in link.interval_s.items():
                due = nd[name]
                if t >= due:
                    link.send(encode(link, name))
                    if name == "EXTENDED_SYS_STATE":
                        link.landed_sent = landed
                    due += iv
                    nd[name] = due if due > t else t - 1e-9 + iv

    def _flush_statustext(self) -> None:
        texts = self.sim.statustexts
        if not texts:
            return
        targets = [l for l in self.links if l.gcs_heard]
        for sev, text in texts:
            raw = text.encode()
            if len(raw) <= 50:
                chunks, sid = [raw], 0
            else:
                self._statustext_id = self._statustext_id % 65535 + 1
                sid = self._statustext_id
                chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)]
            for seq, chunk in enumerate(chunks):
                for link in targets:
                    link.send(link.framer.pack("STATUSTEXT", sev, chunk, sid, seq))
            log.info("STATUSTEXT %d %s", sev, text)
        texts.clear()

    def _geo(self, p_enu):
        lat = self.cfg.home_lat_deg + math.degrees(p_enu[1] / EARTH_RADIUS_M)
        lon = self.cfg.home_lon_deg + math.degrees(p_enu[0] / (EARTH_RADIUS_M * math.cos(self._lat0)))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), self.cfg.home_alt_m + p_enu[2]

    def _cached(self):
        """NED/FRD views of the state on the wire, computed once per simulated instant:
        (q_ned_frd, (roll, pitch, yaw) NED, p_ned, v_ned, omega_frd)."""
        sim = self.sim
        if self._cache_t != sim.t_s:
            s = sim.wire_state  # the estimate (sitl.estimator) when the profile has one, else truth
            roll, pitch, yaw = s.euler_rad
            # R_ned_frd = Rz(pi/2 - yaw_enu) Ry(-pitch_enu) Rx(roll): see offboard.frames
            yaw_ned = 0.5 * math.pi - yaw
            if yaw_ned >= math.pi:
                yaw_ned -= 2.0 * math.pi
            eul = (roll, -pitch, yaw_ned)
            q = euler_zyx_to_quat(roll, -pitch, yaw_ned)
            pe, ve = s.p_enu_m, s.v_enu_m_s
            om = sim.omega_meas
            self._cache = (q, eul, (pe[1], pe[0], -pe[2]), (ve[1], ve[0], -ve[2]), (om[0], -om[1], -om[2]))
            self._cache_t = sim.t_s
        return self._cache

    def _encode(self, link: Link, name: str) -> bytes:
        """Frame of telemetry message `name` for `link`; the payload is packed once per simulated
        instant and shared by both links (cache dropped whenever input is handled)."""
        t = self.sim.t_s
        if self._pl_t != t:
            self._pl_cache.clear()
            self._pl_t = t
        pl = self._pl_cache.get(name)
        if pl is None:
            pl = self._pl_cache[name] = self._payload(name)
        return link.framer.frame(FORMATS[name], pl)

    def _payload(self, name: str) -> bytes:
        """Packed payload of telemetry message `name` for the current state (link-independent)."""
        sim = self.sim
        s = sim.state
        t = sim.t_s
        ms = int(t * 1000.0 + 1e-6)
        if name == "ATTITUDE":
            q, (r, p, y), _, _, om = self._cached()
            return _P("ATTITUDE", ms, r, p, y, om[0], om[1], om[2])
        if name == "LOCAL_POSITION_NED":
            _, _, p, v, _ = self._cached()
            return _P("LOCAL_POSITION_NED", ms, p[0], p[1], p[2], v[0], v[1], v[2])
        if name == "ATTITUDE_QUATERNION":
            q, _, _, _, om = self._cached()
            return _P(
                "ATTITUDE_QUATERNION", ms, q[0], q[1], q[2], q[3], om[0], om[1], om[2], 0.0, 0.0, 0.0, 0.0
            )
        if name == "ODOMETRY":
            q, _, p, v, om = self._cached()
            cov = (NAN,) * 21
            return _P(
                "ODOMETRY",
                int(t * 1e6),
                p[0],
                p[1],
                p[2],
                q[0],
                q[1],
                q[2],
                q[3],
                v[0],
                v[1],
                v[2],
                om[0],
                om[1],
                om[2],
                *cov,
                *cov,
                1,
                1,
                0,
                8,
                100,
            )
        if name == "GLOBAL_POSITION_INT":
            lat, lon, alt = self._geo(s.p_enu_m)
            v = self._cached()[3]
            hdg = int(round(math.degrees(yaw_ned_from_enu(s.euler_rad[2])) * 100.0)) % 36000
            return _P(
                "GLOBAL_POSITION_INT",
                ms,
                lat,
                lon,
                int(round(alt * 1000)),
                int(round(s.p_enu_m[2] * 1000)),
                _i16(v[0] * 100),
                _i16(v[1] * 100),
                _i16(v[2] * 100),
                hdg,
            )
        if name == "HEARTBEAT":
            return _P("HEARTBEAT", sim.custom_mode(), 2, 12, sim.base_mode(), sim.system_status(), 3)
        if name == "SYS_STATUS":
            v_mv, cur_ca, rem = self._battery()
            return _P(
                "SYS_STATUS", 50348079, 50413615, 320915519, 120, v_mv, cur_ca, 0, 0, 0, 0, 0, 0, rem, 0, 0, 1
            )
        if name == "EXTENDED_SYS_STATE":
            return _P("EXTENDED_SYS_STATE", 0, sim.landed_state)
        if name == "BATTERY_STATUS":
            v_mv, cur_ca, rem = self._battery()
            volts = (v_mv,) + (65535,) * 9
            return _P(
                "BATTERY_STATUS",
                int(self._consumed_mah),
                -1,
                32767,
                *volts,
                cur_ca,
                0,
                1,
                1,
                rem,
                0,
                1,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        if name == "HOME_POSITION":
            lat, lon, alt = self._geo(sim.home_enu_m)
            h = enu_to_ned(sim.home_enu_m)
            tu = getattr(self, "_home_time_us", 0)
            return _P(
                "HOME_POSITION",
                lat,
                lon,
                int(round(alt * 1000)),
                h[0],
                h[1],
                h[2],
                1.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                tu,
            )
        if name == "ATTITUDE_TARGET":
            sp = sim.last_setpoint
            if sim.mode == ap.OFFBOARD and sp is not None:
                q, thrust = sp.q_ned_frd_echo, sp.thrust_norm
                r = flu_to_frd(sp.rates_flu_rad_s) if sp.rates_flu_rad_s is not None else (0.0, 0.0, 0.0)
            else:
                q, thrust = q_ned_frd_from_q_enu_flu(sim._att_sp), (sim._thrust_sp if sim.armed else 0.0)
                r = (0.0, 0.0, 0.0)
            return _P("ATTITUDE_TARGET", ms, q[0], q[1], q[2], q[3], r[0], r[1], r[2], thrust, 0)
        if name == "VFR_HUD":
            v = s.v_enu_m_s
            hdg = int(round(math.degrees(yaw_ned_from_enu(s.euler_rad[2])))) % 360
            thr = int(round(sim._thrust_sp * 100)) if sim.armed else 0
            return _P(
                "VFR_HUD", 0.0, math.hypot(v[0], v[1]), self.cfg.home_alt_m + s.p_enu_m[2], v[2], hdg, thr
            )
        if name == "GPS_RAW_INT":
            lat, lon, alt = self._geo(s.p_enu_m)
            v = s.v_enu_m_s
            vel = int(round(math.hypot(v[0], v[1]) * 100))
            cog = int(round(math.degrees(math.atan2(v[0], v[1])) * 100)) % 36000 if vel > 0 else 65535
            return _P(
                "GPS_RAW_INT",
                int(t * 1e6),
                lat,
                lon,
                int(round(alt * 1000)),
                70,
                110,
                min(vel, 65534),
                cog,
                3,
                10,
                int(round(alt * 1000)),
                900,
                1780,
                400,
                0,
                0,
            )
        raise KeyError(name)

    def _battery(self) -> tuple[int, int, int]:
        soc = max(0.0, 1.0 - self._consumed_mah / self.cfg.battery_capacity_mah)
        v = 14.0 + 2.2 * soc - 0.01 * self._current_a()
        return int(round(v * 1000)), int(round(self._current_a() * 100)), int(round(soc * 100))


def _lpn_time_ms(data: bytes) -> int | None:
    """Largest time_boot_ms of the LOCAL_POSITION_NED frames in a datagram (header scan)."""
    best = None
    i, n = 0, len(data)
    while i + 10 <= n and data[i] == 0xFD:
        if data[i + 7] == 32 and not data[i + 8] and not data[i + 9]:
            ms = int.from_bytes((data[i + 10 : i + 14] + bytes(4))[:4], "little")
            best = ms if best is None or ms > best else best
        i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
    return best


def _setpoint_time_ms(data: bytes) -> int | None:
    """time_boot_ms of the first SET_ATTITUDE_TARGET frame in a datagram (None: none)."""
    i, n = 0, len(data)
    while i + 10 <= n and data[i] == 0xFD:
        if data[i + 7] == MSG_SET_ATTITUDE_TARGET and not data[i + 8] and not data[i + 9]:
            return int.from_bytes((data[i + 10 : i + 14] + bytes(4))[:4], "little")
        i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
    return None


def _P(name: str, *values) -> bytes:
    return FORMATS[name].struct.pack(*values)


def _i16(x: float) -> int:
    x = int(round(x))
    return -32768 if x < -32768 else (32767 if x > 32767 else x)
