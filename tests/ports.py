"""Free loopback ports for tests that must name a port before the peer binds it (a SITL's
remote port, a daemon's udpin address): never PX4's 14540/14550, which may be taken."""

from __future__ import annotations

import socket


def free_udp_port() -> int:
    """A UDP port on loopback that was free a moment ago (bound to port 0, then released)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port
