"""Connection strings: mavutil style and MAVSDK style, parsed into one `ConnectionSpec`.

Accepted forms (HOST may be a name or an IPv4 address; PORT 1-65535, 0 = any free port for the
listening kinds):

==========================  =================================  ==================================
kind                        mavutil style                      MAVSDK style
==========================  =================================  ==================================
listen on UDP (default)     ``udpin:0.0.0.0:14540``,           ``udpin://0.0.0.0:14540``,
                            ``udp:0.0.0.0:14540``              ``udp://:14540``
send to UDP                 ``udpout:127.0.0.1:14580``         ``udpout://127.0.0.1:14580``
TCP client                  ``tcp:127.0.0.1:5760``             ``tcp://127.0.0.1:5760``,
                                                               ``tcpout://127.0.0.1:5760``
TCP server (one client)     ``tcpin:0.0.0.0:5760``             ``tcpin://0.0.0.0:5760``
serial                      ``/dev/ttyACM0,921600``            ``serial:///dev/ttyACM0:921600``
==========================  =================================  ==================================

A serial device without a baud rate gets 57600 (the PX4 default on TELEM ports).
"""

from __future__ import annotations

from dataclasses import dataclass

from offboard.errors import ConnectionAddressError

DEFAULT_CONNECTION = "udpin://0.0.0.0:14540"
DEFAULT_SERIAL_BAUD = 57600

#: Baud rates a connection string may name: the standard tty rates (pyserial sets them on Linux,
#: macOS and Windows alike).
SERIAL_BAUDS = (
    9600,
    19200,
    38400,
    57600,
    115200,
    230400,
    460800,
    500000,
    576000,
    921600,
    1000000,
    1152000,
    1500000,
    2000000,
    3000000,
)

_KINDS = ("udpin", "udpout", "tcp", "tcpin", "serial")

_EXAMPLES = (
    "use e.g. udpin://0.0.0.0:14540, udpout://127.0.0.1:14580, tcp://127.0.0.1:5760, "
    "serial:///dev/ttyACM0:921600 or /dev/ttyACM0,921600"
)


@dataclass(frozen=True, slots=True)
class ConnectionSpec:
    """Where the autopilot is. `kind` is one of udpin, udpout, tcp, tcpin, serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"


def _error(text: str, problem: str, fix: str = _EXAMPLES) -> ConnectionAddressError:
    return ConnectionAddressError(f"connection {text!r}: {problem} ({fix})")


def _parse_port(text: str, port_text: str, listening: bool) -> int:
    try:
        port = int(port_text)
    except ValueError:
        raise _error(text, f"port {port_text!r} is not a number", "give a port 1-65535") from None
    low = 0 if listening else 1
    if not low <= port <= 65535:
        raise _error(
            text,
            f"port {port} is out of range",
            "give a port 1-65535" + (" (0 = any free port)" if listening else ""),
        )
    return port


def _host_port(text: str, rest: str, kind: str) -> ConnectionSpec:
    listening = kind in ("udpin", "tcpin")
    if ":" not in rest:
        raise _error(text, "the port is missing", f"write {kind}://HOST:PORT")
    host, port_text = rest.rsplit(":", 1)
    if host.startswith("[") or host.count(":"):
        raise _error(text, "IPv6 addresses are not supported", "use an IPv4 address or a name")
    if not host:
        if not listening:
            raise _error(text, "the host is missing", f"write {kind}://HOST:PORT, e.g. 127.0.0.1")
        host = "0.0.0.0"
    return ConnectionSpec(kind=kind, host=host, port=_parse_port(text, port_text, listening))


def _serial(text: str, device: str, baud_text: str | None) -> ConnectionSpec:
    if not device:
        raise _error(text, "the serial device is missing", "write serial:///dev/ttyACM0:921600")
    if baud_text is None or baud_text == "":
        baud = DEFAULT_SERIAL_BAUD
    else:
        try:
            baud = int(baud_text)
        except ValueError:
            raise _error(
                text,
                f"baud rate {baud_text!r} is not a number",
                f"use one of {', '.join(map(str, SERIAL_BAUDS))}",
            ) from None
        if baud not in SERIAL_BAUDS:
            raise _error(
                text, f"baud rate {baud} is not supported", f"use one of {', '.join(map(str, SERIAL_BAUDS))}"
            )
    return ConnectionSpec(kind="serial", device=device, baud=baud)


def parse_connection(text: str) -> ConnectionSpec:
    """Parse a mavutil- or MAVSDK-style connection string (see the module docstring)."""
    if not isinstance(text, str) or not text.strip():
        raise _error(str(text), "it is empty", f"the default is {DEFAULT_CONNECTION}; " + _EXAMPLES)
    s = text.strip()
    if "://" in s:
        scheme, rest = s.split("://", 1)
        scheme = scheme.lower()
        if scheme == "serial":
            # serial:///dev/ttyACM0:921600 -> rest = /dev/ttyACM0:921600 ; serial://COM3:57600
            device, baud = rest.rsplit(":", 1) if ":" in rest else (rest, None)
            return _serial(text, device, baud)
        kind = {
            "udp": "udpin",
            "udpin": "udpin",
            "udpout": "udpout",
            "tcp": "tcp",
            "tcpout": "tcp",
            "tcpin": "tcpin",
        }.get(scheme)
        if kind is None:
            raise _error(text, f"unknown scheme {scheme!r}")
        return _host_port(text, rest, kind)
    if s.startswith("/") or s.upper().startswith("COM"):
        device, comma, baud = s.partition(",")
        return _serial(text, device, baud if comma else None)
    if ":" in s:
        scheme, rest = s.split(":", 1)
        kind = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpin": "tcpin"}.get(
            scheme.lower()
        )
        if kind is None:
            raise _error(text, f"unknown scheme {scheme!r}")
        return _host_port(text, rest, kind)
    raise _error(text, "it is neither a network address nor a serial device")
