"""The fault-matrix rows of hostile traffic: spoofed telemetry from a third process without
signing (the daemon's source lock), and unsigned, wrong-key and replayed frames with signing
required on both ends."""

from __future__ import annotations

import socket
import time

from pymavlink.dialects.v20 import common as mavlink

from offboard.link.signing import Signer, SigningKey, key_from_passphrase
from offboard.robustness.flight import MID_MISSION_S, Flight
from offboard.robustness.verdicts import Row, clearance_text, commands_in_window, result_facts
from sitl import autopilot as ap
from sitl.wire import Framer


def row_spoof_no_signing() -> Row:
    """A third process floods the daemon with LOCAL_POSITION_NED claiming to be system 1 / comp 1
    (position 40 m off): the daemon's source lock drops them (counted); the mission completes."""

    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind(("127.0.0.1", 0))
    holder: dict = {"sent": 0}

    def on_tick(t_s: float) -> None:
        if MID_MISSION_S <= t_s <= MID_MISSION_S + 3.0:
            m = mavlink.MAVLink_local_position_ned_message(int(t_s * 1000) + 5, 40.0, 40.0, -2.0, 0, 0, 0)
            spoof.sendto(m.pack(enc), ("127.0.0.1", holder["f"].daemon_port))
            holder["sent"] += 1

    f = Flight(on_tick=on_tick)
    holder["f"] = f
    try:
        f.start()
        res = f.finish()
    finally:
        spoof.close()
    s = f.sitl
    n = f.link.foreign_datagrams
    ok = res.completed and n > 100 and s.min_clearance_m > 0
    return Row(
        "spoofed LOCAL_POSITION_NED (sysid 1/comp 1) from a third process, no signing",
        "ignored: daemon locked to the autopilot's address, drops and counts them; mission completes",
        f"{res.exit_reason.value}; {n} spoofed datagrams dropped by the source lock; "
        f"min clearance {clearance_text(s)}",
        ok,
        result_facts(res, s) | {"spoofed_sent": holder["sent"], "spoofed_dropped": n},
    )


def row_signing_attacks() -> Row:
    """Signing required on both ends. A third process sends, to both ends: unsigned
    LOCAL_POSITION_NED / DO_SET_MODE(AUTO.LAND), the same signed with a wrong key, and frames
    signed with the right key but an old timestamp (replays). None has an effect; both sides
    count each kind; the mission completes."""

    key = key_from_passphrase("reliability matrix key")
    wrong = SigningKey(bytes(32), "wrong")
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind(("127.0.0.1", 0))
    t_unix0 = time.time()
    framers = {
        "unsigned": Framer(1, 1),
        "wrong key": Framer(1, 1, Signer(wrong, 0)),
        "replayed": Framer(1, 1, Signer(key, 0, clock=lambda: t_unix0 - 30.0)),
    }
    gcs_framers = {
        "unsigned": Framer(255, 190),
        "wrong key": Framer(255, 190, Signer(wrong, 0)),
        "replayed": Framer(254, 191, Signer(key, 0, clock=lambda: t_unix0 - 30.0)),
    }
    holder: dict = {"rounds": 0}

    def on_tick(t_s: float) -> None:
        f = holder["f"]
        if MID_MISSION_S <= t_s <= MID_MISSION_S + 2.0 and int(t_s * 100) % 5 == 0:
            holder["rounds"] += 1  # one datagram of each kind to each end
            for _kind, fr in framers.items():
                spoof.sendto(
                    fr.pack("LOCAL_POSITION_NED", int(t_s * 1000) + 5, 40.0, 40.0, -2.0, 0.0, 0.0, 0.0),
                    ("127.0.0.1", f.daemon_port),
                )
            for _kind, fr in gcs_framers.items():
                spoof.sendto(
                    fr.pack(
                        "COMMAND_LONG",
                        1.0,
                        float(ap.MAIN_AUTO),
                        float(ap.SUB_LAND),
                        0.0,
                        0.0,
                        0.0,
                        0.0,
                        176,
                        1,
                        1,
                        0,
                    ),
                    ("127.0.0.1", f.sitl.offboard_port),
                )

    f = Flight(sitl_key=key, daemon_key=key, on_tick=on_tick)
    holder["f"] = f
    try:
        f.start()
        res = f.finish()
    finally:
        spoof.close()
    s = f.sitl
    assert f.link.verifier is not None and s.offboard.verifier is not None  # signing on both ends
    dv = dict(f.link.verifier.counters)
    sv = dict(s.offboard.verifier.counters)
    # DO_SET_MODE AUTO.LAND taken by the SITL while the spoofer sent (plus 0.5 s): the
    # mission's own landing comes later
    window = (MID_MISSION_S, MID_MISSION_S + 2.5)
    land = commands_in_window(s.commands, 176, {2: ap.MAIN_AUTO, 3: ap.SUB_LAND}, *window)
    land_modes = [t for t, mode, _a in s.modes if mode == ap.AUTO_LAND and window[0] <= t <= window[1]]
    kinds = ("unsigned", "bad signature", "replayed")
    ok = (
        res.completed
        and not land
        and not land_modes
        and all(dv.get(k, 0) > 0 for k in kinds)
        and all(sv.get(k, 0) > 0 for k in kinds)
        and s.min_clearance_m > 0
    )

    def fmt(d: dict[str, int]) -> str:
        return ", ".join(f"{k} {d.get(k, 0)}" for k in kinds)

    return Row(
        "signing required: unsigned, wrong-key and replayed LOCAL_POSITION_NED / DO_SET_MODE",
        "all rejected and counted on both sides; no effect; mission completes",
        f"{res.exit_reason.value}; daemon rejected: {fmt(dv)}; SITL rejected: {fmt(sv)}; "
        f"spoofed DO_SET_MODE obeyed: {len(land)}",
        ok,
        result_facts(res, s)
        | {
            "spoof_rounds": holder["rounds"],
            "land_commands_taken": len(land),
            "land_mode_entries": len(land_modes),
        }
        | {f"daemon_rejected_{k}": dv.get(k, 0) for k in kinds}
        | {f"sitl_rejected_{k}": sv.get(k, 0) for k in kinds},
    )
