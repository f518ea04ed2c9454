"""Fuzzing both endpoints with random and mutated datagrams (offboard.robustness.fuzz): no exception
escapes, each endpoint still serves a genuine peer afterwards, counters account for the drops.
Evidence: the genuine-peer checks are answers over the real wire (a PARAM_VALUE from the SITL
for a PARAM_REQUEST_READ; the daemon taking a HEARTBEAT). The mission loader is fuzzed by
tests/mission/test_fuzz.py (hypothesis; only MissionError escapes), not duplicated here."""

from __future__ import annotations

import pytest

from offboard.robustness.fuzz import fuzz_both


@pytest.mark.timeout(60)
def test_fuzz_3000_datagrams_each_endpoint():
    """3,000 datagrams per endpoint (the CI size; `offboard faults fuzz` runs 100,000)."""
    rep = fuzz_both(3000, seed=11)
    assert rep.sitl.datagrams == 3000 and rep.daemon.datagrams == 3000
    assert rep.sitl.crashes == 0 and rep.daemon.crashes == 0, (rep.sitl.first_crash, rep.daemon.first_crash)
    assert rep.sitl.healthy_after and rep.daemon.healthy_after
    assert rep.sitl.counters.get("offboard: bad data (CRC or framing)", 0) > 0
    assert rep.daemon.counters["bad packets"] > 0


@pytest.mark.fuzz_full
@pytest.mark.timeout(900)
def test_fuzz_100000_datagrams_each_endpoint():
    """The full campaign: 100,000 datagrams per endpoint."""
    rep = fuzz_both(100_000, seed=0)
    assert rep.ok, rep.lines()
