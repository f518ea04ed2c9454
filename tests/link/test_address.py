"""Connection strings: both styles map to the same ConnectionSpec; bad ones name the fix.

Evidence: the expected specs are written out by hand from the mavutil and MAVSDK documentation
of each address form."""

import pytest

from offboard.errors import ConnectionAddressError
from offboard.link.address import DEFAULT_CONNECTION, ConnectionSpec, parse_connection


@pytest.mark.parametrize(
    "text, spec",
    [
        ("udpin://0.0.0.0:14540", ConnectionSpec("udpin", "0.0.0.0", 14540)),
        ("udpin:0.0.0.0:14540", ConnectionSpec("udpin", "0.0.0.0", 14540)),
        ("udp://:14540", ConnectionSpec("udpin", "0.0.0.0", 14540)),
        ("udp:0.0.0.0:14550", ConnectionSpec("udpin", "0.0.0.0", 14550)),
        ("udpout:127.0.0.1:14580", ConnectionSpec("udpout", "127.0.0.1", 14580)),
        ("udpout://127.0.0.1:14580", ConnectionSpec("udpout", "127.0.0.1", 14580)),
        ("tcp:127.0.0.1:5760", ConnectionSpec("tcp", "127.0.0.1", 5760)),
        ("tcp://127.0.0.1:5760", ConnectionSpec("tcp", "127.0.0.1", 5760)),
        ("tcpout://localhost:5760", ConnectionSpec("tcp", "localhost", 5760)),
        ("tcpin://0.0.0.0:5760", ConnectionSpec("tcpin", "0.0.0.0", 5760)),
        ("/dev/ttyACM0,921600", ConnectionSpec("serial", device="/dev/ttyACM0", baud=921600)),
        ("/dev/ttyUSB0", ConnectionSpec("serial", device="/dev/ttyUSB0", baud=57600)),
        ("serial:///dev/ttyACM0:921600", ConnectionSpec("serial", device="/dev/ttyACM0", baud=921600)),
        ("serial:///dev/ttyS1", ConnectionSpec("serial", device="/dev/ttyS1", baud=57600)),
        ("udpin://127.0.0.1:0", ConnectionSpec("udpin", "127.0.0.1", 0)),
    ],
)
def test_accepted_forms(text, spec):
    """Each documented mavutil/MAVSDK form parses to the hand-written spec."""
    assert parse_connection(text) == spec


def test_default_is_px4_offboard_port():
    """The default listens where PX4 SITL sends its offboard link (14540)."""
    assert parse_connection(DEFAULT_CONNECTION) == ConnectionSpec("udpin", "0.0.0.0", 14540)


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "",
            "connection '': it is empty (the default is udpin://0.0.0.0:14540; use e.g. "
            "udpin://0.0.0.0:14540, udpout://127.0.0.1:14580, tcp://127.0.0.1:5760, "
            "serial:///dev/ttyACM0:921600 or /dev/ttyACM0,921600)",
        ),
        ("udpin://0.0.0.0", "connection 'udpin://0.0.0.0': the port is missing (write udpin://HOST:PORT)"),
        (
            "udpin://0.0.0.0:abc",
            "connection 'udpin://0.0.0.0:abc': port 'abc' is not a number (give a port 1-65535)",
        ),
        (
            "udpout://127.0.0.1:70000",
            "connection 'udpout://127.0.0.1:70000': port 70000 is out of range (give a port 1-65535)",
        ),
        (
            "udpout://:14580",
            "connection 'udpout://:14580': the host is missing (write udpout://HOST:PORT, e.g. 127.0.0.1)",
        ),
        (
            "/dev/ttyACM0,12345",
            "connection '/dev/ttyACM0,12345': baud rate 12345 is not supported "
            "(use one of 9600, 19200, 38400, 57600, 115200, 230400, 460800, "
            "500000, 576000, 921600, 1000000, 1152000, 1500000, 2000000, 3000000)",
        ),
    ],
)
def test_errors_name_the_problem_and_fix(text, message):
    """A bad address raises ConnectionAddressError with this exact message."""
    with pytest.raises(ConnectionAddressError) as info:
        parse_connection(text)
    assert str(info.value) == message


def test_unknown_scheme():
    """An unknown scheme is named, with examples of good addresses."""
    with pytest.raises(ConnectionAddressError, match=r"unknown scheme 'http' \(use e\.g\."):
        parse_connection("http://127.0.0.1:14540")
