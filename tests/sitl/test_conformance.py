"""Replays the docs/PX4-WIRE-FACTS.md scenario (sections 0-10) against the SITL over UDP and checks the
facts a client can tell, with the expected values read from tests/sitl/data/px4-wire-facts.json
(a copy of the recorded real PX4 is the independent evidence). The SITL is stepped by hand in simulated
time, so the scenario is deterministic and takes a few seconds of wall time."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.autopilot import SimConfig
from tests.sitl.helpers import (
    MAV_TYPE_GCS,
    MAV_TYPE_ONBOARD_CONTROLLER,
    Client,
    hand_stepped_sitl,
    run_for,
    step,
)

# A copy of the team's shared/px4-wire-facts.json (the recorded PX4 behaviour), kept in the
# repository so this suite never depends on a folder outside it; test_facts_copy_is_current
# checks the copy against the shared original wherever that is present.
FACTS_PATH = Path(__file__).resolve().parent / "data" / "px4-wire-facts.json"
SHARED_FACTS = Path(__file__).resolve().parents[3] / "shared" / "px4-wire-facts.json"

RESULTS = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED"}
STATUS = {0: "UNINIT", 3: "STANDBY", 4: "ACTIVE", 5: "CRITICAL"}
LANDED = {1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}
Q_LEVEL = (1.0, 0.0, 0.0, 0.0)


def facts():
    return json.loads(FACTS_PATH.read_text())


def sim_t(sitl) -> float:
    return sitl.sim.t_s


def heartbeats(msgs, sysid=1):
    return [m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid]


def texts(msgs):
    return [(m.severity, m.text) for m in msgs if m.get_type() == "STATUSTEXT"]


def ack_of(msgs, command):
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == command]
    return acks[0] if acks else None


def send_and_answer(sitl, client, fn, periods=2):
    """Send with `fn(client)`, let the SITL handle it, step `periods`, return what came back."""
    client.read()
    fn(client)
    sitl.poll(0.2)
    for _ in range(periods):
        step(sitl, (client,))
    return client.read()


@pytest.fixture(scope="module")
def scenario():
    """Runs the recorded scenario once; the tests below check one fact each on the record."""
    rec: dict = {}
    with hand_stepped_sitl(SimConfig(boot_s=3.0)) as (sitl, off, gcs):
        both = (off, gcs)

        def beat():
            off.heartbeat(MAV_TYPE_ONBOARD_CONTROLLER)
            gcs.heartbeat(MAV_TYPE_GCS)
            sitl.poll(0.2)

        # --- boot and section 1: idle 10 s ------------------------------------------------
        beat()
        off.read()
        gcs.read()
        for k in range(400):  # 4 s
            if k % 100 == 0:
                beat()
            step(sitl, both)
        rec["boot_off"] = off.read()
        rec["boot_gcs"] = gcs.read()
        t0 = sim_t(sitl)
        for k in range(1000):  # 10 s idle
            if k % 100 == 0:
                beat()
            step(sitl, both)
        rec["idle_window_s"] = sim_t(sitl) - t0
        rec["idle_off"] = off.read()
        rec["idle_gcs"] = gcs.read()

        # --- section 2: parameters --------------------------------------------------------
        def read_param(client, name):
            return lambda c: c.send(mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1))

        rec["params"] = {}
        for name in (
            "MPC_THR_HOVER",
            "COM_OF_LOSS_T",
            "COM_OBL_RC_ACT",
            "MPC_TILTMAX_AIR",
            "COM_DISARM_LAND",
            "MPC_LAND_SPEED",
            "SYS_AUTOSTART",
            "XXX_NOPARAM",
        ):
            ans_off = send_and_answer(sitl, off, read_param(off, name))
            rec["params"][name] = [m for m in ans_off if m.get_type() == "PARAM_VALUE"]
        rec["param_gcs"] = send_and_answer(sitl, gcs, read_param(gcs, "MPC_THR_HOVER"))
        rec["param_gcs_on_off"] = off.read()

        # --- section 3: REQUEST_MESSAGE and intervals ---------------------------------------
        rec["req_148"] = send_and_answer(sitl, off, lambda c: c.command(512, 148), periods=0)
        rec["req_148_gcs"] = gcs.read()
        rec["req_242"] = send_and_answer(sitl, off, lambda c: c.command(512, 242), periods=0)
        rec["set_interval"] = send_and_answer(sitl, off, lambda c: c.command(511, 32, 10000), periods=0)
        send_and_answer(sitl, off, lambda c: c.command(511, 31, 10000), periods=0)
        off.read()
        gcs.read()
        t0 = sim_t(sitl)
        run_for(sitl, 2.0, both)
        rec["interval_window_s"] = sim_t(sitl) - t0
        rec["after_interval_off"] = off.read()
        rec["after_interval_gcs"] = gcs.read()
        rec["get_interval"] = send_and_answer(sitl, off, lambda c: c.command(510, 32), periods=0)

        # --- section 4: unknown commands and foreign targets ------------------------------------
        rec["cmd_31999"] = send_and_answer(sitl, off, lambda c: c.command(31999))
        rec["cmd_31999_gcs"] = gcs.read()
        for key, target in (("t99", (99, 1)), ("t00", (0, 0)), ("t10", (1, 0)), ("t199", (1, 99))):
            gcs.read()
            rec[key] = send_and_answer(sitl, off, lambda c, tg=target: c.command(512, 148, target=tg))
            rec[key + "_gcs"] = gcs.read()

        # --- section 5: OFFBOARD without and with a stream -------------------------------------
        beat()
        rec["offboard_nostream"] = send_and_answer(sitl, off, lambda c: c.command(176, 1, 6))
        rec["offboard_nostream_gcs"] = gcs.read()
        beat()
        run_for(sitl, 1.0, both)
        rec["hb_offboard_nostream"] = heartbeats(gcs.read())
        for k in range(100):  # 2 s of 50 Hz stream, thrust 0.1
            if k % 2 == 0:
                off.setpoint(Q_LEVEL, 0.1)
                sitl.poll(0.2)
            if k % 50 == 0:
                beat()
            step(sitl, both)
        rec["hb_offboard_stream"] = heartbeats(gcs.read())
        rec["att_target_echo"] = [m for m in off.read() if m.get_type() == "ATTITUDE_TARGET"]

        def stream(seconds, thrust):
            for k in range(int(round(seconds / 0.01))):
                if k % 2 == 0:
                    off.setpoint(Q_LEVEL, thrust)
                    sitl.poll(0.2)
                if k % 100 == 0:
                    beat()
                step(sitl, both)

        # --- section 6: arm, climb, hover ------------------------------------------------------
        off.read()
        gcs.read()
        off.setpoint(Q_LEVEL, 0.1)
        rec["arm_t"] = sim_t(sitl)
        rec["arm"] = send_and_answer(sitl, off, lambda c: c.command(400, 1), periods=0)
        stream(1.0, 0.1)
        rec["arm_gcs"] = gcs.read()
        rec["arm_off_rest"] = off.read()
        # climb as recorded, then brake (the SITL has no drag, so hover thrust would keep the
        # climb rate; PX4's SIH slowed down by drag), then hover
        stream(1.0, 0.75)
        stream(1.0, 0.25)
        stream(2.0, 0.5)
        off.read()
        gcs.read()

        # --- section 7: stream stopped ---------------------------------------------------------
        rec["last_sp_t"] = sitl.sim.last_setpoint.t_s
        t_fs = None
        for k in range(300):
            if k % 100 == 0:
                beat()
            step(sitl, both)
            got = gcs.read()
            rec.setdefault("loss_gcs", []).extend(got)
            if t_fs is None and any(
                m.get_type() == "STATUSTEXT" and m.text == "Failsafe activated" for m in got
            ):
                t_fs = sim_t(sitl)
        rec["failsafe_t"] = t_fs
        rec["loss_off"] = off.read()
        rec["disarm_air"] = send_and_answer(sitl, off, lambda c: c.command(400, 0))
        rec["disarm_air_gcs"] = gcs.read()
        rec["armed_after_disarm_attempt"] = sitl.sim.armed

        # --- section 8: land ---------------------------------------------------------------------
        rec["land_t"] = sim_t(sitl)
        rec["land"] = send_and_answer(sitl, off, lambda c: c.command(176, 1 | 128, 4, 6), periods=0)
        timeline = []
        for k in range(6000):
            if k % 100 == 0:
                beat()
            step(sitl, both)
            for m in off.read():
                if m.get_type() == "EXTENDED_SYS_STATE":
                    if not timeline or timeline[-1][1] != m.landed_state:
                        timeline.append((sim_t(sitl), m.landed_state))
            for m in gcs.read():
                rec.setdefault("land_gcs", []).append((sim_t(sitl), m))
            if not sitl.sim.armed and k % 100 == 99:
                break
        run_for(sitl, 1.5, both)
        rec["land_timeline"] = timeline
        rec["after_land_hb"] = heartbeats(gcs.read())

        # --- section 9: address latching -------------------------------------------------------
        intruder = Client(254, 191, sitl.offboard_port)
        try:
            intruder.heartbeat(MAV_TYPE_ONBOARD_CONTROLLER)
            sitl.poll(0.2)
            off.read()
            run_for(sitl, 2.0, (off, gcs, intruder))
            rec["latch_intruder"] = intruder.read()
            rec["latch_main"] = off.read()
        finally:
            intruder.close()

        # --- section 10: GCS heartbeat on the offboard link, arm without setpoints -------------
        off.heartbeat(MAV_TYPE_GCS)
        sitl.poll(0.2)
        run_for(sitl, 1.5, both)  # let the last setpoint go stale
        off.read()
        gcs.read()
        rec["arm_nostream"] = send_and_answer(sitl, off, lambda c: c.command(400, 1))
        rec["arm_nostream_gcs"] = gcs.read()
    return rec


# ------------------------------------------------------------------------ section 0 / 1
def test_every_packet_is_mavlink2_from_1_1(scenario):
    """Section 0: PX4 is sysid 1 / compid 1, MAVLink 2 from the first heartbeat on."""
    msgs = [m for m in scenario["boot_off"] + scenario["boot_gcs"] if m.get_srcSystem() == 1]
    assert msgs and all(m.get_srcComponent() == 1 for m in msgs)
    assert all(m.get_msgbuf()[0] == 0xFD for m in msgs)


def test_boot_uninit_then_standby(scenario):
    """Section 0: the first heartbeats say UNINIT, STANDBY about 3 s later."""
    hbs = heartbeats(scenario["boot_gcs"])
    assert STATUS[hbs[0].system_status] == "UNINIT"
    assert STATUS[hbs[-1].system_status] == "STANDBY"


def test_idle_heartbeat_fields(scenario):
    """Section 1: type, autopilot, base_mode, custom_mode, system_status, mavlink_version."""
    exp = facts()["s1_idle"]["heartbeats"]["gcs 1/1"]
    for key in ("idle_off", "idle_gcs"):
        hb = heartbeats(scenario[key])[-1]
        assert (
            hb.type,
            hb.autopilot,
            hb.base_mode,
            hb.custom_mode,
            STATUS[hb.system_status],
            hb.mavlink_version,
        ) == (2, 12, exp["base_mode"], exp["custom_mode"], exp["system_status"], exp["mavlink_version"])


@pytest.mark.parametrize("link", ["offboard", "gcs"])
def test_idle_stream_rates_per_sim_second(scenario, link):
    """Section 1: the streams a client reads come at PX4's rates per simulated second (10 %)."""
    exp = facts()["s1_idle"]["rates_per_sim_s"][link]
    msgs = scenario["idle_off" if link == "offboard" else "idle_gcs"]
    window = scenario["idle_window_s"]
    names = [
        "HEARTBEAT",
        "ATTITUDE",
        "ATTITUDE_QUATERNION",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "SYS_STATUS",
        "EXTENDED_SYS_STATE",
        "ATTITUDE_TARGET",
        "VFR_HUD",
        "GPS_RAW_INT",
    ]
    if link == "offboard":
        names.append("ODOMETRY")
    for name in names:
        n = sum(1 for m in msgs if m.get_type() == name and m.get_srcSystem() == 1)
        assert n / window == pytest.approx(exp[name], rel=0.1, abs=0.15), name
    assert not any(m.get_type() == "ODOMETRY" for m in scenario["idle_gcs"])


def test_heartbeats_forwarded_between_links(scenario):
    """Section 0: the GCS heartbeat shows on the offboard link and the client's on the GCS link."""
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 255 for m in scenario["idle_off"])
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 254 for m in scenario["idle_gcs"])


def test_time_boot_ms_is_sim_time(scenario):
    """Section 1: time_boot_ms follows simulated time, the same on both links."""
    lp = [m.time_boot_ms for m in scenario["idle_off"] if m.get_type() == "LOCAL_POSITION_NED"]
    assert lp[-1] - lp[0] == pytest.approx(1000 * scenario["idle_window_s"], abs=50)
    gl = [m.time_boot_ms for m in scenario["idle_gcs"] if m.get_type() == "LOCAL_POSITION_NED"]
    assert abs(gl[-1] - lp[-1]) <= 40


# ------------------------------------------------------------------------ section 2
@pytest.mark.parametrize(
    "name",
    [
        "MPC_THR_HOVER",
        "COM_OF_LOSS_T",
        "COM_OBL_RC_ACT",
        "MPC_TILTMAX_AIR",
        "COM_DISARM_LAND",
        "MPC_LAND_SPEED",
        "SYS_AUTOSTART",
    ],
)
def test_param_value_and_type(scenario, name):
    """Section 2: one PARAM_VALUE per request, the recorded value and type (INT32 bytewise)."""
    f = facts()["s2_params"]
    exp = f.get(name) or f["extra"][name]
    got = scenario["params"][name]
    assert len(got) == 1
    m = got[0]
    assert m.param_id == name
    if exp["type"] == "INT32":
        assert m.param_type == mavlink.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", m.param_value))[0] == exp["value_as_bytewise_int"]
    else:
        assert m.param_type == mavlink.MAV_PARAM_TYPE_REAL32
        assert m.param_value == pytest.approx(exp["value"], rel=1e-6)


def test_unknown_param_gets_no_answer(scenario):
    """Section 2: an unknown name gets no PARAM_VALUE at all."""
    assert scenario["params"]["XXX_NOPARAM"] == []


def test_param_answer_only_on_asking_link(scenario):
    """Section 2: a request on the GCS link is answered on the GCS link only."""
    assert [m.param_id for m in scenario["param_gcs"] if m.get_type() == "PARAM_VALUE"] == ["MPC_THR_HOVER"]
    assert not any(m.get_type() == "PARAM_VALUE" for m in scenario["param_gcs_on_off"])


# ------------------------------------------------------------------------ section 3
@pytest.mark.parametrize("key,name", [("req_148", "AUTOPILOT_VERSION"), ("req_242", "HOME_POSITION")])
def test_request_message_comes_before_ack(scenario, key, name):
    """Section 3: the requested message arrives before the ACCEPTED ACK, addressed to 254/191."""
    msgs = [m for m in scenario[key] if m.get_type() in (name, "COMMAND_ACK")]
    assert [m.get_type() for m in msgs] == [name, "COMMAND_ACK"]
    ack = msgs[1]
    assert (RESULTS[ack.result], ack.target_system, ack.target_component) == ("ACCEPTED", 254, 191)


def test_autopilot_version_fields(scenario):
    """Section 3: capabilities 0xE8FF, flight and middleware version 1.17.0 dev, board 1."""
    exp = facts()["s3_request_message"]["AUTOPILOT_VERSION"]["message"]
    av = next(m for m in scenario["req_148"] if m.get_type() == "AUTOPILOT_VERSION")
    assert (
        av.capabilities,
        av.flight_sw_version,
        av.middleware_sw_version,
        av.board_version,
        av.vendor_id,
        av.product_id,
    ) == (
        exp["capabilities"],
        exp["flight_sw_version"],
        exp["middleware_sw_version"],
        exp["board_version"],
        exp["vendor_id"],
        exp["product_id"],
    )
    assert av.uid != 0
    assert not any(m.get_type() == "AUTOPILOT_VERSION" for m in scenario["req_148_gcs"])


def test_set_message_interval_applies_to_one_link(scenario):
    """Section 3: LOCAL_POSITION_NED at 10000 us -> ~100 /sim-s on the offboard link, GCS stays 50."""
    assert RESULTS[ack_of(scenario["set_interval"], 511).result] == "ACCEPTED"
    w = scenario["interval_window_s"]
    n_off = sum(1 for m in scenario["after_interval_off"] if m.get_type() == "LOCAL_POSITION_NED")
    n_gcs = sum(1 for m in scenario["after_interval_gcs"] if m.get_type() == "LOCAL_POSITION_NED")
    assert n_off / w == pytest.approx(100.0, rel=0.05)
    assert n_gcs / w == pytest.approx(50.0, rel=0.05)


def test_get_message_interval(scenario):
    """Section 3: GET_MESSAGE_INTERVAL(32) -> MESSAGE_INTERVAL(32, 10000) and ACCEPTED."""
    mi = [m for m in scenario["get_interval"] if m.get_type() == "MESSAGE_INTERVAL"]
    assert [(m.message_id, m.interval_us) for m in mi] == [(32, 10000)]
    assert RESULTS[ack_of(scenario["get_interval"], 510).result] == "ACCEPTED"


# ------------------------------------------------------------------------ section 4
def test_unknown_command_unsupported_without_statustext(scenario):
    """Section 4: COMMAND_LONG 31999 -> UNSUPPORTED, no STATUSTEXT."""
    assert (
        RESULTS[ack_of(scenario["cmd_31999"], 31999).result]
        == facts()["s4_commands"]["unknown_cmd_31999"]["result"]
    )
    assert texts(scenario["cmd_31999_gcs"]) == []


@pytest.mark.parametrize(
    "key,fact",
    [
        ("t99", "target_sys_99"),
        ("t00", "target_sys_0_broadcast"),
        ("t10", "target_comp_0"),
        ("t199", "target_comp_99"),
    ],
)
def test_command_targets(scenario, key, fact):
    """Section 4: foreign targets ignored, 0/0 forwarded to the GCS link only, 1/0 handled."""
    exp = facts()["s4_commands"][fact]
    ack = ack_of(scenario[key], 512)
    assert (RESULTS[ack.result] if ack else None) == exp["result"]
    assert any(m.get_type() == "AUTOPILOT_VERSION" for m in scenario[key]) == exp["autopilot_version_sent"]
    fwd = any(m.get_type() == "COMMAND_LONG" and m.get_srcSystem() == 254 for m in scenario[key + "_gcs"])
    assert fwd == exp["forwarded_to_gcs_link"]


# ------------------------------------------------------------------------ section 5
def test_offboard_accepted_disarmed_without_stream(scenario):
    """Section 5: DO_SET_MODE OFFBOARD with no stream while disarmed: ACCEPTED, no STATUSTEXT."""
    assert RESULTS[ack_of(scenario["offboard_nostream"], 176).result] == "ACCEPTED"
    assert texts(scenario["offboard_nostream_gcs"]) == []


def test_offboard_heartbeat_without_and_with_stream(scenario):
    """Section 5: OFFBOARD 393216 base_mode 1 UNINIT without a stream, base_mode 17 STANDBY with one."""
    hb = scenario["hb_offboard_nostream"][-1]
    assert (hb.custom_mode, hb.base_mode, STATUS[hb.system_status]) == (393216, 1, "UNINIT")
    hb = scenario["hb_offboard_stream"][-1]
    assert (hb.custom_mode, hb.base_mode, STATUS[hb.system_status]) == (393216, 17, "STANDBY")


def test_attitude_target_echoes_setpoint(scenario):
    """Section 5: ATTITUDE_TARGET echoes q and thrust as sent, type_mask 0."""
    m = scenario["att_target_echo"][-1]
    assert (tuple(m.q), m.thrust, m.type_mask) == (Q_LEVEL, pytest.approx(0.1, abs=1e-7), 0)


# ------------------------------------------------------------------------ section 6
def test_arm_in_offboard_with_stream(scenario):
    """Section 6: ARM in OFFBOARD with a live stream: ACCEPTED, 'Armed by external command' then
    'Takeoff detected' (severity 6) on the GCS link only, IN_AIR within 0.25 s, base_mode 145 ACTIVE."""
    assert RESULTS[ack_of(scenario["arm"], 400).result] == "ACCEPTED"
    exp = [(s["sev"], s["text"]) for s in facts()["s6_arm_climb_hover"]["statustext"]]
    assert texts(scenario["arm_gcs"]) == exp
    assert texts(scenario["arm_off_rest"]) == []
    hb = heartbeats(scenario["arm_gcs"])[-1]
    assert (hb.base_mode, hb.custom_mode, STATUS[hb.system_status]) == (145, 393216, "ACTIVE")


def test_landed_state_in_air_after_arming(scenario):
    """Section 6: landed_state goes ON_GROUND -> IN_AIR 0.13-0.21 s after arming (before lift-off)."""
    t_ms = None
    for m in scenario["arm_off_rest"]:
        if hasattr(m, "time_boot_ms"):
            t_ms = m.time_boot_ms  # ESS has no timestamp: use the period's other messages
        elif m.get_type() == "EXTENDED_SYS_STATE" and LANDED[m.landed_state] == "IN_AIR":
            break
    assert 0.1 <= t_ms / 1000.0 - scenario["arm_t"] <= 0.25


# ------------------------------------------------------------------------ section 7
def test_failsafe_after_com_of_loss_t(scenario):
    """Section 7: 'Failsafe activated' (CRITICAL) 1.0-1.3 s after the last setpoint, nothing else."""
    dt = scenario["failsafe_t"] - scenario["last_sp_t"]
    assert 1.0 <= dt <= 1.3
    assert texts(scenario["loss_gcs"]) == [(2, "Failsafe activated")]


def test_failsafe_heartbeat_posctl_critical(scenario):
    """Section 7: the heartbeat shows POSCTL 196608, base_mode 209, CRITICAL."""
    exp = facts()["s7_offboard_loss"]["heartbeat_timeline"][0]
    hb = heartbeats(scenario["loss_gcs"])[-1]
    assert (hb.custom_mode, hb.base_mode, STATUS[hb.system_status]) == (
        exp["custom_mode"],
        exp["base_mode"],
        exp["system_status"],
    )


def test_failsafe_descends(scenario):
    """Section 7: without RC, POSCTL descends at about MPC_LAND_SPEED (0.5-0.9 m/s recorded)."""
    vz = [m.vz for m in scenario["loss_off"] if m.get_type() == "LOCAL_POSITION_NED"][-20:]
    assert 0.5 <= sum(vz) / len(vz) <= 0.9


def test_disarm_in_air_rejected(scenario):
    """Section 7: disarm without force in the air: TEMPORARILY_REJECTED, 'Disarming denied: not landed'."""
    exp = facts()["s7_offboard_loss"]["disarm_no_force"]
    assert RESULTS[ack_of(scenario["disarm_air"], 400).result] == exp["result"]
    assert texts(scenario["disarm_air_gcs"]) == [(s["sev"], s["text"]) for s in exp["statustext"]]
    assert scenario["armed_after_disarm_attempt"] is True


# ------------------------------------------------------------------------ section 8
def test_land_mode_heartbeat(scenario):
    """Section 8: AUTO.LAND accepted; heartbeat 100925440, base_mode 157, ACTIVE."""
    assert RESULTS[ack_of(scenario["land"], 176).result] == "ACCEPTED"
    hbs = [m for _, m in scenario["land_gcs"] if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1]
    land = [h for h in hbs if h.custom_mode == 100925440]
    assert land and (land[0].base_mode, STATUS[land[0].system_status]) == (157, "ACTIVE")


def test_landed_state_sequence(scenario):
    """Section 8: LANDING within 0.15 s of the request, then ON_GROUND."""
    tl = scenario["land_timeline"]
    assert [LANDED[s] for _, s in tl] == ["LANDING", "ON_GROUND"]
    assert tl[0][0] - scenario["land_t"] <= 0.15


def test_landing_texts_and_auto_disarm(scenario):
    """Section 8: 'Landing detected' then 'Disarmed by landing' COM_DISARM_LAND (2 s) later."""
    st = [(t, m.text) for t, m in scenario["land_gcs"] if m.get_type() == "STATUSTEXT"]
    assert [x for _, x in st] == ["Landing detected", "Disarmed by landing"]
    assert st[1][0] - st[0][0] == pytest.approx(2.0, abs=0.02)


def test_mode_reverts_to_offboard_after_auto_disarm(scenario):
    """Section 8: after the auto-disarm the mode is OFFBOARD, base_mode 17, UNINIT."""
    exp = facts()["s8_land"]["heartbeat_timeline"][-1]
    hb = scenario["after_land_hb"][-1]
    assert (hb.custom_mode, hb.base_mode, STATUS[hb.system_status]) == (
        exp["custom_mode"],
        exp["base_mode"],
        exp["system_status"],
    )


# ------------------------------------------------------------------------ section 9 / 10
def test_address_latching(scenario):
    """Section 9: a second source port gets nothing; the first keeps getting the streams."""
    assert scenario["latch_intruder"] == []
    assert len(scenario["latch_main"]) > 400


def test_arm_without_stream_rejected_in_chunks(scenario):
    """Section 10: arming in OFFBOARD with no stream: TEMPORARILY_REJECTED and the 2-chunk
    'Arming denied: Resolve system health failures first' on both links once both heard a GCS
    heartbeat."""
    exp = facts()["s10_gcs_heartbeat_on_offboard_link"]["arm_without_setpoints"]
    assert RESULTS[ack_of(scenario["arm_nostream"], 400).result] == exp["result"]
    want = [(s["sev"], s["text"]) for s in exp["statustext"]]
    for key in ("arm_nostream", "arm_nostream_gcs"):
        chunks = [m for m in scenario[key] if m.get_type() == "STATUSTEXT"]
        assert [(m.severity, m.text) for m in chunks] == want
        assert [m.chunk_seq for m in chunks] == [0, 1] and chunks[0].id == chunks[1].id != 0


def test_facts_copy_is_current():
    """The repository's copy of px4-wire-facts.json equals the shared original (when present)."""
    if not SHARED_FACTS.exists():
        pytest.skip(f"{SHARED_FACTS} not present: nothing to compare the copy with")
    assert json.loads(FACTS_PATH.read_text()) == json.loads(SHARED_FACTS.read_text())
