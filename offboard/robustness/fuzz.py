"""Fuzzing both MAVLink endpoints with random and mutated datagrams (`offboard faults fuzz`).

Datagrams (seeded `random.Random`): random bytes; well-framed MAVLink 2 frames (correct CRC) of
the messages each endpoint reads, with hostile field values (NaN, +-inf, 1e38, extreme integers,
random bytes in strings); and mutations of such frames: truncated, a flipped bit, a wrong length
byte, a huge length, the signed flag with a junk signature, several frames glued together,
MAVLink 1 headers.

* SITL: every datagram goes through `Sitl.handle_datagram` (the function every UDP datagram of
  the SITL goes through), with a plant period stepped every 10 datagrams.
* Daemon: every datagram is sent over UDP from the autopilot's own address to a
  `MavlinkTransport` (the daemon's reader), and every message it yields goes to the daemon's
  dispatcher (`Daemon._dispatch`, the function every received message goes through) with the
  protocol in its streaming phase.

Verdicts: no exception escapes either endpoint, and none is raised inside a message handler
(both endpoints catch a handler's exception so that one bad message cannot stop them, and count
it: the SITL's "<link>: error handling <type>: <exception>" counters, the daemon's
`handler_errors`; a fuzzed input that makes a handler raise is a bug found, not a drop); the
SITL plant stays finite, the torque it applied in the airframe's box, with nothing clamped by its
actuator limits (`Simulation.saturation`); afterwards each endpoint still serves a
genuine peer (the SITL answers a PARAM_REQUEST_READ; the daemon accepts a genuine HEARTBEAT and
a genuine state sample); the counters say what was dropped.
"""

from __future__ import annotations

import math
import random
import re
import socket
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from offboard.daemon.core import HANDLED_MESSAGE_IDS, Daemon, DaemonOptions
from offboard.evaluation.sim import load_sim_mission
from offboard.link.address import parse_connection
from offboard.link.protocol import OffboardProtocol
from offboard.link.transport import MavlinkTransport
from sitl.autopilot import SimConfig
from sitl.sensors import NO_NOISE
from sitl.server import Sitl, SitlConfig
from sitl.wire import Framer, MessageFormat

#: how each endpoint names an exception it caught in a message handler: part of the SITL's
#: counter key (sitl/server.py, `Sitl.handle_datagram`), the daemon's event for the first one
#: (offboard/daemon/intake.py, `_dispatch`)
SITL_HANDLER_ERROR = ": error handling "
DAEMON_HANDLER_ERROR = "ignored a malformed "

HOSTILE_FLOATS = (math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0, -0.0, 1e-45, 3.4e38)

#: messages each endpoint reads (pymavlink classes)
SITL_READS = (
    mavlink.MAVLink_set_attitude_target_message,
    mavlink.MAVLink_command_long_message,
    mavlink.MAVLink_command_int_message,
    mavlink.MAVLink_param_set_message,
    mavlink.MAVLink_param_request_read_message,
    mavlink.MAVLink_param_request_list_message,
    mavlink.MAVLink_heartbeat_message,
    mavlink.MAVLink_ping_message,
    mavlink.MAVLink_timesync_message,
    mavlink.MAVLink_mission_request_list_message,
    mavlink.MAVLink_manual_control_message,
)
DAEMON_READS = (
    mavlink.MAVLink_heartbeat_message,
    mavlink.MAVLink_sys_status_message,
    mavlink.MAVLink_param_value_message,
    mavlink.MAVLink_attitude_quaternion_message,
    mavlink.MAVLink_local_position_ned_message,
    mavlink.MAVLink_command_ack_message,
    mavlink.MAVLink_battery_status_message,
    mavlink.MAVLink_statustext_message,
    mavlink.MAVLink_odometry_message,
)


def _value(rng: random.Random, code: str):
    if code in "fd":
        return rng.choice(HOSTILE_FLOATS) if rng.random() < 0.5 else rng.uniform(-1e4, 1e4)
    if code == "c" or code == "s":
        return bytes(rng.randrange(256) for _ in range(1))
    lim = {"b": 7, "B": 8, "h": 15, "H": 16, "i": 31, "I": 32, "q": 63, "Q": 64}[code]
    if code.islower():
        return rng.choice((-(1 << lim), (1 << lim) - 1, 0, -1, rng.randrange(-(1 << lim), 1 << lim)))
    return rng.choice((0, (1 << lim) - 1, 1, rng.randrange(1 << lim)))


def _payload(
    rng: random.Random, fmt: MessageFormat, fields: tuple[str, ...] = (), fixed: dict | None = None
) -> bytes:
    """Random field values; `fixed` (field name -> value) sets those of `fields` (the message's
    fields in wire order, one per struct item) it names."""
    vals = []
    tokens = re.findall(r"(\d*)([a-zA-Z])", fmt.struct.format.lstrip("<"))
    for k, (count, code) in enumerate(tokens):
        n = int(count) if count else 1
        if fixed and k < len(fields) and fields[k] in fixed:
            vals.append(fixed[fields[k]])
        elif code == "s":
            vals.append(bytes(rng.randrange(256) for _ in range(n)))
        else:
            vals.extend(_value(rng, code) for _ in range(n))
    return fmt.struct.pack(*vals)


@dataclass
class Generator:
    """Datagrams from (`sysid`, `compid`). With `target` (system, component), half the frames of
    messages with target fields are addressed to it, so that their hostile values get past the
    receiver's target check into its handlers (random targets alone almost never match)."""

    rng: random.Random
    reads: tuple
    sysid: int
    compid: int
    target: tuple[int, int] | None = None
    formats: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.formats = [(MessageFormat(c), tuple(c.ordered_fieldnames)) for c in self.reads]
        self.framer = Framer(self.sysid, self.compid)

    def valid(self) -> bytes:
        fmt, fields = self.rng.choice(self.formats)
        fixed = None
        if self.target is not None and self.rng.random() < 0.5:
            ts, tc = self.target
            fixed = {"target_system": ts, "target_component": tc, "target": ts}
        return self.framer.frame(fmt, _payload(self.rng, fmt, fields, fixed))

    def datagram(self) -> bytes:
        rng = self.rng
        k = rng.random()
        if k < 0.15:
            return bytes(rng.randrange(256) for _ in range(rng.randrange(0, 300)))
        frame = bytearray(self.valid())
        if k < 0.55:
            return bytes(frame)
        if k < 0.63:
            return bytes(frame[: rng.randrange(0, len(frame))])  # truncated
        if k < 0.71:
            i = rng.randrange(len(frame))
            frame[i] ^= 1 << rng.randrange(8)  # bit flip
            return bytes(frame)
        if k < 0.78:
            frame[1] = rng.randrange(256)  # wrong length
            return bytes(frame)
        if k < 0.83:
            frame[1] = 255  # huge count
            return bytes(frame) + bytes(rng.randrange(256) for _ in range(rng.randrange(0, 400)))
        if k < 0.88:
            frame[2] |= 1  # junk signature
            return bytes(frame) + bytes(rng.randrange(256) for _ in range(13))
        if k < 0.95:
            return b"".join(self.valid() for _ in range(rng.randrange(2, 8)))  # glued frames
        n = rng.randrange(0, 40)  # MAVLink 1 header
        return bytes((0xFE, n, rng.randrange(256), self.sysid, self.compid, rng.randrange(256))) + bytes(
            rng.randrange(256) for _ in range(n + 2)
        )


@dataclass
class EndpointReport:
    name: str
    datagrams: int = 0
    crashes: int = 0
    first_crash: str = ""
    #: exceptions a message handler raised that the endpoint caught and counted
    handler_errors: int = 0
    first_handler_error: str = ""
    healthy_after: bool = False
    counters: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.crashes == 0 and self.handler_errors == 0 and self.healthy_after


@dataclass
class FuzzReport:
    sitl: EndpointReport
    daemon: EndpointReport

    @property
    def ok(self) -> bool:
        return self.sitl.ok and self.daemon.ok

    def lines(self) -> list[str]:
        out = []
        for r in (self.sitl, self.daemon):
            top = sorted(r.counters.items(), key=lambda kv: -kv[1])[:8]
            out.append(
                f"{r.name}: {r.datagrams} datagrams, {r.crashes} escaped exceptions"
                f"{' (' + r.first_crash + ')' if r.first_crash else ''}"
                + (
                    f", {r.handler_errors} caught in handlers ({r.first_handler_error})"
                    if r.handler_errors
                    else ""
                )
                + ", serves a genuine peer "
                f"afterwards: {'yes' if r.healthy_after else 'NO'}; counters: "
                + ", ".join(f"{k} {v}" for k, v in top)
            )
        out.append("fuzz: " + ("PASS" if self.ok else "FAIL"))
        return out


def _arm_in_offboard(sitl: Sitl, addr: tuple[str, int]) -> None:
    """Bring the SITL to an armed OFFBOARD climb first, as a genuine client does (setpoints,
    DO_SET_MODE OFFBOARD, ARM), so that the fuzzed traffic meets a running attitude law and plant
    rather than a vehicle on the ground."""
    enc = mavlink.MAVLink(None, srcSystem=254, srcComponent=191)

    def setpoint() -> None:
        sp = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, (1.0, 0.0, 0.0, 0.0), 0, 0, 0, 0.6)
        sitl.handle_datagram(sitl.offboard, sp.pack(enc), addr)
        sitl.step_period()

    for _ in range(20):
        setpoint()
    for cmd in (
        mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0),  # DO_SET_MODE OFFBOARD
        mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),  # ARM
    ):
        sitl.handle_datagram(sitl.offboard, cmd.pack(enc), addr)
        for _ in range(5):
            setpoint()


def fuzz_sitl(count: int, seed: int = 0) -> EndpointReport:
    rep = EndpointReport("sitl")
    sitl = Sitl(
        SitlConfig(
            sim=SimConfig(dynamics="rigid", gyro=NO_NOISE, boot_s=0.0),
            offboard_port=0,
            gcs_port=0,
            offboard_remote_port=9,
            gcs_remote_port=9,
        )
    ).start()
    gen = Generator(random.Random(seed), SITL_READS, 254, 191, target=(1, 1))
    addr = ("127.0.0.1", 40000)
    armed_periods = 0
    try:
        _arm_in_offboard(sitl, addr)
        for i in range(count):
            d = gen.datagram()
            try:
                sitl.handle_datagram(sitl.offboard if i % 4 else sitl.gcs, d, addr)
                if i % 10 == 0:
                    sitl.step_period()
                    armed_periods += sitl.sim.armed
            except Exception as exc:  # an escaped exception is the failure we look for
                rep.crashes += 1
                rep.first_crash = rep.first_crash or f"{type(exc).__name__}: {exc}"
            rep.datagrams += 1
        s = sitl.sim.state
        finite = all(math.isfinite(x) for x in s.p_enu_m + s.v_enu_m_s + s.q_enu_flu + s.omega_flu_rad_s)
        # plant side: the torque the actuators applied is in the airframe's box, and the plant
        # never had to clamp what the attitude law asked (its saturation counters)
        sim = sitl.sim
        lim = sim.actuator_limits.torque_max_flu_nm
        in_box = (
            all(abs(t) <= m for t, m in zip(sim.torque_applied_flu_nm, lim))
            and sim.saturation.torque_clamped_steps == [0, 0, 0]
            and sim.saturation.thrust_clamped_steps == 0
        )
        # a genuine client: PARAM_REQUEST_READ must be answered with PARAM_VALUE
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        client.bind(("127.0.0.1", 0))
        client.settimeout(2.0)
        try:
            sitl.offboard.remote = client.getsockname()
            enc = mavlink.MAVLink(None, srcSystem=254, srcComponent=191)
            req = mavlink.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1).pack(enc)
            sitl.handle_datagram(sitl.offboard, req, client.getsockname())
            got = False
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            for _ in range(50):
                try:
                    data = client.recv(65535)
                except TimeoutError:
                    break
                for m in parser.parse_buffer(data) or []:
                    if m.get_type() == "PARAM_VALUE" and m.param_id == "COM_OF_LOSS_T":
                        got = True
                if got:
                    break
        finally:
            client.close()
        rep.healthy_after = finite and in_box and got
        rep.counters = {**sitl.counters, **sitl.sim.counters, "periods armed": armed_periods}
        caught = {k: v for k, v in sitl.counters.items() if SITL_HANDLER_ERROR in k}
        rep.handler_errors = sum(caught.values())
        rep.first_handler_error = next(iter(caught), "")
    finally:
        sitl.stop()
    return rep


def fuzz_daemon(count: int, seed: int = 0) -> EndpointReport:
    rep = EndpointReport("daemon")
    link = MavlinkTransport(parse_connection("udpin://127.0.0.1:0"))
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    dest = link.local_address
    assert dest is not None  # bound above
    mission = load_sim_mission("default")
    daemon = Daemon(link, mission, options=DaemonOptions(status_line=False, read_params=False))
    daemon.target_system = 1
    link.set_target(1)
    daemon.proto = OffboardProtocol(daemon._protocol_config())
    link.set_message_filter(set(HANDLED_MESSAGE_IDS))
    daemon._build_controller(link.now())
    gen = Generator(random.Random(seed + 1), DAEMON_READS, 1, 1, target=(254, 191))
    msgs_total = 0
    try:
        batch = 64
        sent = 0
        while sent < count:
            n = min(batch, count - sent)
            for _ in range(n):
                peer.sendto(gen.datagram(), dest)
            sent += n
            got = 0
            for _ in range(20):  # read what arrived (bounded waits)
                try:
                    msgs = link.poll(0.01)
                except Exception as exc:
                    rep.crashes += 1
                    rep.first_crash = rep.first_crash or f"transport {type(exc).__name__}: {exc}"
                    msgs = []
                for m, t in msgs:
                    msgs_total += 1
                    try:
                        daemon._dispatch(m, t)
                    except Exception as exc:
                        rep.crashes += 1
                        rep.first_crash = rep.first_crash or f"dispatch {type(exc).__name__}: {exc}"
                got += len(msgs)
                if not msgs:
                    break
        rep.datagrams = sent
        # a genuine HEARTBEAT from the autopilot is still taken
        enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        before = daemon.supervisor.last_heartbeat_s
        peer.sendto(mavlink.MAVLink_heartbeat_message(2, 12, 1 | 128, 6 << 16, 4, 3).pack(enc), dest)
        ok = False
        for _ in range(100):
            for m, t in link.poll(0.02):
                daemon._dispatch(m, t)
            if daemon.supervisor.last_heartbeat_s != before:
                ok = True
                break
        # ... and a genuine state sample (ATTITUDE_QUATERNION + LOCAL_POSITION_NED) is accepted:
        # no stuck state, whatever clock values the fuzz left behind
        acc0 = daemon.decoder.counters.accepted
        for k in range(3):
            t_ms = 5000 + 10 * k
            q = (1.0, 0.0, 0.0, 0.0)
            peer.sendto(
                mavlink.MAVLink_attitude_quaternion_message(t_ms, *q, 0, 0, 0).pack(enc)
                + mavlink.MAVLink_local_position_ned_message(t_ms, 0, 0, -1, 0, 0, 0).pack(enc),
                dest,
            )
        for _ in range(100):
            for m, t in link.poll(0.02):
                daemon._dispatch(m, t)
            if daemon.decoder.counters.accepted > acc0:
                break
        rep.healthy_after = ok and daemon.decoder.counters.accepted > acc0
        rep.handler_errors = daemon.handler_errors
        rep.first_handler_error = next((e for e in daemon.events.lines if DAEMON_HANDLER_ERROR in e), "")
        c = daemon.decoder.counters
        rep.counters = {
            "messages decoded": msgs_total,
            "bad packets": link.bad_packets,
            "not decoded (unread ids)": link.skipped,
            "handler errors": daemon.handler_errors,
            "telemetry accepted": c.accepted,
            **{f"telemetry rejected {k}": v for k, v in c.rejected.items()},
        }
    finally:
        link.close()
        peer.close()
    return rep


def fuzz_both(count: int, seed: int = 0) -> FuzzReport:
    return FuzzReport(fuzz_sitl(count, seed), fuzz_daemon(count, seed))
