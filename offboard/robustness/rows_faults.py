"""The fault-matrix rows of injected faults: link faults (loss, jitter, latency, duplication,
reordering), plant faults mid-mission (gyro bias, thrust loss, gust) and a telemetry freeze, each
flown with `Flight` and judged from the SITL's side of the wire."""

from __future__ import annotations

import math

from offboard.robustness.flight import MID_MISSION_S, Flight
from offboard.robustness.verdicts import (
    Row,
    clearance_text,
    commands_in_window,
    link_facts,
    max_err_m,
    result_facts,
)
from sitl import autopilot as ap
from sitl.faults import FaultConfig, LinkFaults


def _completes(name: str, faults: FaultConfig | None, detail: str = "", **kw) -> Row:
    f = Flight(faults=faults, **kw).start()
    res = f.finish()
    s = f.sitl
    ok = res.completed and s.min_clearance_m > 0.0 and s.max_alt_m > 1.0
    facts = result_facts(res, s) | link_facts(s)
    facts["max_err_after_mid_m"] = max_err_m(res, MID_MISSION_S, MID_MISSION_S + 5.0)
    facts["max_err_before_mid_m"] = max_err_m(res, MID_MISSION_S - 5.0, MID_MISSION_S)
    parts = [
        f"{w}: {facts[w + '_lost']}/{facts[w + '_sent']} lost, {facts[w + '_duplicated']} dup, "
        f"{facts[w + '_reordered']} reord"
        for w in ("down", "up")
        if w + "_sent" in facts
    ]
    extra = "; " + ", ".join(parts) if parts else ""
    return Row(
        name,
        "mission completes, no zone violation" + detail,
        f"{res.exit_reason.value}; min clearance {clearance_text(s)}; daemon watchdog resends "
        f"{res.watchdog_resends}{extra}",
        ok,
        facts,
    )


def row_baseline() -> Row:
    return _completes("none (reference flight)", None)


def row_loss_jitter() -> Row:
    lf = LinkFaults(loss_pct=10.0, jitter_s=0.02)
    return _completes("10 % loss + 20 ms jitter, both ways", FaultConfig(seed=1, uplink=lf, downlink=lf))


def row_latency_dup_reorder() -> Row:
    lf = LinkFaults(latency_s=0.03, jitter_s=0.01, duplicate_pct=5.0, reorder_pct=5.0)
    return _completes(
        "30 ms latency + 10 ms jitter, 5 % duplicated, 5 % reordered, both ways",
        FaultConfig(seed=2, uplink=lf, downlink=lf),
    )


def row_gyro_bias() -> Row:
    return _completes(
        "gyro bias step 0.05 rad/s roll + pitch mid-mission",
        FaultConfig(gyro_bias_at_s=MID_MISSION_S, gyro_bias_step_rad_s=(0.05, 0.05, 0.0)),
    )


def row_thrust_loss() -> Row:
    return _completes(
        "thrust loss step -20 % mid-mission",
        FaultConfig(thrust_loss_at_s=MID_MISSION_S, thrust_loss_fraction=0.2),
    )


def row_gust() -> Row:
    return _completes(
        "wind gust 6 m/s east (1-cos, 2 s) mid-mission",
        FaultConfig(gust_at_s=MID_MISSION_S, gust_enu_m_s=(6.0, 0.0, 0.0), gust_duration_s=2.0),
    )


def _hold_delay(res) -> tuple[float | None, float | None]:
    """(wall seconds from the daemon's last state sample to its failsafe decision, from that
    sample to the last setpoint it sent) from its own records and event log."""
    last = max((r.wall_s for r in res.records), default=None)
    t_fs = None
    for line in res.events:
        if "failsafe:" in line:
            t_fs = float(line.split("]")[0].strip("[ "))
            break
    return (None if last is None or t_fs is None else t_fs - last), last


def row_telemetry_freeze() -> Row:
    """Telemetry stops mid-mission (HEARTBEAT goes on): the daemon must stop commanding and ask
    for hold within 0.5 s; the SITL must receive the DO_SET_MODE AUTO.LOITER and hold."""
    freeze_at = MID_MISSION_S
    f = Flight(faults=FaultConfig(freeze_at_s=freeze_at), telemetry_timeout_s=0.4).start()
    res = f.finish()
    s = f.sitl
    delay, _ = _hold_delay(res)
    hold_cmds = commands_in_window(s.commands, 176, {2: ap.MAIN_AUTO, 3: ap.SUB_LOITER}, freeze_at, math.inf)
    in_hold = s.sim.mode == ap.AUTO_LOITER and s.sim.armed and s.sim.state.p_enu_m[2] > 1.0
    ok = (
        res.exit_reason.value == "telemetry lost"
        and delay is not None
        and delay <= 0.5
        and bool(hold_cmds)
        and in_hold
    )
    facts = result_facts(res, s) | {
        "hold_delay_s": delay,
        "hold_commands": len(hold_cmds),
        "alt_end_m": s.sim.state.p_enu_m[2],
    }
    return Row(
        "telemetry freeze mid-mission (HEARTBEAT continues)",
        "daemon stops commanding, asks for hold <= 0.5 s after the last sample; vehicle holds",
        (
            f"{res.exit_reason.value}; hold asked {delay * 1000:.0f} ms after the last sample"
            if delay is not None
            else f"{res.exit_reason.value}; no failsafe decision logged"
        )
        + f"; SITL mode {'AUTO.LOITER' if s.sim.mode == ap.AUTO_LOITER else s.sim.mode}, "
        f"alt {s.sim.state.p_enu_m[2]:.1f} m",
        ok,
        facts,
    )
