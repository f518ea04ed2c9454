"""The compiled kernels (`offboard.jit`: the px4-sih inner loop, the rigid-body RK4, PX4's
attitude controller) against their own source run by the interpreter (``NUMBA_DISABLE_JIT=1``):
the same flight, step for step, to 1e-12. Evidence: an independent execution of the same source
(CPython instead of numba's LLVM code), on a flight that exercises every branch the kernels have
(allocator saturation and desaturation, the integrators' freeze, rate and attitude setpoints,
the predictive attitude law on the rotor model, disarming)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

#: a scripted px4-sih flight on the rigid plant, printed as JSON: every period's true state, the
#: rotor commands, the rate integrators and the closed-loop study's RK4 state
FLIGHT = r"""
import json, math
import sitl.autopilot as ap
from offboard.frames import q_ned_frd_from_q_enu_flu, euler_zyx_to_quat
from offboard.jit import compiled
from sitl.dynamics.rigid import rk4_step
from sitl.profiles import sim_config
from sitl.sensors import GyroNoiseParams

out = {"compiled": compiled(), "periods": []}
for controller in ("px4", "predictive"):
    sim = ap.Simulation(sim_config("px4-sih", dynamics="rigid", boot_s=0.0, attitude_controller=controller))
    sim.setpoint((1.0, 0.0, 0.0, 0.0), 0.5, 7, None)
    assert sim.set_mode(ap.BASE_CUSTOM, ap.MAIN_OFFBOARD, 0) == ap.RESULT_ACCEPTED
    sim.set_plant_state((0.0, 0.0, 30.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert sim.arm_disarm(True, False) == ap.RESULT_ACCEPTED
    for k in range(400):
        t = 0.01 * k
        if k < 120:  # attitude steps that saturate the allocator
            q = euler_zyx_to_quat(0.6 * math.sin(3.0 * t), -0.5 * math.cos(2.0 * t), 1.5 * math.sin(t))
            sim.setpoint(q_ned_frd_from_q_enu_flu(q), 0.95 if k % 40 < 20 else 0.05, 7, None)
        elif k < 250:  # body-rate setpoints with a yaw rate (type_mask: attitude ignored)
            sim.setpoint(None, 0.5, 128, (2.0 * math.sin(4.0 * t), -1.0, 3.0))
        elif k < 380:
            q = euler_zyx_to_quat(0.1, 0.05, -0.3)
            sim.setpoint(q_ned_frd_from_q_enu_flu(q), 0.55, 7, None)
        elif k == 380:
            sim.arm_disarm(False, True)  # forced disarm in the air: the rotors spin down
        sim.advance(0.01)
        s = sim.state
        out["periods"].append(
            [*s.p_enu_m, *s.v_enu_m_s, *s.q_enu_flu, *s.omega_flu_rad_s, *sim.rotor_commands,
             *sim._px4_loop.integral, *sim.torque_cmd]
        )
x = tuple(float(i) for i in range(12))
for k in range(200):
    x = rk4_step(x, 0.002, 12.0 + math.sin(k), 0.01, -0.02, 0.003 * k, 0.1, 0.0, -0.1, 1.2, (0.01, 0.012, 0.02))
out["rk4"] = list(x)
print(json.dumps(out))
"""


#: the outer laws (the offset-free default, the paper's law in one_step and barrier modes) over noisy
#: samples of a circle through every zone kind and past three other aircraft: every output
LAW = r"""
import json, math, random
from dataclasses import replace
from offboard.control.interface import PredictiveController
from offboard.control.params import DEFAULT, PAPER
from offboard.control.position import PositionLaw
from offboard.control.traffic import TrafficParams, TrafficTrack
from offboard.control.types import Reference, VehicleState
from offboard.geometry import CylinderZone, PolygonZone, SphereZone
from offboard.jit import compiled

zones = (
    SphereZone((6.0, 0.0, 10.0), 3.0, "s"),
    CylinderZone((-5.0, -4.0), 2.0, 0.0, 12.0, "c"),
    PolygonZone(((2.0, -8.0), (6.0, -8.0), (6.0, -4.0), (3.0, -3.0)), 0.0, 25.0, "convex"),
    PolygonZone(((-8.0, 3.0), (-3.0, 3.0), (-3.0, 8.0), (-5.0, 5.0), (-8.0, 8.0)), 8.0, 11.0, "notch"),
)
rng = random.Random(7)
out = {"compiled": compiled(), "outputs": []}
ctl = PredictiveController(DEFAULT, zones)
one_step = PositionLaw(replace(PAPER.position, zone_mode="one_step"), zones)
barrier = PositionLaw(replace(PAPER.position, zone_mode="barrier"), zones)  # its one-call step
for k in range(3000):
    t = 0.01 * k
    w = 0.7
    c, s = math.cos(w * t), math.sin(w * t)
    p = (5.0 * c + rng.gauss(0, 0.3), 5.0 * s + rng.gauss(0, 0.3), 10.0 + rng.gauss(0, 0.3))
    v = (-3.5 * s + rng.gauss(0, 0.5), 3.5 * c + rng.gauss(0, 0.5), rng.gauss(0, 0.3))
    ref = Reference((6.0 * c, 6.0 * s, 10.0), (-4.2 * s, 4.2 * c, 0.0), (-2.9 * c, -2.9 * s, 0.0), 0.3, t)
    if k % 500 == 250:
        tracks = [TrafficTrack(f"traffic:t:{i}", (p[0] + 3.0 - i, p[1] + 2.0 * i, p[2]), (-1.0, 0.5, 0.0), t, 1.0)
                  for i in range(3)]
        ctl.set_traffic(tracks, TrafficParams())
    elif k % 500 == 0:
        ctl.set_traffic([], TrafficParams())
    o = ctl.update(VehicleState(t, p, v, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), ref)
    q = one_step.step(VehicleState(t, p, v), ref)
    b = barrier.step(VehicleState(t, p, v), ref)
    out["outputs"].append([*o.target.q_enu_flu, o.target.thrust_norm, *o.accel_enu_m_s2, *q.accel_enu_m_s2, q.clearance_m, len(q.active),
                           *b.q_enu_flu, b.thrust_norm, *b.accel_enu_m_s2, b.clearance_m, len(b.active),
                           len(o.diagnostics.active_constraints)])
print(json.dumps(out))
"""


#: the exact projection's compiled loops on seeded random problems of every shape the law poses:
#: 3 variables with the thrust ball, a lazy tilt cone and contradicting rows; 4 and 5 variables
#: (the slack stages) with the ball by vertical priority; the exact ball search; every result
QP = r"""
import json, math, random
from offboard.control.qp import project, project3
from offboard.jit import compiled

rng = random.Random(11)
g = 9.80665
out = {"compiled": compiled(), "results": []}
def unit(n):
    v = [rng.gauss(0, 1) for _ in range(n)]
    s = math.sqrt(sum(x * x for x in v))
    return tuple(x / s for x in v)
def tilt_rows(n, tan_t):
    return [(-math.cos(2 * math.pi * i / n), -math.sin(2 * math.pi * i / n), tan_t) for i in range(n)]
for case in range(600):
    kind = case % 4
    if kind in (0, 1):  # the outer problem: zone rows, minimum thrust, 8 tilt facets, the ball
        nz = rng.randint(0, 4)
        rows = [unit(3) for _ in range(nz)] + [(0.0, 0.0, 1.0)]
        b = [rng.uniform(-8.0, 8.0) for _ in range(nz)] + [-g + 2.0]
        tan_t = math.tan(math.radians(45.0)) * math.cos(math.pi / 8)
        cone = tilt_rows(8, tan_t)
        rows += [(a0 / math.sqrt(1 + tan_t**2), a1 / math.sqrt(1 + tan_t**2), a2 / math.sqrt(1 + tan_t**2)) for a0, a1, a2 in cone]
        b += [-tan_t * g / math.sqrt(1 + tan_t**2)] * 8
        x0 = [rng.uniform(-15, 15), rng.uniform(-15, 15), rng.uniform(-12, 15)]
        r = project3(*x0, rows, b, nz + 1, 1.0, g, (0.0, 0.0, g), rng.uniform(12.0, 25.0), exact_ball=kind == 0)
    elif kind == 2:  # a slack stage: 4 or 5 variables, vertical priority on the ball
        n = rng.choice((4, 5))
        m = rng.randint(2, 12)
        rows = [unit(n) for _ in range(m)] + [tuple(1.0 if j == n - 1 else 0.0 for j in range(n))]
        b = [rng.uniform(-6.0, 6.0) for _ in range(m)] + [0.0]
        x0 = [rng.uniform(-15, 15) for _ in range(3)] + [0.0] * (n - 3)
        r = project(x0, rows, b, (0.0, 0.0, g), rng.uniform(12.0, 25.0), exact_ball=False)
    else:  # the exact ball search on few rows, some contradicting
        m = rng.randint(1, 5)
        rows = [unit(3) for _ in range(m)]
        b = [rng.uniform(-10.0, 4.0) for _ in range(m)]
        x0 = [rng.uniform(-25, 25), rng.uniform(-25, 25), rng.uniform(-5, 30)]
        r = project(x0, rows, b, (0.0, 0.0, g), rng.uniform(5.0, 20.0))
    out["results"].append([list(r.x), list(r.active), list(r.multipliers), r.feasible, r.iterations, r.ball_scaled])
print(json.dumps(out))
"""


def _fly(disable_jit: bool, script: str = FLIGHT) -> dict:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1" if disable_jit else "0")
    proc = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


def _worst(rows_a, rows_b) -> float:
    """The largest difference between two runs' rows, value by value: absolute, or relative
    where a value exceeds 1 (both runs must have the same shape)."""
    worst = 0.0
    for a, b in zip(rows_a, rows_b, strict=True):
        for x, y in zip(a, b, strict=True):
            worst = max(worst, abs(x - y) / max(1.0, abs(y)))
    return worst


def test_compiled_kernels_fly_as_their_interpreted_source():
    """The px4-sih inner loop, the rigid plant and RK4 compiled vs interpreted: every period's
    state, rotor commands, integrators and commanded torque within 1e-12 (absolute, or relative
    where a value exceeds 1), over 8 s of saturating attitude, rate and disarm commands."""
    jit, interp = _fly(False), _fly(True)
    assert jit["compiled"] and not interp["compiled"]
    assert len(jit["periods"]) == len(interp["periods"]) == 800
    worst = _worst(jit["periods"] + [jit["rk4"]], interp["periods"] + [interp["rk4"]])
    assert worst <= 1e-12, worst
    # the flight went where the branches are: saturated rotors, then spun down
    us = [p[13:17] for p in interp["periods"]]
    assert any(max(u) > 0.99 for u in us) and any(min(u) < 0.01 for u in us)
    assert max(us[-1]) < 0.2


def test_compiled_law_steps_as_its_interpreted_source():
    """The outer law's compiled steps (the offset-free law's observer, lag filter, setpoint
    history and dead-time prediction; the presaturation, the zone rows of sphere, cylinder,
    convex and notched polygon prisms and the one_step mode; the shortcuts; the one-call steps)
    against the same source interpreted: 3,000 steps of the offset-free default (with three
    other aircraft coming and going) and of the paper's law (one_step and barrier zones) give
    the same attitude, thrust, command, clearance and active sets to 1e-12."""
    jit, interp = _fly(False, LAW), _fly(True, LAW)
    assert jit["compiled"] and not interp["compiled"]
    worst = _worst(jit["outputs"], interp["outputs"])
    assert worst <= 1e-12, worst
    # the steps went through every stage: free, one zone row, several constraints
    active = [o[-1] for o in interp["outputs"]]
    assert 0 in active and 1 in active and max(active) >= 2


def test_compiled_projection_solves_as_its_interpreted_source():
    """The exact projection's compiled loops (the 3-variable dual method with the ball's cuts and
    the lazy cone, the n-variable one with its Gram solve, the exact ball search, the polish
    onto the sphere) against the same source interpreted: 600 seeded problems of every shape
    the law poses give the same points to 1e-12, the same active sets and multipliers, the same
    feasibility and iteration counts; the problems reach every ending (feasible, contradicting
    rows, the ball by search and by vertical priority)."""
    jit, interp = _fly(False, QP), _fly(True, QP)
    assert jit["compiled"] and not interp["compiled"]
    for a, b in zip(jit["results"], interp["results"], strict=True):
        assert a[1] == b[1] and a[3:] == b[3:], (a, b)
    worst = _worst([r[0] + r[2] for r in jit["results"]], [r[0] + r[2] for r in interp["results"]])
    assert worst <= 1e-12, worst
    res = interp["results"]
    assert any(not r[3] for r in res) and any(r[3] for r in res)  # infeasible and feasible
    assert any(r[5] for r in res)  # the ball by vertical priority or a polyhedron off the ball
    assert any(len(r[1]) >= 3 for r in res)  # several rows active at once


#: the EKF2 error model (sitl.ekf2_model) on 12,000 inner steps of random attitudes, armed and
#: disarmed: the wire's estimate and the error state every 5th step
EKF2 = r"""
import json
import numpy as np
from offboard.jit import compiled
from sitl.dynamics.base import PlantState
from sitl.ekf2_model import Ekf2Estimator, Ekf2Params

rng = np.random.default_rng(11)
est = Ekf2Estimator(Ekf2Params(), 0.0025, 3)
z = (0.0, 0.0, 0.0)
est.reset(PlantState(0.0, z, z, (1.0, 0.0, 0.0, 0.0), z, z, True))
out = {"compiled": compiled(), "steps": []}
for k in range(12000):
    est.set_armed(300 <= k < 11000)
    q = rng.standard_normal(4)
    q = tuple(float(x) for x in q / np.linalg.norm(q))
    p, v = tuple(float(x) for x in rng.standard_normal(3)), tuple(float(x) for x in rng.standard_normal(3))
    est.push(PlantState((k + 1) * 0.0025, p, v, q, z, z, False))
    if k % 5 == 0:
        w = est.estimate()
        e = est.errors_enu
        out["steps"].append([*w.p_enu_m, *w.v_enu_m_s, *w.q_enu_flu, *e[0], *e[1], *e[2]])
print(json.dumps(out))
"""


def test_compiled_ekf2_model_estimates_as_its_interpreted_source():
    """The EKF2 error model's compiled push (propagation, output predictor, GPS and barometer
    fusion, its draws taken across four blocks of normals) against the same source
    interpreted: the wire's position, velocity and attitude and the error state agree to 1e-12
    over 12,000 inner steps of random attitudes, disarmed, armed and disarmed again; the errors
    are the model's decimetres, not zero."""
    jit, interp = _fly(False, EKF2), _fly(True, EKF2)
    assert jit["compiled"] and not interp["compiled"]
    worst = _worst(jit["steps"], interp["steps"])
    assert worst <= 1e-12, worst
    assert max(abs(s[10]) for s in interp["steps"]) > 0.01  # the position error is not zero


def test_kernels_are_compiled_in_flight():
    """The SITL's hot path runs compiled: after a first call the kernels are numba dispatchers
    (not the interpreted source), unless NUMBA_DISABLE_JIT is set."""
    if os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        pytest.skip("NUMBA_DISABLE_JIT is set")
    from numba.core.registry import CPUDispatcher

    import sitl.px4_sih as px4_sih
    from sitl.dynamics import rigid

    assert px4_sih.allocate_quad_x(0.5, 0.0, 0.0, 0.0) == (0.5, 0.5, 0.5, 0.5)
    for fn in (px4_sih.px4_inner_step_kernel, px4_sih.allocate_quad_x, rigid.rk4_kernel):
        assert isinstance(fn, CPUDispatcher), fn


def test_sitl_bench_plant_cost_reports_wall_and_cpu_per_period():
    """`sitl bench`'s plant cost: median <= p99 wall microseconds per period and the CPU per
    period, all positive and of a plausible size for a 10 ms period run in lockstep (the plant
    runs faster than real time: under 10,000 us). Evidence: the process clock against the wall
    clock of the same loop (CPU time cannot exceed the wall time by more than the noise)."""
    from sitl.bench import plant_cost_us

    med, p99, cpu = plant_cost_us("rigid", 1000, None, None, "px4-sih")
    assert 0.0 < med <= p99 < 10_000.0
    assert 0.0 < cpu < 10_000.0
    assert cpu < 3.0 * p99


def _signatures() -> dict[str, int]:
    from offboard.jit import _PENDING

    return {
        k.__name__: len(getattr(k._compiled, "signatures", ())) for k in _PENDING if k._compiled is not None
    }


def test_flights_compile_nothing_after_the_warm_up():
    """After `warm_up()` (what the daemon and the SITL run as they start), flights compile no
    new kernel specialisation: a compilation in the control loop is a stall of seconds (after an
    install) or ~1 s (from the cache), a telemetry-loss failsafe in a real-time flight. Evidence:
    numba's own record of the signatures each kernel was compiled for, before and after flying
    the default mission (px4-sih on JSBSim, zones), the head-on mission on the rigid plant and
    the paper's profile, in this process."""
    if os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        pytest.skip("NUMBA_DISABLE_JIT is set")
    import offboard.control.interface  # noqa: F401 (registers the law's warm-up)
    import sitl.inner_loop  # (registers the plant's warm-up)
    import sitl.telemetry_kernels  # noqa: F401 (registers the state streams' warm-up)
    from offboard.evaluation.sim import run_sim
    from offboard.evaluation.sim_config import SimConfig
    from offboard.jit import warm_up

    warm_up()
    before = _signatures()
    entries = ("predict_kernel", "demand_kernel", "remember_kernel", "constrain_kernel")
    entries += ("px4_inner_step_kernel", "rk4_kernel", "polygon_sdf2_kernel", "smooth_yield")
    entries += ("_p3_kernel", "_pn_kernel", "_bs_scale", "_polish_kernel", "slack_rows_kernel")
    entries += ("update_kernel", "outer_step_kernel", "attitude_from_thrust", "ekf2_push_kernel")
    # (traffic_rows_kernel compiles the traffic prediction, offset and rows it calls inside it)
    entries += ("traffic_rows_kernel", "rotor_rigid_steps_kernel", "clamp_kernel", "body_loads_kernel")
    entries += ("gyro_kernel", "rigid_step_kernel", "rotor_actuate_kernel", "state_frames_kernel")
    assert all(before.get(name, 0) >= 1 for name in entries), before
    for cfg in (
        SimConfig(mission="default", duration_s=8.0),
        SimConfig(mission="head_on", dynamics="rigid", duration_s=6.0),
        SimConfig(mission="default", profile="paper", duration_s=6.0),
    ):
        run_sim(cfg)
    assert _signatures() == before


SPLIT = r"""
import offboard.control.qp
from offboard import jit
p = jit._start_split()
print("split" if p is not None else "none")
if p is not None:
    p.kill()
    p.wait()
"""


def test_a_first_run_compiles_the_projection_in_a_second_process(tmp_path):
    """With an empty numba cache (a first run after an install) `warm_up` starts a second process
    for the projection's kernels; not in that second process itself (no chain of them), and not
    once they are cached (here: the project's own cache, which `offboard compile` filled)."""
    if os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        pytest.skip("NUMBA_DISABLE_JIT is set")

    def run(**env: str) -> str:
        proc = subprocess.run(
            [sys.executable, "-c", SPLIT],
            env=dict(os.environ, **env),
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        return proc.stdout.strip()

    assert run(NUMBA_CACHE_DIR=str(tmp_path)) == "split"
    assert run(NUMBA_CACHE_DIR=str(tmp_path), OFFBOARD_JIT_SPLIT_CHILD="1") == "none"
    import offboard.control.qp  # noqa: F401 (the kernels whose cache entries are checked)
    from offboard.jit import warm_up

    warm_up()  # the project's cache holds the projection's kernels now
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    proc = subprocess.run([sys.executable, "-c", SPLIT], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "none", proc.stderr[-2000:]
