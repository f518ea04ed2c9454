"""A real third-party client: MAVSDK (PyPI `mavsdk` 4.x, the native C++ library through ctypes)
takes the SITL for a PX4, reads telemetry, arms, flies offboard attitude setpoints and stops
offboard into Hold. Independent evidence: MAVSDK's own protocol implementation.

MAVSDK 4.x no longer runs a separate mavsdk_server (no gRPC port): it is a library, connected
here with `udpin://127.0.0.1:<free port>` and the SITL's offboard remote port set to that port."""

from __future__ import annotations

import time

import pytest

mavsdk = pytest.importorskip("mavsdk")

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Attitude, Offboard
from mavsdk.plugins.telemetry import FlightMode, Telemetry

from sitl.autopilot import SimConfig
from sitl.server import Sitl, SitlConfig
from tests.ports import free_udp_port

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]


def wait_until(fn, timeout_s: float, period_s: float = 0.05):
    """Poll `fn` until it returns a truthy value or `timeout_s` passes (wall); returns the value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = fn()
        if v:
            return v
        time.sleep(period_s)
    return fn()


def test_mavsdk_arms_flies_offboard_and_holds():
    """MAVSDK connects, reads position and attitude, arms, starts offboard with a level attitude
    and thrust 0.55 (above hover 0.5) and climbs; at hover thrust its vertical speed then stays
    within 0.3 m/s (of its value when hover thrust starts: the plant has no drag, so hover thrust
    is exactly neutral) for 3 s; offboard.stop() leaves it in Hold (AUTO.LOITER) holding altitude."""
    client_port = free_udp_port()
    sitl = Sitl(
        SitlConfig(
            sim=SimConfig(boot_s=0.5),
            offboard_port=0,
            gcs_port=0,
            offboard_remote_port=client_port,
            gcs_remote_port=free_udp_port(),
        )
    )
    m = None
    try:
        sitl.start_thread()
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        m.add_any_connection(f"udpin://127.0.0.1:{client_port}")
        system = m.first_autopilot(20.0)
        assert system is not None, "MAVSDK saw no autopilot"
        tel, action, offboard = Telemetry(system), Action(system), Offboard(system)

        pv = wait_until(
            lambda: (lambda p: p if p.position.down_m == p.position.down_m else None)(
                tel.position_velocity_ned()
            ),
            10.0,
        )
        assert abs(pv.position.down_m) < 0.05  # landed at home
        q = wait_until(lambda: (lambda a: a if a.w == a.w else None)(tel.attitude_quaternion()), 10.0)
        assert abs(q.w) == pytest.approx(1.0, abs=0.01)  # level, facing north (PX4 SITL start)

        wait_until(lambda: sitl.sim.system_status() == 3, 10.0)  # STANDBY after boot
        action.arm()
        assert wait_until(lambda: tel.armed(), 5.0)

        offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.55))
        offboard.start()
        assert wait_until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5.0)
        # it climbs: 0.5 m up and rising faster than 0.5 m/s (a bounded wait, not a fixed sleep:
        # the real-time SITL runs slower on a loaded machine)
        climb = wait_until(
            lambda: (lambda pv: pv if pv.position.down_m < -0.5 and pv.velocity.down_m_s < -0.5 else None)(
                tel.position_velocity_ned()
            ),
            10.0,
        )
        assert climb is not None

        offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5))
        # the new setpoint has reached the SITL (MAVSDK streams it at 20 Hz), then telemetry
        assert wait_until(lambda: abs(sitl.sim.last_setpoint.thrust_norm - 0.5) < 1e-6, 5.0)
        time.sleep(0.1)
        v0 = tel.position_velocity_ned().velocity.down_m_s
        t_end = time.monotonic() + 3.0
        worst = 0.0
        while time.monotonic() < t_end:
            worst = max(worst, abs(tel.position_velocity_ned().velocity.down_m_s - v0))
            time.sleep(0.05)
        assert worst <= 0.3

        offboard.stop()
        assert wait_until(lambda: tel.flight_mode() == FlightMode.HOLD, 5.0)
        assert sitl.sim.mode == (4, 3)  # AUTO.LOITER on the wire and inside
        # it brakes, then holds: vertical speed near zero and altitude steady
        assert wait_until(lambda: abs(tel.position_velocity_ned().velocity.down_m_s) < 0.2, 10.0)
        z1 = tel.position_velocity_ned().position.down_m
        time.sleep(2.0)
        z2 = tel.position_velocity_ned().position.down_m
        assert abs(z2 - z1) < 0.3
        assert tel.armed()
    finally:
        if m is not None:
            m.destroy()
        sitl.stop()
