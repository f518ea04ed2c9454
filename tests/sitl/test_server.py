"""The MAVLink endpoint: framing, clocks (lockstep and realtime threads), bad input, params."""

from __future__ import annotations

import itertools
import math
import struct
import time
import types

import pytest
from pymavlink.dialects.v20 import common as mavlink

import sitl.clock
from offboard.errors import ConfigError
from sitl.clock import SIM_FREE_RUN, FreeRun
from sitl.server import STREAMABLE, Sitl, SitlConfig
from sitl.wire import Framer, crc_mcrf4xx
from tests.sitl.helpers import Client, hand_stepped_sitl, quick_sim, run_for, step


# ------------------------------------------------------------------------ framing
def test_crc_matches_pymavlink():
    """Independent evidence: pymavlink's pure-Python X.25 CRC on the same bytes."""
    from pymavlink.generator.mavcrc import x25crc

    data = bytes(range(256)) * 3
    assert crc_mcrf4xx(data) == x25crc(data).crc


@pytest.mark.parametrize(
    "build",
    [
        lambda: (
            "ATTITUDE",
            (1234, 0.1, -0.2, 3.0, 0.01, 0.02, -0.03),
            mavlink.MAVLink_attitude_message(1234, 0.1, -0.2, 3.0, 0.01, 0.02, -0.03),
        ),
        lambda: (
            "HEARTBEAT",
            (393216, 2, 12, 145, 4, 3),
            mavlink.MAVLink_heartbeat_message(2, 12, 145, 393216, 4, 3),
        ),
        lambda: (
            "STATUSTEXT",
            (6, b"Armed by external command", 0, 0),
            mavlink.MAVLink_statustext_message(6, b"Armed by external command", 0, 0),
        ),
        lambda: (
            "COMMAND_ACK",
            (400, 1, 0, 0, 254, 191),
            mavlink.MAVLink_command_ack_message(400, 1, 0, 0, 254, 191),
        ),
        lambda: ("EXTENDED_SYS_STATE", (0, 0), mavlink.MAVLink_extended_sys_state_message(0, 0)),
    ],
)
def test_framer_is_byte_identical_to_pymavlink(build):
    """Independent evidence: pymavlink's generated encoder (MAVLink 2, zero-trimmed payload)."""
    name, values, msg = build()
    fr = Framer(1, 1)
    fr.seq = 77
    ref = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    ref.seq = 77
    assert fr.pack(name, *values) == msg.pack(ref)


# ------------------------------------------------------------------------ lockstep thread
def _lockstep_run(seed: int, n: int = 300):
    """A client that computes one setpoint per LOCAL_POSITION_NED sample (like the daemon) and
    arms after 100 of them; returns every telemetry packet the offboard link sent."""
    off = Client(254, 191)
    sitl = Sitl(
        SitlConfig(
            sim=quick_sim(seed=seed),
            clock="lockstep",
            lockstep_timeout_s=5.0,
            offboard_port=0,
            gcs_port=0,
            offboard_remote_port=off.port,
            gcs_remote_port=off.port + 0,
        )
    )
    raw: list[bytes] = []
    try:
        sitl.start()
        off.remote = ("127.0.0.1", sitl.offboard_port)
        sitl.start_thread()
        off.command(511, 32, 10000)
        assert off.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 511, 5.0)
        off.command(176, 1, 6)
        assert off.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 176, 5.0)
        last_ms = -1
        lpn_ms = []
        for k in range(n):
            thrust = 0.1 if k < 100 else 0.6
            off.setpoint((1.0, 0.0, 0.0, 0.0), thrust)
            m = off.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > last_ms, 5.0)  # noqa: B023 -- waited on at once
            assert m is not None
            last_ms = m.time_boot_ms
            lpn_ms.append(last_ms)
            if k == 100:
                off.command(400, 1)
                assert (
                    off.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 400, 5.0).result
                    == 0
                )
        time.sleep(0.05)
        off.read()
        raw = [m.get_msgbuf() for m in off.log if m.get_srcSystem() == 1]
        return raw, lpn_ms, sitl.sim.t_s
    finally:
        sitl.stop()
        off.close()


def test_lockstep_one_period_per_setpoint():
    """Lockstep: each SET_ATTITUDE_TARGET advances exactly one 10 ms period, and at the asked
    100 Hz a LOCAL_POSITION_NED comes out every period (consecutive samples 10 ms apart)."""
    _, lpn_ms, t_end = _lockstep_run(seed=1, n=200)
    assert all(b - a == 10 for a, b in itertools.pairwise(lpn_ms))
    assert t_end == pytest.approx(0.01 * 200, abs=1e-9)


def test_lockstep_same_seed_same_inputs_identical_telemetry():
    """Determinism: two lockstep runs with the same seed and inputs (noise and disturbances on)
    give byte-identical telemetry; another seed gives different gyro readings."""
    a, _, _ = _lockstep_run(seed=7)
    b, _, _ = _lockstep_run(seed=7)
    c, _, _ = _lockstep_run(seed=8)
    assert len(a) > 1000 and a == b
    assert a != c


class DrivenClock:
    """Stands in for `time` and `select` in sitl.clock, so that a test drives the serving loops'
    clock: no wall time passes; each select() advances the clock by its timeout (at least 1 us,
    so that the loop always moves on) and reports no datagram."""

    def __init__(self, monkeypatch) -> None:
        self.now_s = 1000.0
        monkeypatch.setattr(sitl.clock, "time", types.SimpleNamespace(monotonic=lambda: self.now_s))
        monkeypatch.setattr(sitl.clock, "select", types.SimpleNamespace(select=self._select))

    def _select(self, r, w, x, timeout_s):
        self.now_s += max(timeout_s, 1e-6)
        return [], [], []


def test_lockstep_silent_client_advances_at_real_time(monkeypatch):
    """Lockstep without any setpoint: nothing advances for lockstep_timeout_s (0.1 s), then it
    runs at real time (so that the offboard-loss failsafe and a silent client cannot hang it):
    the first period at 0.1 s, 1 s of simulated time by 1.09 s of the (driven) clock."""
    clock = DrivenClock(monkeypatch)
    sitl = Sitl(
        SitlConfig(
            sim=quick_sim(),
            clock="lockstep",
            lockstep_timeout_s=0.1,
            offboard_port=0,
            gcs_port=0,
            offboard_remote_port=9,
            gcs_remote_port=9,
        )
    )
    first_step = []

    def stop() -> bool:
        if sitl.sim.t_s > 0 and not first_step:
            first_step.append(clock.now_s - t0)
        return sitl.sim.t_s >= 1.0 - 1e-9 or clock.now_s - t0 > 10.0

    try:
        sitl.start()
        t0 = clock.now_s
        sitl.serve_forever(should_stop=stop)
        elapsed = clock.now_s - t0
    finally:
        sitl.stop()
    assert first_step == [pytest.approx(0.1, abs=1e-5)]
    assert sitl.sim.t_s == pytest.approx(1.0, abs=1e-9)
    assert elapsed == pytest.approx(0.1 + 0.99, abs=1e-4)


def test_realtime_speed_factor(monkeypatch):
    """Realtime clock with --speed 4: 4 simulated seconds per second of the (driven) clock,
    2 s simulated in 0.5 s; with --speed 1, 1 s in 1 s."""
    for speed, sim_s in ((4.0, 2.0), (1.0, 1.0)):
        assert _realtime_run(monkeypatch, speed, sim_s) == pytest.approx(sim_s / speed, abs=1e-4)


def _realtime_run(monkeypatch, speed: float, sim_s: float) -> float:
    """Seconds of the driven clock the realtime loop takes to simulate `sim_s`."""
    clock = DrivenClock(monkeypatch)
    sitl = Sitl(
        SitlConfig(
            sim=quick_sim(),
            clock="realtime",
            speed=speed,
            offboard_port=0,
            gcs_port=0,
            offboard_remote_port=9,
            gcs_remote_port=9,
        )
    )
    try:
        sitl.start()
        t0 = clock.now_s
        sitl.serve_forever(should_stop=lambda: sitl.sim.t_s >= sim_s - 1e-9 or clock.now_s - t0 > 10.0)
        elapsed = clock.now_s - t0
    finally:
        sitl.stop()
    assert sitl.sim.t_s == pytest.approx(sim_s, abs=1e-9)
    return elapsed


# ------------------------------------------------------------------------ bad input
def test_malformed_datagrams_are_counted_not_fatal():
    """Bad input: random bytes, a truncated frame, a frame with a broken CRC and an unknown
    message id are counted; the SITL keeps answering commands."""
    with hand_stepped_sitl() as (sitl, off, _gcs):
        good = mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(off.mav)
        bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
        unknown = Framer(254, 191).frame(
            type("F", (), {"msgid": 60000, "crc_extra": 0, "crc_extra_byte": b"\x00"})(), b"\x01\x02"
        )
        for data in (b"\x00\xff garbage \xfd", good[:7], bad_crc, unknown, b""):
            off.send_raw(data)
        sitl.poll(0.2)
        step(sitl)
        off.command(512, 148)
        sitl.poll(0.2)
        ack = off.wait_for(lambda m: m.get_type() == "COMMAND_ACK", 2.0)
        assert ack is not None and ack.result == 0
        assert sum(v for k, v in sitl.counters.items() if k.startswith("offboard:")) >= 3


@pytest.mark.parametrize(
    "q,why",
    [
        ((math.nan, 0.0, 0.0, 0.0), "non-finite quaternion"),
        ((0.0, 0.0, 0.0, 0.0), "zero quaternion"),
        ((1.0, math.inf, 0.0, 0.0), "non-finite quaternion"),
    ],
)
def test_bad_quaternion_setpoints_are_ignored(q, why):
    """Bad input: NaN/inf/zero quaternions are ignored as PX4 does (no proof of life: arming in
    OFFBOARD stays refused) and counted with the reason."""
    with hand_stepped_sitl() as (sitl, off, _gcs):
        off.command(176, 1, 6)
        for _ in range(30):
            off.setpoint(q, 0.5)
            sitl.poll(0.2)
            step(sitl)
        assert sitl.counters[f"setpoint ignored: {why}"] == 30
        off.read()
        off.command(400, 1)
        sitl.poll(0.2)
        ack = off.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 400, 2.0)
        assert ack.result == 1  # TEMPORARILY_REJECTED


def test_non_unit_quaternion_is_normalised_and_thrust_clamped():
    """Bad input: a non-unit quaternion is normalised and thrust 1.5 is clamped to 1.0; the
    ATTITUDE_TARGET echo shows what is flown; both are counted."""
    with hand_stepped_sitl() as (sitl, off, _gcs):
        off.command(176, 1, 6)
        off.command(511, 83, 10000)
        off.setpoint((2.0, 0.0, 0.0, 0.0), 1.5)
        sitl.poll(0.2)
        step(sitl, (off,))
        echo = [m for m in off.read() if m.get_type() == "ATTITUDE_TARGET"][-1]
        assert tuple(echo.q) == (1.0, 0.0, 0.0, 0.0) and echo.thrust == 1.0
        assert sitl.sim.counters == {"setpoint_quaternion_normalised": 1, "setpoint_thrust_clamped": 1}


def test_setpoint_for_another_system_is_ignored():
    """Foreign target: a SET_ATTITUDE_TARGET for system 9 is not applied and is counted."""
    with hand_stepped_sitl() as (sitl, off, _gcs):
        off.setpoint((1.0, 0.0, 0.0, 0.0), 0.3, target=(9, 1))
        sitl.poll(0.2)
        assert sitl.sim.last_setpoint is None
        assert sitl.counters["offboard: SET_ATTITUDE_TARGET for another system"] == 1


# ------------------------------------------------------------------------ parameters
def test_param_set_int32_bytewise_changes_failsafe_action():
    """PARAM_SET of COM_OBL_RC_ACT = 4 (INT32, bytewise) is echoed and makes the offboard-loss
    failsafe land (AUTO.LAND) instead of POSCTL."""
    with hand_stepped_sitl() as (sitl, off, _gcs):
        wire = struct.unpack("<f", struct.pack("<i", 4))[0]
        off.send(
            mavlink.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", wire, mavlink.MAV_PARAM_TYPE_INT32)
        )
        sitl.poll(0.2)
        pv = off.wait_for(lambda m: m.get_type() == "PARAM_VALUE", 2.0)
        assert (
            pv.param_id == "COM_OBL_RC_ACT" and struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 4
        )
        off.command(176, 1, 6)
        for _ in range(50):
            off.setpoint((1.0, 0.0, 0.0, 0.0), 0.6)
            sitl.poll(0.2)
            step(sitl, (off,))
        off.command(400, 1)
        sitl.poll(0.2)
        for _ in range(100):
            off.setpoint((1.0, 0.0, 0.0, 0.0), 0.6)
            sitl.poll(0.2)
            step(sitl, (off,))
        run_for(sitl, 1.2, (off,))
        assert sitl.sim.mode == (4, 6) and sitl.sim.failsafe


def test_param_request_list_is_complete():
    """PARAM_REQUEST_LIST returns every parameter once, indices 0..N-1, param_count N."""
    from sitl.params import SPECS

    with hand_stepped_sitl() as (sitl, off, _gcs):
        off.send(mavlink.MAVLink_param_request_list_message(1, 1))
        sitl.poll(0.2)
        time.sleep(0.05)
        pvs = [m for m in off.read() if m.get_type() == "PARAM_VALUE"]
        assert sorted(m.param_index for m in pvs) == list(range(len(SPECS)))
        assert {m.param_count for m in pvs} == {len(SPECS)}


def test_battery_drains_with_thrust():
    """Battery model: 10 s armed at hover thrust draws (0.5 A + 1 A/N * 14.7 N) * 10 s = 42.3 mAh
    (by hand), reported in BATTERY_STATUS.current_consumed; voltage below the 16.2 V of full."""
    with hand_stepped_sitl() as (sitl, off, _gcs):
        off.command(176, 1, 6)
        off.setpoint((1.0, 0.0, 0.0, 0.0), 0.5)
        sitl.poll(0.2)
        off.command(400, 1)
        sitl.poll(0.2)
        for _ in range(1000):
            sitl.sim.setpoint((1.0, 0.0, 0.0, 0.0), 0.5, 7, None)
            step(sitl, (off,))
        assert sitl.sim.armed
        off.read()
        off.command(512, 147)
        sitl.poll(0.2)
        bs = off.wait_for(lambda m: m.get_type() == "BATTERY_STATUS", 2.0)
        assert bs.current_consumed == int((0.5 + 1.5 * 9.80665) * 10.0 / 3.6)
        assert bs.voltages[0] < 16200 and bs.battery_remaining == 99


def test_ping_and_timesync_requests_answered():
    """PING (target 0) is answered with the same time_usec/seq addressed to the asker;
    TIMESYNC with tc1 = 0 is answered with tc1 = simulated time in ns and ts1 echoed."""
    with hand_stepped_sitl() as (sitl, off, _gcs):
        run_for(sitl, 0.5)
        off.read()
        off.send(mavlink.MAVLink_ping_message(123456, 7, 0, 0))
        off.send(mavlink.MAVLink_timesync_message(0, 987654321))
        sitl.poll(0.2)
        sitl.poll(0.05)
        time.sleep(0.02)
        got = off.read()
        ping = [m for m in got if m.get_type() == "PING"]
        ts = [m for m in got if m.get_type() == "TIMESYNC"]
        assert [(m.time_usec, m.seq, m.target_system, m.target_component) for m in ping] == [
            (123456, 7, 254, 191)
        ]
        assert [(m.tc1, m.ts1) for m in ts] == [(int(sitl.sim.t_s * 1e9), 987654321)]


# ------------------------------------------------------------------------ the lockstep free run
def _lockstep_read_of(n_setpoints: int, free_run: FreeRun) -> int:
    """Periods the lockstep clock steps for `n_setpoints` SET_ATTITUDE_TARGET queued on the
    offboard socket and read in one go (the loop stops after that read; no free run: 5 s)."""
    sitl = Sitl(
        SitlConfig(
            sim=quick_sim(),
            clock="lockstep",
            lockstep_timeout_s=5.0,
            free_run=free_run,
            offboard_port=0,
            gcs_port=0,
            offboard_remote_port=9,
            gcs_remote_port=9,
        )
    ).start()
    client = Client(255, 190, sitl.offboard_port)
    try:
        for _ in range(n_setpoints):
            client.setpoint()
        time.sleep(0.05)  # all of them queued before the first read (loopback)
        deadline = time.monotonic() + 5.0
        sitl.serve_forever(
            on_period=lambda _t: sitl.request_stop(), should_stop=lambda: time.monotonic() > deadline
        )
        return sitl.steps
    finally:
        sitl.stop()
        client.close()


def test_lockstep_one_period_per_setpoint_or_per_read():
    """Three setpoints queued: `sitl`'s default steps three periods, `FreeRun.step_per_read`
    (offboard sim's SIM_FREE_RUN) one for the whole read (a client's backlog is not kept)."""
    assert _lockstep_read_of(3, FreeRun()) == 3
    assert _lockstep_read_of(3, FreeRun(step_per_read=True)) == 1
    assert SIM_FREE_RUN.step_per_read


def _sim_free_run_sitl() -> Sitl:
    """A started lockstep SITL with `offboard sim`'s free run, sending nowhere (port 9)."""
    return Sitl(
        SitlConfig(
            sim=quick_sim(),
            clock="lockstep",
            free_run=SIM_FREE_RUN,
            offboard_port=0,
            gcs_port=0,
            offboard_remote_port=9,
            gcs_remote_port=9,
        )
    ).start()


def test_lockstep_free_run_after_offboard_at_its_speed(monkeypatch):
    """Once the client has flown OFFBOARD and the autopilot flies itself (AUTO.LAND after the
    mission), a silent client's plant runs free after `after_offboard_s` at
    `after_offboard_speed` x real time: with SIM_FREE_RUN the first free period 0.01 s after the
    last setpoint, then 10 ms periods at 50x (0.2 ms of the driven clock each)."""
    clock = DrivenClock(monkeypatch)
    srv = _sim_free_run_sitl()
    # what the loop reads first: one setpoint (the offboard socket ready, the read "ticks"), in
    # OFFBOARD; then nothing (the driven clock's select)
    reads = iter([True])
    monkeypatch.setattr(srv, "_drain", lambda s, lockstep, per_read=False: next(reads, False))
    monkeypatch.setattr(sitl.clock, "select", types.SimpleNamespace(select=lambda r, w, x, t: (r, [], [])))
    srv.sim.mode = sitl.clock.OFFBOARD
    at: list[float] = []  # the driven clock at the setpoint's read, then at each free period

    def on_period(t_s: float) -> None:
        if not at:  # the setpoint's read: the autopilot now lands on its own
            srv.sim.mode = (4, 6)
            monkeypatch.setattr(sitl.clock, "select", types.SimpleNamespace(select=clock._select))
        at.append(clock.now_s)

    try:
        srv.serve_forever(on_period=on_period, should_stop=lambda: srv.sim.t_s >= 1.0 - 1e-9)
    finally:
        srv.stop()
    assert (SIM_FREE_RUN.after_offboard_s, SIM_FREE_RUN.after_offboard_speed) == (0.01, 50.0)
    assert at[1] - at[0] == pytest.approx(0.01, abs=1e-5)  # the silence before the free run
    assert len(at) == 1 + 100  # the read (no period stepped here) and 100 free periods to 1 s
    assert at[-1] - at[1] == pytest.approx(99 * 0.01 / 50.0, abs=1e-5)


def test_lockstep_first_free_run_waits_for_the_clients_silence(monkeypatch):
    """Before the first setpoint the plant runs on its own only once nothing has been heard for
    `before_first_s` (SIM_FREE_RUN: 0.05 s): a client that is still setting up (here a datagram
    every 0.03 s for 0.3 s of the driven clock: commands, requests) holds it; the first free
    period comes 0.05 s after its last datagram, then real time."""
    clock = DrivenClock(monkeypatch)
    srv = _sim_free_run_sitl()
    t0 = clock.now_s
    heard = [t0 + 0.03 * k for k in range(1, 11)]  # the client's datagrams, the last at +0.3 s

    def select(r, w, x, timeout_s):  # the driven clock, a datagram due within the wait: ready
        due = [t for t in heard if clock.now_s < t <= clock.now_s + timeout_s]
        if due:
            clock.now_s = due[0]
            return r[:1], [], []
        clock.now_s += max(timeout_s, 1e-6)
        return [], [], []

    monkeypatch.setattr(sitl.clock, "select", types.SimpleNamespace(select=select))
    monkeypatch.setattr(srv, "_drain", lambda s, lockstep, per_read=False: False)  # no setpoint
    first: list[float] = []

    def stop() -> bool:
        if srv.sim.t_s > 0 and not first:
            first.append(clock.now_s - t0)
        return srv.sim.t_s >= 0.1 - 1e-9 or clock.now_s - t0 > 5.0

    try:
        srv.serve_forever(should_stop=stop)
    finally:
        srv.stop()
    assert SIM_FREE_RUN.before_first_s == 0.05
    assert first == [pytest.approx(0.3 + 0.05, abs=1e-5)]
    assert clock.now_s - t0 == pytest.approx(0.35 + 0.09, abs=1e-4)  # then 10 ms periods at 1x


def test_free_run_rejects_nonsense():
    """A free run that cannot run (non-positive speed or silence) is refused, naming the field."""
    with pytest.raises(ConfigError, match="after_offboard_speed"):
        FreeRun(after_offboard_speed=0.0)
    with pytest.raises(ConfigError, match="before_first_s"):
        FreeRun(before_first_s=-1.0)
    with pytest.raises(ConfigError, match="stalled_s"):
        FreeRun(stalled_s=-1.0)


def test_gcs_streams_off_leaves_the_ground_link_its_heartbeat_only():
    """SitlConfig(gcs_streams=False): over 2 simulated s the ground-station client receives
    HEARTBEAT and no other telemetry stream (the mission protocol's MISSION_CURRENT is not one)
    while the offboard client gets PX4's onboard streams; a
    SET_MESSAGE_INTERVAL on the ground link still turns a stream on there. Evidence: what two
    pymavlink clients on the two links receive."""
    with hand_stepped_sitl(gcs_streams=False) as (sitl, off, gcs):
        off.heartbeat(18)
        gcs.heartbeat(6)
        run_for(sitl, 2.0, (off, gcs))
        got = {m.get_type() for m in gcs.log if m.get_srcSystem() == 1}
        assert got & STREAMABLE == {"HEARTBEAT"}
        assert {"ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYS_STATUS"} <= {
            m.get_type() for m in off.log
        }
        gcs.read()
        gcs.command(511, float(mavlink.MAVLINK_MSG_ID_ATTITUDE), 20_000.0)
        ack = gcs.wait_for(lambda m: m.get_type() == "COMMAND_ACK", pump=lambda: sitl.poll(0.01))
        assert ack is not None and ack.command == 511 and ack.result == 0
        run_for(sitl, 1.0, (off, gcs))
        att = [m for m in gcs.read() if m.get_type() == "ATTITUDE"]
        assert 40 <= len(att) <= 60  # 50 Hz for a simulated second
