"""Fuzzing both endpoints with random and mutated datagrams (offboard.robustness.fuzz): no exception
escapes, none is raised inside a message handler (both endpoints catch and count those: the
SITL's "<link>: error handling <type>" counters, the daemon's `handler_errors`), each endpoint
still serves a genuine peer afterwards, counters account for the drops.
Evidence: the handler-error counts are read from the endpoints themselves (the SITL's
`counters`, the daemon's `handler_errors`); the genuine-peer checks are answers over the real
wire (a PARAM_VALUE from the SITL for a PARAM_REQUEST_READ; the daemon taking a HEARTBEAT). The
mission loader is fuzzed by tests/mission/test_fuzz.py (hypothesis; only MissionError escapes),
not duplicated here."""

from __future__ import annotations

import pytest

from offboard.daemon.core import Daemon
from offboard.robustness.fuzz import fuzz_both, fuzz_daemon, fuzz_sitl
from sitl.server import Sitl


def _sitl_handler_errors(counters: dict) -> dict:
    return {k: v for k, v in counters.items() if "error handling" in k}


@pytest.mark.timeout(60)
def test_fuzz_3000_datagrams_each_endpoint():
    """3,000 datagrams per endpoint (the CI size; `offboard faults fuzz` runs 100,000): nothing
    escapes, no handler raised (the endpoints' own counts are 0), both still serve a genuine
    peer, the SITL's plant stayed within its actuator limits while armed, and the mutations were
    seen as such (bad CRC/framing counted on both sides)."""
    rep = fuzz_both(3000, seed=11)
    assert rep.sitl.datagrams == 3000 and rep.daemon.datagrams == 3000
    assert rep.sitl.crashes == 0 and rep.daemon.crashes == 0, (rep.sitl.first_crash, rep.daemon.first_crash)
    assert _sitl_handler_errors(rep.sitl.counters) == {}
    assert rep.daemon.counters["handler errors"] == 0, rep.daemon.first_handler_error
    assert rep.sitl.handler_errors == 0 and rep.daemon.handler_errors == 0
    assert rep.sitl.healthy_after and rep.daemon.healthy_after
    # the SITL was armed and flying OFFBOARD when the fuzz began, so the hostile setpoints met a
    # running attitude law: armed through all 300 periods, nothing clamped by its actuator limits
    # (part of healthy_after)
    assert rep.sitl.counters["periods armed"] == 300
    assert rep.sitl.counters.get("offboard: bad data (CRC or framing)", 0) > 0
    assert rep.daemon.counters["bad packets"] > 0
    # the daemon's handlers did see fuzzed messages (not everything was dropped before them)
    assert rep.daemon.counters["messages decoded"] > 1000
    assert rep.ok


def test_a_handler_that_raises_on_fuzzed_input_fails_the_sitl_verdict(monkeypatch):
    """The verdict catches a caught-and-counted handler exception: a SITL command handler that
    raises on one fuzzed input (param1 NaN) makes the report count it and fail, although nothing
    escapes and the SITL still serves."""
    real = Sitl._handle_command

    def fragile(self, link, msg):
        if msg.param1 != msg.param1:  # NaN, which the fuzzer sends
            raise ValueError("cannot convert float NaN to integer")
        return real(self, link, msg)

    monkeypatch.setattr(Sitl, "_handle_command", fragile)
    rep = fuzz_sitl(1500, seed=11)
    assert rep.crashes == 0 and rep.healthy_after
    assert rep.handler_errors > 0 and rep.handler_errors == sum(_sitl_handler_errors(rep.counters).values())
    assert rep.first_handler_error.endswith(
        (": error handling COMMAND_LONG: ValueError", ": error handling COMMAND_INT: ValueError")
    )
    assert not rep.ok


def test_a_handler_that_raises_on_fuzzed_input_fails_the_daemon_verdict(monkeypatch):
    """The same on the daemon: a SYS_STATUS handler that raises on any input is counted by the
    daemon's dispatcher (`handler_errors`), logged once, and fails the report."""

    def broken(self, msg, t_recv):
        raise KeyError("voltage_battery")

    monkeypatch.setattr(Daemon, "_handlers", {**Daemon._handlers, "SYS_STATUS": broken})
    rep = fuzz_daemon(1500, seed=11)
    assert rep.crashes == 0 and rep.healthy_after
    assert rep.handler_errors > 0 and rep.counters["handler errors"] == rep.handler_errors
    assert rep.first_handler_error.endswith("ignored a malformed SYS_STATUS: KeyError: 'voltage_battery'")
    assert not rep.ok


@pytest.mark.fuzz_full
@pytest.mark.timeout(900)
def test_fuzz_100000_datagrams_each_endpoint():
    """The full campaign: 100,000 datagrams per endpoint; the same verdicts (`rep.ok` includes
    zero handler errors)."""
    rep = fuzz_both(100_000, seed=0)
    assert rep.sitl.handler_errors == 0 and rep.daemon.handler_errors == 0, rep.lines()
    assert rep.ok, rep.lines()
