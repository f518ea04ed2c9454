"""JSBSim backend: the shipped quadrotor aircraft on a non-rotating spherical planet.

Facts this relies on (docs/DESIGN.md section 5): JSBSim's default Earth is WGS84, rotating, with J2
gravity; we load a planet with rotation 0, J2 0, a sphere of Earth's radius and GM chosen so that
g = 9.80665 m/s^2 at the ground, and spherical gravity (`simulation/gravity-model` 0): locally
a flat, non-rotating world (curvature error < 1 mm within 100 m). JSBSim applies inputs one step
late (propagation uses the previous accelerations); each step therefore first runs once with
integration suspended, which recomputes the accelerations with the new inputs, then integrates.
JSBSIM_DEBUG=0 is set before construction so that JSBSim prints nothing.

Mass, inertia and feet are written from the `VehicleModel` into a private copy of the aircraft
XML, so a model file changes both backends alike. Local position: north/east from the start point,
up = height above ground of the CG minus the landed rest height (so z = 0 when landed).
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
from importlib import resources
from pathlib import Path
from typing import Any

from offboard.frames import GRAVITY_M_S2, Vec3, euler_zyx_to_quat, quat_to_euler_zyx
from sitl.dynamics.base import PlantState
from sitl.vehicle import VehicleModel

FT = 0.3048
N_TO_LBF = 0.2248089431
EARTH_RADIUS_M = 6378137.0
#: JSBSim FGPropagate integrator id eRectEuler. The multi-step Adams-Bashforth defaults
#: (AB2..AB4) overshoot at every input change (AB4 puts 55/24 of a new torque into the first
#: step), which destabilises a 300 Hz attitude loop whose torque changes every step; rectangular
#: Euler with the accelerations recomputed for the new inputs is exact for the rates under a
#: held input. Its position update uses the velocity at the start of the step, so the reported
#: position adds dt/2 (v_n - v_0): exactly the trapezoidal integral of JSBSim's own velocity
#: sequence (a telescoping sum), which halves the error against RK4 at no cost (one `run()` is
#: ~7.6 us here, so sub-stepping would double the plant's cost).
_RECT_EULER = 1
SUBSTEPS = 1
_INPUTS = (
    "thrust-n",
    "torque-x-frd-nm",
    "torque-y-frd-nm",
    "torque-z-frd-nm",
    "force-n-ned-n",
    "force-e-ned-n",
    "force-d-ned-n",
)
_OUTPUTS = (
    "position/from-start-neu-n-ft",
    "position/from-start-neu-e-ft",
    "position/h-agl-ft",
    "velocities/v-north-fps",
    "velocities/v-east-fps",
    "velocities/v-down-fps",
    "attitude/phi-rad",
    "attitude/theta-rad",
    "attitude/psi-rad",
    "velocities/p-rad_sec",
    "velocities/q-rad_sec",
    "velocities/r-rad_sec",
    "forces/fbz-gear-lbs",
)
_FOOT_SPRING_N_M = 500.0
_FOOT_DAMPING_N_S_M = 30.0
_FOOT_OFFSET_M = 0.15


def _contacts_xml(model: VehicleModel) -> str:
    out = []
    for name, x, y in (("FR", -1, 1), ("FL", -1, -1), ("BR", 1, 1), ("BL", 1, -1)):
        out.append(
            f'    <contact type="STRUCTURE" name="FOOT_{name}">\n'
            f'      <location unit="M"> <x> {x * _FOOT_OFFSET_M} </x> <y> {y * _FOOT_OFFSET_M} </y>'
            f" <z> {-model.gear_height_m} </z> </location>\n"
            f"      <static_friction> 1.0 </static_friction>\n"
            f"      <dynamic_friction> 0.8 </dynamic_friction>\n"
            f'      <spring_coeff unit="N/M"> {_FOOT_SPRING_N_M} </spring_coeff>\n'
            f'      <damping_coeff unit="N/M/SEC"> {_FOOT_DAMPING_N_S_M} </damping_coeff>\n'
            f"    </contact>"
        )
    return "\n".join(out)


def aircraft_xml(model: VehicleModel) -> str:
    """The shipped quadrotor XML with this model's mass, inertia and feet filled in."""
    text = resources.files("sitl.dynamics").joinpath("aircraft/quadrotor/quadrotor.xml").read_text()
    jx, jy, jz = model.inertia_kg_m2
    return (
        text.replace("@IXX@", repr(jx))
        .replace("@IYY@", repr(jy))
        .replace("@IZZ@", repr(jz))
        .replace("@MASS@", repr(model.mass_kg))
        .replace("@CONTACTS@", _contacts_xml(model))
    )


def _planet_xml() -> str:
    r_ft = EARTH_RADIUS_M / FT
    gm = GRAVITY_M_S2 * EARTH_RADIUS_M**2 / FT**3
    return (
        f'<planet name="flat non-rotating">'
        f'<semimajor_axis unit="FT">{r_ft!r}</semimajor_axis>'
        f'<semiminor_axis unit="FT">{r_ft!r}</semiminor_axis>'
        f'<rotation_rate unit="RAD/SEC">0</rotation_rate><J2>0</J2>'
        f'<GM unit="FT3/SEC2">{gm!r}</GM></planet>'
    )


class JsbsimDynamics:
    name = "jsbsim"

    def __init__(self, model: VehicleModel, dt_s: float) -> None:
        os.environ["JSBSIM_DEBUG"] = "0"
        import jsbsim  # lazy: ~0.1 s to import, paid only when a JSBSim plant is built (not by `sitl --help`)

        self.model = model
        self.dt_s = float(dt_s)
        self._root = Path(tempfile.mkdtemp(prefix="sitl-jsbsim-"))
        acdir = self._root / "aircraft" / "quadrotor"
        acdir.mkdir(parents=True)
        (acdir / "quadrotor.xml").write_text(aircraft_xml(model))
        planet = self._root / "planet.xml"
        planet.write_text(_planet_xml())
        fdm = jsbsim.FGFDMExec(str(self._root))
        fdm.set_debug_level(0)
        fdm.disable_output()
        if not fdm.load_model("quadrotor"):
            raise RuntimeError("JSBSim could not load the quadrotor model")
        if not fdm.load_planet(str(planet), False):
            raise RuntimeError("JSBSim could not load the flat planet")
        fdm["simulation/gravity-model"] = 0
        fdm.set_dt(self.dt_s / SUBSTEPS)
        self._fdm = fdm
        # landed rest height: CG above ground minus the static compression of the four feet
        self._rest_m = model.gear_height_m - model.mass_kg * GRAVITY_M_S2 / (4.0 * _FOOT_SPRING_N_M)
        pm = fdm.get_property_manager()

        def node(name: str) -> Any:
            n = pm.get_node(name)
            if n is None:
                raise RuntimeError(f"JSBSim has no property {name!r} (quadrotor model not loaded?)")
            return n

        self._in = tuple(node("fcs/" + n).set_double_value for n in _INPUTS)
        self._out = tuple(node(n).get_double_value for n in _OUTPUTS)
        self._last_in: list[float | None] = [None] * len(_INPUTS)
        self._h_agl = node("position/h-agl-ft").get_double_value
        self._near_ground_m = model.gear_height_m + 0.05
        self.reset()

    def _set_integrators(self) -> None:
        f = self._fdm
        for kind in (
            "rate/rotational",
            "rate/translational",
            "position/rotational",
            "position/translational",
        ):
            f["simulation/integrator/" + kind] = _RECT_EULER

    def reset(self, p_enu_m: Vec3 = (0.0, 0.0, 0.0), yaw_enu_rad: float = 0.0) -> None:
        """At rest at `p_enu_m`; above the ground the vehicle starts at hover thrust."""
        self._initialise(p_enu_m, None, (0.0, 0.0, float(yaw_enu_rad)), (0.0, 0.0, 0.0))

    def set_state(self, p_enu_m: Vec3, v_enu_m_s: Vec3, q_enu_flu, omega_flu_rad_s: Vec3) -> None:
        """Re-initialise JSBSim in this state (ENU position/velocity, attitude, FLU rates)."""
        self._initialise(p_enu_m, v_enu_m_s, quat_to_euler_zyx(q_enu_flu), omega_flu_rad_s)

    def _initialise(self, p_enu_m, v_enu_m_s, euler_enu_flu, omega_flu) -> None:
        f = self._fdm
        self._origin_en = (float(p_enu_m[0]), float(p_enu_m[1]))
        z0 = max(float(p_enu_m[2]), 0.0)
        f["ic/lat-geod-deg"] = 0.0
        f["ic/long-gc-deg"] = 0.0
        f["ic/terrain-elevation-ft"] = 0.0
        f["ic/h-agl-ft"] = (z0 + self._rest_m) / FT
        roll, pitch, yaw = euler_enu_flu
        if v_enu_m_s is None:  # at rest (the order of the original reset, kept bit-for-bit)
            f["ic/u-fps"] = 0.0
            f["ic/v-fps"] = 0.0
            f["ic/w-fps"] = 0.0
        f["ic/p-rad_sec"] = float(omega_flu[0])
        f["ic/q-rad_sec"] = -float(omega_flu[1])
        f["ic/r-rad_sec"] = -float(omega_flu[2])
        f["ic/phi-rad"] = float(roll)
        f["ic/theta-rad"] = -float(pitch)
        f["ic/psi-true-rad"] = (0.5 * math.pi - float(yaw)) % (2.0 * math.pi)
        if v_enu_m_s is not None:  # local-frame velocity, after the attitude
            f["ic/vn-fps"] = float(v_enu_m_s[1]) / FT
            f["ic/ve-fps"] = float(v_enu_m_s[0]) / FT
            f["ic/vd-fps"] = -float(v_enu_m_s[2]) / FT
        for name in (
            "thrust-n",
            "torque-x-frd-nm",
            "torque-y-frd-nm",
            "torque-z-frd-nm",
            "force-n-ned-n",
            "force-e-ned-n",
            "force-d-ned-n",
        ):
            f["fcs/" + name] = 0.0
        f.reset_to_initial_conditions(0)
        f.set_dt(self.dt_s / SUBSTEPS)
        f["fcs/thrust-n"] = self.model.mass_kg * GRAVITY_M_S2 if z0 > 0.0 else 0.0
        self._set_integrators()
        if not f.run_ic():
            raise RuntimeError("JSBSim run_ic failed")
        self.t_s = 0.0
        self._last_in = [None] * len(_INPUTS)
        self._start_ne_ft = (f["position/from-start-neu-n-ft"], f["position/from-start-neu-e-ft"])
        self._v0_ned_fps = (
            f["velocities/v-north-fps"],
            f["velocities/v-east-fps"],
            f["velocities/v-down-fps"],
        )
        self._h_agl_m = f["position/h-agl-ft"] * FT

    def step(
        self,
        thrust_n: float,
        tx: float,
        ty: float,
        tz: float,
        dt_s: float,
        fx: float = 0.0,
        fy: float = 0.0,
        fz: float = 0.0,
    ) -> None:
        f = self._fdm
        if dt_s != self.dt_s:
            self.dt_s = dt_s
            f.set_dt(dt_s / SUBSTEPS)
        # inputs (FRD torque, NED force) set only when they changed; unrolled (400 Hz hot path)
        last, put = self._last_in, self._in
        if thrust_n != last[0]:
            put[0](thrust_n)
            last[0] = thrust_n
        if tx != last[1]:
            put[1](tx)
            last[1] = tx
        v = -ty
        if v != last[2]:
            put[2](v)
            last[2] = v
        v = -tz
        if v != last[3]:
            put[3](v)
            last[3] = v
        if fy != last[4]:
            put[4](fy)
            last[4] = fy
        if fx != last[5]:
            put[5](fx)
            last[5] = fx
        v = -fz
        if v != last[6]:
            put[6](v)
            last[6] = v
        # recompute the accelerations with these inputs, then integrate (no one-step lag).
        # Not while a foot is within 5 cm of the ground: a run with integration suspended makes
        # JSBSim's contact forces inject energy (measured: a 0.5 m drop bounces to 1.7 m), so
        # on and near the ground the inputs act one step (3.3 ms) late.
        if self._h_agl_m > self._near_ground_m:
            f.suspend_integration()
            f.run()
            f.resume_integration()
        for _ in range(SUBSTEPS):
            f.run()
        self._h_agl_m = self._h_agl() * FT
        self.t_s += dt_s

    def state(self) -> PlantState:
        g = self._out  # the getters called directly (a comprehension is a call more per state)
        n_ft, e_ft, h_ft, vn, ve, vd = g[0](), g[1](), g[2](), g[3](), g[4](), g[5]()
        phi, theta, psi, p, q, r, fz_gear_lbf = g[6](), g[7](), g[8](), g[9](), g[10](), g[11](), g[12]()
        half = 0.5 * self.dt_s
        v0 = self._v0_ned_fps
        n = (n_ft - self._start_ne_ft[0] + half * (vn - v0[0])) * FT
        e = (e_ft - self._start_ne_ft[1] + half * (ve - v0[1])) * FT
        u = (h_ft - half * (vd - v0[2])) * FT - self._rest_m
        # ENU/FLU Euler of a NED/FRD attitude: R_enu_flu = Rz(pi/2 - psi) Ry(-theta) Rx(phi)
        yaw = 0.5 * math.pi - psi
        if yaw <= -math.pi:
            yaw += 2.0 * math.pi
        eul = (phi, -theta, yaw)
        qe = euler_zyx_to_quat(phi, -theta, yaw)
        on_ground = fz_gear_lbf < -1e-3  # any foot pushing up (STRUCTURE contacts have no WOW)
        return PlantState(
            self.t_s,
            (self._origin_en[0] + e, self._origin_en[1] + n, u),
            (ve * FT, vn * FT, -vd * FT),
            qe,
            eul,
            (p, -q, -r),
            on_ground,
        )

    def close(self) -> None:
        shutil.rmtree(self._root, ignore_errors=True)

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()
