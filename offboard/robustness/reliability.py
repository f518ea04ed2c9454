"""Reliability: the daemon flown against the bundled SITL under injected faults, hostile traffic
and peer failures, each scenario a row of the fault matrix (`offboard faults`).

Every scenario runs the real pieces over loopback UDP: the SITL (`sitl.server.Sitl`, lockstep,
with `sitl.faults`) in a thread, the daemon (`offboard.daemon.run_mission`) over
`offboard.link.signing.secure_transport` (locked to the autopilot's address, optionally
signing). Verdicts come from the SITL's side of the wire (what it received, its modes, its true
plant state against the mission's no-fly zones via `offboard.geometry.signed_distance`), not from
the daemon's own account, except where the row is about what the daemon decided and when.

This module is the matrix: its rows by name (`ROWS`, the order `offboard faults` runs them in) and
its Markdown table (`markdown`). The pieces live by job: the flight harness in
`offboard.robustness.flight`, the row record and its facts in `offboard.robustness.verdicts`, the
rows in `rows_faults` (injected faults), `rows_peers` (peer failures) and `rows_hostile` (hostile
traffic); the names other modules import from here are re-exported.
"""

from __future__ import annotations

from collections.abc import Callable

from offboard.robustness.flight import MID_MISSION_S, Flight, ObservedSitl
from offboard.robustness.rows_faults import (
    row_baseline,
    row_gust,
    row_gyro_bias,
    row_latency_dup_reorder,
    row_loss_jitter,
    row_telemetry_freeze,
    row_thrust_loss,
)
from offboard.robustness.rows_hostile import row_signing_attacks, row_spoof_no_signing
from offboard.robustness.rows_peers import row_daemon_killed, row_pilot_takeover, row_sitl_restart
from offboard.robustness.verdicts import Row, commands_in_window

__all__ = [
    "MID_MISSION_S",
    "ROWS",
    "Flight",
    "ObservedSitl",
    "Row",
    "commands_in_window",
    "markdown",
    "row_baseline",
    "row_daemon_killed",
    "row_gust",
    "row_gyro_bias",
    "row_latency_dup_reorder",
    "row_loss_jitter",
    "row_pilot_takeover",
    "row_signing_attacks",
    "row_sitl_restart",
    "row_spoof_no_signing",
    "row_telemetry_freeze",
    "row_thrust_loss",
]

ROWS: dict[str, Callable[[], Row]] = {
    "baseline": row_baseline,
    "loss_jitter": row_loss_jitter,
    "latency_dup_reorder": row_latency_dup_reorder,
    "telemetry_freeze": row_telemetry_freeze,
    "daemon_killed": row_daemon_killed,
    "pilot_takeover": row_pilot_takeover,
    "sitl_restart": row_sitl_restart,
    "gyro_bias": row_gyro_bias,
    "thrust_loss": row_thrust_loss,
    "gust": row_gust,
    "spoof": row_spoof_no_signing,
    "signing": row_signing_attacks,
}


def markdown(rows: list[Row]) -> str:
    out = ["| fault | expected behaviour | measured | pass |", "|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r.fault} | {r.expected} | {r.measured} | {'PASS' if r.passed else 'FAIL'} |")
    return "\n".join(out)
