"""The ground station of the daemon's end-to-end tests, one for all of them: a MAVLink link on
the bundled SITL's ground-station port (as QGroundControl would use it), and a fixture helper
that starts the SITL in lockstep with it.

`Ground.start()` runs a thread that records every LOCAL_POSITION_NED the SITL sends to the
ground station (as ENU), with the plant's true position when a `sitl` is given, and once the
plant passes x >= `trigger_x_m` runs the uploads queued in `uploads` ((mission_type, items)
each) with the mission-protocol client, one after the other, without stopping the recording.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from offboard.daemon.autopilot_plan import wait_autopilot
from offboard.link.address import parse_connection
from offboard.link.mission_protocol import MissionClient, MissionItem, MissionTransferConfig
from offboard.link.transport import MavlinkTransport
from sitl.server import Sitl, SitlConfig
from tests.ports import free_udp_port

Vec3 = tuple[float, float, float]


class Ground:
    """A ground station on the SITL's GCS link (loopback `port`). `samples`: one
    (LOCAL_POSITION_NED as ENU, the plant's true ENU position or None without a `sitl`) per
    message, appended by the thread as one tuple."""

    def __init__(self, port: int, sitl: Sitl | None = None) -> None:
        self.link = MavlinkTransport(parse_connection(f"udpin://127.0.0.1:{port}"))
        self.sitl = sitl
        self.sysid = 0
        self.samples: list[tuple[Vec3, Vec3 | None]] = []
        self.uploads: list[tuple[int, list[MissionItem]]] = []
        self.trigger_x_m = math.inf
        self.upload_results: list[object] = []
        self.uploaded_at = math.inf  # index into samples when the first upload was ACKed
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def positions_enu_m(self) -> list[Vec3]:
        """The ground station's view of the flight (LOCAL_POSITION_NED, ENU), so far."""
        return [g for g, _true in list(self.samples)]

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        client: MissionClient | None = None
        while not self._stop.is_set():
            for msg, t in self.link.poll(0.02):
                kind = msg.get_type()
                if kind == "LOCAL_POSITION_NED":
                    true = tuple(self.sitl.sim.state.p_enu_m) if self.sitl is not None else None
                    self.samples.append(((msg.y, msg.x, -msg.z), true))
                elif client is not None and kind.startswith("MISSION_"):
                    for out in client.on_message(msg, t):
                        self.link.send(out)
            now = self.link.now()
            if client is not None:
                for out in client.tick(now):
                    self.link.send(out)
                if not client.busy:
                    self.upload_results.append(client.error or client.result)
                    self.uploaded_at = min(self.uploaded_at, len(self.samples))
                    client = None
            if client is None and self.uploads and self._passed_trigger():
                mtype, items = self.uploads.pop(0)
                client = MissionClient(MissionTransferConfig(self.sysid, 1))
                for out in client.upload(mtype, items, now):
                    self.link.send(out)

    def _passed_trigger(self) -> bool:
        if not self.samples:
            return False
        gcs, true = self.samples[-1]
        return (true if true is not None else gcs)[0] >= self.trigger_x_m

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.link.close()


@contextmanager
def sitl_with_ground(true_positions: bool = False) -> Iterator[tuple[Sitl, Ground, str]]:
    """The bundled SITL in lockstep (in a thread) with a `Ground` on its GCS link, the autopilot
    heard (`ground.sysid` set): yields (sitl, ground, the daemon's connection string). The
    ground records the plant's true position too when `true_positions`."""
    daemon_port, gcs_port = free_udp_port(), free_udp_port()
    sitl = Sitl(
        SitlConfig(
            offboard_port=0,
            offboard_remote_port=daemon_port,
            gcs_port=0,
            gcs_remote_port=gcs_port,
            clock="lockstep",
        )
    )
    ground = None
    try:
        sitl.start_thread()
        ground = Ground(gcs_port, sitl if true_positions else None)
        ground.sysid = wait_autopilot(ground.link, None, 10.0)
        yield sitl, ground, f"udpin://127.0.0.1:{daemon_port}"
    finally:
        if ground is not None:
            ground.close()
        sitl.stop()
