"""`sitl bench`: how fast the plant runs in lockstep, and what the setpoint derivatives buy.

* lockstep over UDP: the SITL (this process) against a scripted client in a child process that
  asks for LOCAL_POSITION_NED at 100 Hz and answers every sample with one SET_ATTITUDE_TARGET
  (as the offboard daemon does), arms in OFFBOARD and hovers; real-time factor = simulated time /
  wall time over the measured window; both ends on one CPU (they take turns), as `offboard sim`
  runs them, unless --no-pin-cpu;
* plant cost per 10 ms control period in process (inner-loop steps + dynamics + telemetry
  encoding and sending), median and p99 of wall time per period, and CPU time per period;
* `--derivatives`: RMS attitude tracking error of the predictive inner loop for a sinusoidal
  attitude setpoint stream, with finite-difference setpoint derivatives vs none.
"""

from __future__ import annotations

import argparse
import gc
import math
import multiprocessing as mp
import os
import socket
import statistics
import time

from pymavlink.dialects.v20 import common as mavlink

from offboard.frames import euler_zyx_to_quat, q_ned_frd_from_q_enu_flu
from sitl.affinity import one_cpu
from sitl.autopilot import SimConfig, Simulation
from sitl.profiles import sim_config
from sitl.sensors import NO_NOISE
from sitl.server import Sitl, SitlConfig

MSGID_LPN = 32


def _find_lpn(data: bytes) -> int | None:
    """Offset of the payload of the LOCAL_POSITION_NED frame in a datagram of MAVLink 2
    frames (the SITL packs several per datagram), or None."""
    pos, n = 0, len(data)
    while pos + 12 <= n and data[pos] == 0xFD:
        plen = data[pos + 1]
        if (data[pos + 7] | data[pos + 8] << 8 | data[pos + 9] << 16) == MSGID_LPN:
            return pos + 10
        pos += 12 + plen + (13 if data[pos + 2] & 1 else 0)
    return None


def _client(sitl_port: int, port_q, n_setpoints: int, result_q) -> None:
    """Scripted offboard client: one setpoint per LOCAL_POSITION_NED datagram. It finds the
    LOCAL_POSITION_NED frame by its header and reads only time_boot_ms (no pymavlink parsing, no
    control law); its setpoints are pre-packed, so the figure measures the SITL and the UDP
    round trip, not a client's work."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    port_q.put((s.getsockname()[1], sink.getsockname()[1]))
    s.settimeout(5.0)
    mav = mavlink.MAVLink(None, srcSystem=254, srcComponent=191)
    addr = ("127.0.0.1", sitl_port)

    def sp(thrust: float) -> bytes:
        return mavlink.MAVLink_set_attitude_target_message(
            0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, thrust
        ).pack(mav)

    idle, climb, hover = sp(0.1), sp(0.55), sp(0.5)
    s.sendto(
        mavlink.MAVLink_command_long_message(1, 1, 511, 0, MSGID_LPN, 10000, 0, 0, 0, 0, 0).pack(mav), addr
    )
    s.sendto(mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0).pack(mav), addr)
    arm = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    s.sendto(idle, addr)
    sent = 0
    t_start = None
    ms_start = ms_end = 0
    try:
        while sent < n_setpoints:
            data = s.recv(4096)
            lpn = _find_lpn(data)
            if lpn is None:
                continue
            if sent == 100:
                s.sendto(arm, addr)
            if sent == 400:  # measured window starts when the flight is established
                t_start = time.perf_counter()
                ms_start = int.from_bytes(data[lpn : lpn + 4], "little")
            s.sendto(idle if sent < 150 else (climb if sent < 450 else hover), addr)
            sent += 1
            ms_end = int.from_bytes(data[lpn : lpn + 4], "little")
        if t_start is None:  # fewer than 400 setpoints asked: no measured window
            raise ValueError(f"n_setpoints must exceed 400, got {n_setpoints}")
        wall = time.perf_counter() - t_start
        result_q.put(((ms_end - ms_start) / 1000.0, wall))
    except TimeoutError:
        result_q.put(None)


def lockstep_rtf(
    dynamics: str,
    sim_s: float,
    attitude_controller: str | None,
    inner_hz: float | None,
    profile: str = "paper",
    pin_cpu: bool = True,
) -> tuple[float, float, float, float]:
    """(real-time factor, simulated s, wall s, SITL CPU real-time factor) of a lockstep run
    against the scripted client. The CPU factor is simulated time per CPU second of the SITL
    process over the whole run: what the plant would reach with a core to itself. `pin_cpu`:
    the SITL and the client on one CPU (`sitl.affinity`), as `offboard sim` runs them."""
    with one_cpu(pin_cpu):
        return _lockstep_rtf(dynamics, sim_s, attitude_controller, inner_hz, profile)


def _lockstep_rtf(
    dynamics: str, sim_s: float, attitude_controller: str | None, inner_hz: float | None, profile: str
) -> tuple[float, float, float, float]:
    ctx = mp.get_context("fork")
    port_q, result_q = ctx.Queue(), ctx.Queue()
    n = 400 + int(round(sim_s / 0.01))
    sitl = Sitl(
        SitlConfig(
            sim=sim_config(
                profile,
                dynamics=dynamics,
                boot_s=0.0,
                attitude_controller=attitude_controller,
                inner_hz=inner_hz,
            ),
            clock="lockstep",
            lockstep_timeout_s=2.0,
            offboard_port=0,
            gcs_port=0,
            offboard_remote_port=9,
            gcs_remote_port=9,
        )
    )
    sitl.start()
    proc = ctx.Process(target=_client, args=(sitl.offboard_port, port_q, n, result_q), daemon=True)
    proc.start()
    try:
        cport, sink = port_q.get(timeout=10.0)
        sitl.offboard.default_remote = ("127.0.0.1", cport)
        sitl.gcs.default_remote = ("127.0.0.1", sink)
        cpu0, t0 = time.process_time(), sitl.sim.t_s
        sitl.start_thread()
        res = result_q.get(timeout=max(60.0, sim_s * 5))
        cpu_rtf = (sitl.sim.t_s - t0) / max(time.process_time() - cpu0, 1e-9)
    finally:
        sitl.stop()
        proc.join(timeout=5.0)
        if proc.is_alive():
            proc.terminate()
    if res is None:
        raise RuntimeError("benchmark client timed out")
    sim, wall = res
    return sim / wall, sim, wall, cpu_rtf


def plant_cost_us(
    dynamics: str,
    periods: int,
    attitude_controller: str | None,
    inner_hz: float | None,
    profile: str = "paper",
) -> tuple[float, float, float]:
    """(median, p99) wall microseconds per control period, armed hover, telemetry sent, and the
    process's CPU microseconds per period over the timed periods (what a noisy neighbour on a
    shared machine does not add to)."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    port = sink.getsockname()[1]
    sitl = Sitl(
        SitlConfig(
            sim=sim_config(
                profile,
                dynamics=dynamics,
                boot_s=0.0,
                attitude_controller=attitude_controller,
                inner_hz=inner_hz,
            ),
            offboard_port=0,
            gcs_port=0,
            offboard_remote_port=port,
            gcs_remote_port=port,
        )
    )
    try:
        sitl.start()
        sitl.offboard.interval_s["LOCAL_POSITION_NED"] = 0.01
        sim = sitl.sim
        sim.set_mode(1, 6, 0)
        sim.setpoint((1.0, 0.0, 0.0, 0.0), 0.55, 7, None)
        sim.arm_disarm(True, False)
        times = []
        gc.collect()
        gc.freeze()  # as `Sitl.serve_forever` does before it serves
        cpu0 = 0.0
        for k in range(periods + 200):
            sim.setpoint((1.0, 0.0, 0.0, 0.0), 0.55 if k < 200 else 0.5, 7, None)
            if k == 200:
                cpu0 = time.process_time()
            t0 = time.perf_counter()
            sitl.step_period()
            times.append(time.perf_counter() - t0)
        cpu_us = (time.process_time() - cpu0) / periods * 1e6
        times = sorted(times[200:])
        return statistics.median(times) * 1e6, times[int(0.99 * (len(times) - 1))] * 1e6, cpu_us
    finally:
        sitl.stop()
        sink.close()


def derivative_effect(setpoint_hz: float = 100.0, seconds: float = 10.0) -> dict[str, float]:
    """RMS attitude error (rad, 3-D Euler error vs the continuous reference, after 2 s) of the
    predictive inner loop tracking roll 0.3 sin(pi t), pitch 0.2 sin(0.6 pi t + 1),
    yaw 0.5 sin(0.4 pi t) streamed at `setpoint_hz`, rigid plant, disturbances on, no noise."""

    def ref(t):
        return (
            0.3 * math.sin(math.pi * t),
            0.2 * math.sin(0.6 * math.pi * t + 1.0),
            0.5 * math.pi + 0.5 * math.sin(0.4 * math.pi * t),
        )

    out = {}
    for mode in ("fd", "zero"):
        sim = Simulation(SimConfig(dynamics="rigid", setpoint_derivatives=mode, boot_s=0.0, gyro=NO_NOISE))
        sim.dyn.reset((0.0, 0.0, 20.0), 0.5 * math.pi)
        sim.state = sim.dyn.state()
        sim.set_mode(1, 6, 0)
        sim.setpoint(q_ned_frd_from_q_enu_flu(euler_zyx_to_quat(*ref(0.0))), 0.5, 7, None)
        sim.arm_disarm(True, False)
        every = max(1, int(round(100.0 / setpoint_hz)))
        sq, n = 0.0, 0
        for k in range(int(round(seconds / 0.01))):
            if k % every == 0:
                sim.setpoint(q_ned_frd_from_q_enu_flu(euler_zyx_to_quat(*ref(sim.t_s))), 0.5, 7, None)
            sim.advance(0.01)
            if sim.t_s > 2.0:
                d, e = ref(sim.t_s), sim.state.euler_rad
                sq += sum((e[i] - d[i]) ** 2 for i in range(3))
                n += 1
        out[mode] = math.sqrt(sq / n)
    return out


def build_parser() -> argparse.ArgumentParser:
    """The `sitl bench` command line (also rendered in the docs' CLI reference)."""
    p = argparse.ArgumentParser(
        prog="sitl bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--dynamics",
        choices=("jsbsim", "rigid", "both"),
        default="both",
        help="plant backend timed: jsbsim, rigid or both, one after the other (default both)",
    )
    p.add_argument(
        "--sim-s", type=float, default=20.0, help="simulated seconds measured per backend (default 20)"
    )
    p.add_argument("--periods", type=int, default=2000, help="periods timed in process (default 2000)")
    p.add_argument(
        "--profile",
        choices=("px4-sih", "paper", "both"),
        default="px4-sih",
        help="plant profile (sitl.profiles): px4-sih (default: PX4's SIH quad-X and inner "
        "loop at 400 Hz), paper (the paper's plant, predictive inner loop at 300 Hz) "
        "or both, one after the other",
    )
    p.add_argument(
        "--attitude-controller",
        choices=("predictive", "px4"),
        default=None,
        help="inner loop; default: the profile's",
    )
    p.add_argument("--inner-hz", type=float, default=None, help="inner loop rate, Hz; default: the profile's")
    p.add_argument("--derivatives", action="store_true", help="also measure the setpoint-derivative effect")
    p.add_argument(
        "--no-pin-cpu",
        action="store_true",
        help="let the OS place the SITL and the scripted client on any CPUs (default: the "
        "lockstep run's two ends share one CPU, as `offboard sim` runs them: they take turns, "
        "and a hand-off between CPUs costs a wake-up, ~30 us on the 2-core VM)",
    )
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    backends = ("jsbsim", "rigid") if args.dynamics == "both" else (args.dynamics,)
    profiles = ("px4-sih", "paper") if args.profile == "both" else (args.profile,)
    for prof in profiles:
        cfg = sim_config(prof, attitude_controller=args.attitude_controller, inner_hz=args.inner_hz)
        print(
            f"sitl bench: profile {prof}, lockstep, 10 ms period, inner loop {cfg.inner_hz:g} Hz, "
            f"{cfg.attitude_controller} attitude law, telemetry on both links, "
            f"{'ends placed by the OS' if args.no_pin_cpu else 'both ends on one CPU'}"
        )
        for b in backends:
            med, p99, cpu = plant_cost_us(b, args.periods, args.attitude_controller, args.inner_hz, prof)
            rtf, sim, wall, cpu_rtf = lockstep_rtf(
                b, args.sim_s, args.attitude_controller, args.inner_hz, prof, not args.no_pin_cpu
            )
            print(
                f"  {b:7s} plant per period: median {med:4.0f} us, p99 {p99:5.0f} us, CPU {cpu:4.0f} us | "
                f"UDP lockstep vs "
                f"scripted client: {rtf:5.1f}x real time ({sim:.1f} sim s in {wall:.2f} s wall), "
                f"SITL CPU {cpu_rtf:5.1f}x"
            )
    if args.derivatives:
        for hz in (100.0, 50.0):
            e = derivative_effect(hz)
            print(
                f"  setpoint derivatives at {hz:g} Hz setpoints: RMS attitude error "
                f"fd {e['fd']:.4f} rad, zero {e['zero']:.4f} rad ({e['zero'] / e['fd']:.0f}x)"
            )
    return 0
