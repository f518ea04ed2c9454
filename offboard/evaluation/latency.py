"""Latency benchmark: telemetry receipt -> setpoint sent, on loopback UDP, at 250 Hz.

A fake autopilot runs in a separate process (so it does not share the daemon's interpreter):
it answers the daemon's commands and parameter reads, and streams ATTITUDE_QUATERNION +
LOCAL_POSITION_NED (one datagram per period) at `rate_hz` to the real daemon (`run_mission` with
the predictive controller and a no-fly zone nearby), which hovers for `duration_s`.

Two figures:
* ``daemon``: the daemon's own measure, from the moment it read the datagram holding the
  LOCAL_POSITION_NED to the moment `sendto` of its SET_ATTITUDE_TARGET returned (parsing,
  state building, reference, controller, encoding and sending included);
* ``round_trip``: measured by the fake autopilot, from just before its `sendto` of the telemetry
  to the receipt of the matching setpoint (a setpoint is paired with the latest telemetry datagram; one
  answered later than the next period is not counted); adds both kernel paths and
  the scheduling of two processes on the machine.

Use: ``offboard run --bench-latency [--bench-rate-hz 250 --bench-duration-s 10]`` or
``python -m offboard.evaluation.latency``.
"""

from __future__ import annotations

import multiprocessing as mp
import select
import socket
import sys
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from offboard.daemon.core import DaemonOptions, Stats
from offboard.daemon.runner import open_link, run_mission
from offboard.link.address import parse_connection
from offboard.mission import loads_mission

BENCH_MISSION = """
name = "latency-bench"
frame = "enu"
on_complete = "hold"
[[waypoints]]
position_m = [0.0, 0.0, 2.0]
hold_s = {hold_s}
[[zones]]
name = "ball"
kind = "sphere"
center_m = [6.0, 0.0, 2.0]
radius_m = 2.0
"""


@dataclass(frozen=True, slots=True)
class LatencyBenchmark:
    rate_hz: float
    duration_s: float
    daemon: Stats
    processing: Stats
    round_trip: Stats
    controller_step: Stats
    setpoints: int
    telemetry_sent: int
    exit_reason: str
    detail: str


def _fake_autopilot(daemon_port: int, rate_hz: float, stop_after_s: float, conn) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    dest = ("127.0.0.1", daemon_port)
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    dec = mavlink2.MAVLink(None)
    dec.robust_parsing = True
    params = {"MPC_THR_HOVER": 0.5, "MPC_TILTMAX_AIR": 45.0, "COM_OF_LOSS_T": 1.0}
    mode = (4 << 16) | (3 << 24)
    armed = False
    t0 = time.perf_counter()
    period = 1.0 / rate_hz
    next_tel = t0
    next_hb = t0
    in_flight: list[float] = []  # send times of telemetry not answered yet (FIFO)
    round_trips: list[float] = []
    telemetry_sent = 0
    deadline = t0 + stop_after_s
    while True:
        now = time.perf_counter()
        if now > deadline or conn.poll():
            break
        out = b""
        sent_tel = False
        if now >= next_hb:
            out += enc.heartbeat_encode(2, 12, 1 | (128 if armed else 0), mode, 4 if armed else 3).pack(enc)
            next_hb += 1.0
        if now >= next_tel:
            ms = int((now - t0) * 1000)
            out += enc.attitude_quaternion_encode(ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(enc)
            out += enc.local_position_ned_encode(ms, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0).pack(enc)
            next_tel += period
            if now - next_tel > 10 * period:
                next_tel = now + period
            sent_tel = True
        if out:
            t_send = time.perf_counter()
            sock.sendto(out, dest)
            if sent_tel:
                # One still unanswered a whole period later was not answered (setup, rejected):
                # forget it, so a late setpoint is never paired with an older sample.
                in_flight[:] = [t_send]
                telemetry_sent += 1
        wait = max(0.0, min(next_tel, next_hb) - time.perf_counter())
        r, _, _ = select.select([sock], [], [], wait)
        if not r:
            continue
        while True:
            try:
                data, _addr = sock.recvfrom(65535)
            except BlockingIOError:
                break
            t_recv = time.perf_counter()
            replies = b""
            for msg in dec.parse_buffer(data) or []:
                kind = msg.get_type()
                if kind == "SET_ATTITUDE_TARGET":
                    if in_flight:
                        round_trips.append(t_recv - in_flight.pop(0))
                elif kind == "COMMAND_LONG":
                    if msg.command == 176:
                        mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
                    elif msg.command == 400:
                        armed = msg.param1 == 1.0
                    replies += enc.command_ack_encode(
                        msg.command, 0, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                    ).pack(enc)
                elif kind == "PARAM_REQUEST_READ":
                    name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
                    if name in params:
                        replies += enc.param_value_encode(
                            name.encode(), params[name], 9, len(params), 0
                        ).pack(enc)
            if replies:
                sock.sendto(replies, dest)
    conn.send((round_trips, telemetry_sent))
    sock.close()


def run_latency_benchmark(rate_hz: float = 250.0, duration_s: float = 10.0) -> LatencyBenchmark:
    """Fly a hover of `duration_s` against the fake autopilot; return both latency figures."""
    mission = loads_mission(BENCH_MISSION.format(hold_s=duration_s), "<latency bench>")
    options = DaemonOptions(arm=True, heartbeat_timeout_s=10.0, telemetry_rate_hz=rate_hz, status_line=False)
    link = open_link(parse_connection("udpin://127.0.0.1:0"), options, None)
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    bound = link.local_address
    assert bound is not None, "a udpin link is bound when opened"
    proc = ctx.Process(
        target=_fake_autopilot, args=(bound[1], rate_hz, duration_s + 60.0, child), daemon=True
    )
    proc.start()
    try:
        result = run_mission(link, mission, options=options)
        parent.send("stop")
        round_trips, sent = parent.recv() if parent.poll(10.0) else ([], 0)
    finally:
        proc.join(timeout=5.0)
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout=5.0)
        link.close()
    return LatencyBenchmark(
        rate_hz,
        duration_s,
        result.latency,
        result.processing,
        Stats.of(round_trips),
        result.controller_step,
        result.setpoints_sent,
        sent,
        result.exit_reason.value,
        result.detail,
    )


def format_benchmark(b: LatencyBenchmark) -> str:
    return "\n".join(
        [
            f"latency benchmark: {b.rate_hz:g} Hz telemetry on loopback UDP, {b.duration_s:g} s hover, "
            f"predictive controller with one zone ({b.exit_reason}: {b.detail}; {b.setpoints} setpoints for "
            f"{b.telemetry_sent} telemetry datagrams)",
            f"  telemetry receipt -> setpoint sent (daemon): p50 {b.daemon.p50_us:7.1f} us  "
            f"p99 {b.daemon.p99_us:7.1f} us  max {b.daemon.max_us:8.1f} us  (n = {b.daemon.n})",
            f"  of which before sendto (parse, state, plan, controller, encode):"
            f" p50 {b.processing.p50_us:7.1f} us  p99 {b.processing.p99_us:7.1f} us",
            f"  round trip (fake autopilot):                 p50 {b.round_trip.p50_us:7.1f} us  "
            f"p99 {b.round_trip.p99_us:7.1f} us  max {b.round_trip.max_us:8.1f} us  "
            f"(n = {b.round_trip.n})",
            f"  controller update:                           p50 {b.controller_step.p50_us:7.1f} us  "
            f"p99 {b.controller_step.p99_us:7.1f} us",
            f"  target p99 <= 1000 us (daemon): {'met' if b.daemon.p99_us <= 1000.0 else 'NOT met'}",
        ]
    )


if __name__ == "__main__":  # pragma: no cover
    rate = float(sys.argv[1]) if len(sys.argv) > 1 else 250.0
    dur = float(sys.argv[2]) if len(sys.argv) > 2 else 10.0
    print(format_benchmark(run_latency_benchmark(rate, dur)))
