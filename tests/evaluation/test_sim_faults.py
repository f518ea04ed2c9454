"""`offboard sim --fault` / `--signing-key` / `offboard campaign --fault`: the SITL's fault
injection and MAVLink 2 signing through the one-command sim.

Independent evidence: the binomial law of the configured loss rate (the SITL's own datagram
counters against 10 %), the daemon's signature verifier (it accepts only frames signed with the
key, so frames it accepted were signed by the SITL) and the SITL's (it rejected none of the
daemon's), and the parser's own output for the campaign's per-run fault seeds."""

from __future__ import annotations

import json
import math
import os

import pytest

from offboard.cli import main

pytestmark = pytest.mark.e2e


def test_sim_with_five_percent_loss_completes_and_reports_the_dropped_datagrams(tmp_path):
    """`offboard sim default --fault both.loss_pct=5` (lockstep, 8 s): exit 0, no time in a zone,
    the report's `faults` holds the settings and the SITL's counters, and the share of lost
    datagrams in each direction is 5 % within 4 binomial standard deviations
    (sqrt(0.05 * 0.95 / sent)); nothing duplicated, the rest delivered.

    5 % keeps the binomial check tight on a short flight; commands under heavier loss (a mode
    or arm command confirmed by HEARTBEAT as well as by its ACK, 5 attempts with backoff) are
    tested in tests/link/test_commands_under_loss.py and by `offboard campaign hover_step
    --fault both.loss_pct=15`."""
    out = tmp_path / "report.json"
    rc = main(
        [
            "sim",
            "default",
            "--dynamics",
            "rigid",
            "--duration",
            "8",
            "--quiet",
            "--fault",
            "both.loss_pct=5",
            "--report",
            str(out),
        ]
    )
    r = json.loads(out.read_text())
    assert rc == 0 and r["completed"] is True
    assert r["zone_violation_s"] == 0.0
    assert r["faults"]["config"] == {"seed": 0, "uplink": {"loss_pct": 5.0}, "downlink": {"loss_pct": 5.0}}
    for direction in ("uplink", "downlink"):
        c = r["faults"]["counters"][direction]
        assert c["sent"] > 500, direction
        sigma = math.sqrt(0.05 * 0.95 / c["sent"])
        assert abs(c["lost"] / c["sent"] - 0.05) < 4.0 * sigma, (direction, c)
        assert c["duplicated"] == 0 and c["reordered"] == 0
        # delivered = not lost, less those still in flight at the end (no latency: none)
        assert c["delivered"] == c["sent"] - c["lost"], (direction, c)
    assert r["signing"] is None


def test_signed_sim_completes_with_every_frame_verified(tmp_path):
    """`offboard sim --signing-key FILE` (passphrase file, mode 0600): exit 0, the daemon
    accepted signed frames from the SITL and rejected none, the SITL rejected none of the
    daemon's; no fault injection reported."""
    key = tmp_path / "key"
    key.write_text("correct horse battery staple\n")
    os.chmod(key, 0o600)
    out = tmp_path / "report.json"
    rc = main(
        [
            "sim",
            "hover_step",
            "--dynamics",
            "rigid",
            "--duration",
            "3",
            "--quiet",
            "--signing-key",
            str(key),
            "--report",
            str(out),
        ]
    )
    r = json.loads(out.read_text())
    assert rc == 0 and r["completed"] is True
    assert r["signing"]["daemon_accepted"] > 1000
    assert r["signing"]["daemon_rejected"] == {}
    assert r["signing"]["sitl_rejected"] == {}
    assert r["faults"] is None


def test_sim_rejects_a_bad_fault_key_in_one_line(capsys):
    """`--fault bogus=1` exits 2 before any flight with the SITL parser's message naming the
    key and listing the known ones."""
    rc = main(["sim", "hover_step", "--fault", "bogus=1", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("offboard sim: error: --fault.bogus: unknown key (known: both, uplink, downlink, ")
    assert "Traceback" not in err


def test_campaign_runs_get_the_faults_seeded_by_their_own_seed():
    """`expand(..., faults=[...])`: every run carries the --fault items, and its FaultConfig is
    the SITL parser's, seeded by the run's seed (so seeds differ in their losses too)."""
    from offboard.evaluation.campaign import expand
    from sitl.faults import parse_fault_flags

    specs = expand(["default"], ["predictive"], [0, 7], faults=["both.loss_pct=10"])
    assert [s.faults for s in specs] == [("both.loss_pct=10",)] * 2
    assert [s.fault_config() for s in specs] == [
        parse_fault_flags(["both.loss_pct=10"], seed=0),
        parse_fault_flags(["both.loss_pct=10"], seed=7),
    ]
    assert expand(["default"], ["pid"], [1])[0].fault_config() is None
