"""The compiled inner steps (`sitl.plant_kernels`: `rotor_rigid_steps_kernel`, what `InnerLoop`
runs for the rotor model on the rigid plant, and `rotor_actuate_kernel`, on JSBSim) against the
general inner step, which runs the same pieces one by one with the Python glue between them.
Evidence: the general path, an independent composition of the same functions, on a flight
through every branch (lift-off from the ground, allocator saturation, attitude and rate
setpoints, touchdown, disarm): the same numbers, bit for bit, in the truth, the wire's EKF2
estimate, the rotors, the gyro and the counters."""

from __future__ import annotations

import math

import pytest

import sitl.autopilot as ap
from offboard.frames import euler_zyx_to_quat, q_ned_frd_from_q_enu_flu
from sitl.profiles import sim_config


def _sim(dynamics: str, calls: list[int]) -> ap.Simulation:
    """A px4-sih Simulation flown by PX4's controller whose compiled steps count their steps."""
    sim = ap.Simulation(sim_config("px4-sih", dynamics=dynamics, boot_s=0.0, attitude_controller="px4"))
    steps, step = sim._fused_steps, sim._actuated_step

    def counted_steps(dt: float, n: int) -> None:
        calls.append(n)
        steps(dt, n)

    def counted_step(dt: float) -> None:
        calls.append(1)
        step(dt)

    sim._fused_steps, sim._actuated_step = counted_steps, counted_step  # type: ignore[method-assign]
    return sim


def _fly(fused: bool, calls: list[int], dynamics: str) -> list[tuple]:
    sim = _sim(dynamics, calls)
    assert sim._fusable and sim._rigid == (dynamics == "rigid")
    sim._fusable = fused
    sim.setpoint((1.0, 0.0, 0.0, 0.0), 0.5, 7, None)
    assert sim.set_mode(ap.BASE_CUSTOM, ap.MAIN_OFFBOARD, 0) == ap.RESULT_ACCEPTED
    assert sim.arm_disarm(True, False) == ap.RESULT_ACCEPTED
    rows = []
    for k in range(700):
        t = 0.01 * k
        if k < 100:  # lift off and climb
            sim.setpoint((1.0, 0.0, 0.0, 0.0), 0.8, 7, None)
        elif k < 220:  # attitude steps that saturate the allocator
            q = euler_zyx_to_quat(0.6 * math.sin(3.0 * t), -0.5 * math.cos(2.0 * t), 1.5 * math.sin(t))
            sim.setpoint(q_ned_frd_from_q_enu_flu(q), 0.95 if k % 40 < 20 else 0.05, 7, None)
        elif k < 350:  # body-rate setpoints with a yaw rate (type_mask: attitude ignored)
            sim.setpoint(None, 0.5, 128, (2.0 * math.sin(4.0 * t), -1.0, 3.0))
        elif k < 690:  # level, little thrust: down to a touchdown
            sim.setpoint((1.0, 0.0, 0.0, 0.0), 0.2, 7, None)
        elif k == 690:
            sim.arm_disarm(False, True)
        sim.advance(0.01)
        s, w = sim.state, sim.wire_state
        rows.append(
            (
                s.t_s, *s.p_enu_m, *s.v_enu_m_s, *s.q_enu_flu, *s.omega_flu_rad_s, s.on_ground,
                *w.p_enu_m, *w.v_enu_m_s, *w.q_enu_flu, *sim.omega_meas, *sim.rotor_commands,
                *sim.torque_cmd, sim.thrust_applied_n, *sim.torque_applied_flu_nm,
                *sim._px4_loop.integral, *sim.saturation.torque_clamped_steps,
            )
        )  # fmt: skip
    return rows


@pytest.mark.parametrize("dynamics", ["rigid", "jsbsim"])
def test_the_compiled_inner_steps_fly_the_general_steps_numbers_bit_for_bit(dynamics):
    """The same flight with the compiled steps allowed and with them forbidden, on the rigid
    plant (`_fused_steps`, several steps a call) and on JSBSim (`_actuated_step`): every
    period's numbers equal exactly; the compiled path took (nearly) every inner step, the
    general one none, and the flight landed (the touchdown branch ran)."""
    fused_calls: list[int] = []
    general_calls: list[int] = []
    fused = _fly(True, fused_calls, dynamics)
    general = _fly(False, general_calls, dynamics)
    assert sum(fused_calls) >= 0.99 * 700 * 4 and not general_calls
    assert (max(fused_calls) > 1) == (dynamics == "rigid")  # several steps a call on the rigid plant
    assert fused[-1][14] and not fused[300][14]  # on the ground at the end, airborne mid-flight
    for k, (a, b) in enumerate(zip(fused, general, strict=True)):
        assert a == b, (k, [(i, x, y) for i, (x, y) in enumerate(zip(a, b)) if x != y][:4])


def test_a_hook_on_every_step_gets_one_compiled_step_a_call_and_a_force_the_general_way():
    """A recorder on `after_inner_step` sees every step: the compiled step runs one step a call
    and the hook after each; an external force (which the compiled steps do not model) sends
    each step the general way; without either, several steps a call."""
    calls: list[int] = []
    sim = _sim("rigid", calls)
    seen: list[float] = []
    sim.after_inner_step = lambda s: seen.append(s.t_s)
    sim.advance(0.01)
    assert seen == [0.0025, 0.005, 0.0075, 0.01] and calls == [1, 1, 1, 1]
    sim.after_inner_step = None
    sim.external_force_enu_n = (1.0, 0.0, 0.0)
    sim.advance(0.01)
    assert calls == [1, 1, 1, 1]
    sim.external_force_enu_n = None
    sim.advance(0.01)
    assert sum(calls) == 8 and len(calls) < 8


@pytest.mark.parametrize("what", ["wind", "faults", "collective"])
def test_a_plant_the_compiled_steps_do_not_model_is_not_compiled(what):
    """Wind, injected faults or the collective (paper) model: the compiled steps are off."""
    kw: dict = {"boot_s": 0.0, "dynamics": "rigid"}
    profile = "px4-sih"
    if what == "wind":
        from sitl.disturbances import WindParams

        kw["wind"] = WindParams(mean_enu_m_s=(2.0, 0.0, 0.0))
    elif what == "faults":
        from sitl.faults import parse_fault_flags

        kw["faults"] = parse_fault_flags(["both.loss_pct=10"])
    else:
        profile = "paper"
    sim = ap.Simulation(sim_config(profile, **kw))
    assert not sim._fusable


def test_a_recorder_of_several_steps_at_once_records_every_steps_numbers():
    """`offboard sim`'s plant recorder takes the rigid plant's compiled steps several at a time
    (`after_inner_steps`): its rows equal, bit for bit, those of the same recorder called after
    every step one at a time (`after_inner_step` alone), over the flight of the test above."""
    from offboard.evaluation.sitl_host import PlantRecorder

    rows = {}
    for batched in (True, False):
        calls: list[int] = []
        sim = _sim("rigid", calls)
        rec = PlantRecorder(sim)
        if not batched:
            sim.after_inner_steps = None
        sim.setpoint((1.0, 0.0, 0.0, 0.0), 0.8, 7, None)
        assert sim.set_mode(ap.BASE_CUSTOM, ap.MAIN_OFFBOARD, 0) == ap.RESULT_ACCEPTED
        assert sim.arm_disarm(True, False) == ap.RESULT_ACCEPTED
        for k in range(300):
            q = euler_zyx_to_quat(0.3 * math.sin(0.05 * k), -0.2 * math.cos(0.03 * k), 0.5)
            sim.setpoint(q_ned_frd_from_q_enu_flu(q), 0.8 if k < 150 else 0.4, 7, None)
            sim.advance(0.01)
        assert (max(calls) > 1) == batched
        rows[batched] = rec.rows
    assert len(rows[True]) == 300 * 4 and rows[True] == rows[False]
