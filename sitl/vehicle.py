"""The simulated airframe: mass, inertia, thrust and torque limits, motor lag.

Defaults are the paper's quadrotor (section 5): m = 1.5 kg, J = diag(0.029, 0.029, 0.055) kg m^2,
|tau_i| <= 0.2 N m. Hover thrust (PX4 MPC_THR_HOVER) is 0.5, so the maximum collective thrust is
2 m g: normalized thrust t maps to f_T = t * m * g / t_hover. The motor lag is a first-order lag
on collective thrust and torques (time constant `motor_tau_s`, 0 = none, the default, as the paper).

A model file is TOML with any of these keys at top level (unknown keys are rejected):

    mass_kg = 1.5
    inertia_kg_m2 = [0.029, 0.029, 0.055]   # diagonal, body FLU
    hover_thrust = 0.5                      # normalized thrust that hovers (0 < t < 1)
    torque_max_nm = [0.2, 0.2, 0.2]         # symmetric torque box, body FLU
    motor_tau_s = 0.0                       # first-order motor lag; 0 disables
    gear_height_m = 0.1                     # CG height above the feet when landed (JSBSim contact)
    drag_n_per_m_s = 0.0                    # first-order drag D = -k (v - wind), world frame (PX4 SIH_KDV)
    angular_damping_nm_per_rad_s = 0.0      # body damping torque -k omega (PX4 SIH_KDW)
    rotor_thrust_max_n = 0.0                # > 0: quad-X rotor model, thrust per rotor at command 1 (SIH_T_MAX)
    arm_length_m = 0.2                      # rotor model: roll/pitch moment arm (SIH_L_ROLL = SIH_L_PITCH)
    rotor_yaw_torque_max_nm = 0.1           # rotor model: reaction torque per rotor at command 1 (SIH_Q_MAX)

With the rotor model (`rotor_thrust_max_n` > 0) the four rotor commands u_i in [0, 1] come from
PX4's quad-X allocation of the normalized thrust and torque commands (sitl.px4_sih); the rotors
give f_T = T_max sum u_i, roll/pitch torque L T_max (+-u_i) and yaw Q_max (+-u_i), as PX4's SIH
does. `hover_thrust` is then only the autopilot's belief (MPC_THR_HOVER); the physical hover is
m g / (4 T_max). The torques are limited by the rotors; `torque_max_nm` is then what a torque-based
inner law (the predictive one) is told it has: the px4-sih profile sets it to the torque at
normalized command 1, `rotor_torque_per_unit_nm` (4 L T_max / sqrt(2) roll/pitch, 4 Q_max yaw).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

from offboard.errors import ConfigError
from offboard.frames import GRAVITY_M_S2, Vec3


@dataclass(frozen=True, slots=True)
class VehicleModel:
    mass_kg: float = 1.5
    inertia_kg_m2: Vec3 = (0.029, 0.029, 0.055)
    hover_thrust: float = 0.5
    torque_max_nm: Vec3 = (0.2, 0.2, 0.2)
    motor_tau_s: float = 0.0
    gear_height_m: float = 0.1
    drag_n_per_m_s: float = 0.0
    angular_damping_nm_per_rad_s: float = 0.0
    rotor_thrust_max_n: float = 0.0
    arm_length_m: float = 0.2
    rotor_yaw_torque_max_nm: float = 0.1

    def __post_init__(self) -> None:
        _positive("mass_kg", self.mass_kg)
        _vec3_positive("inertia_kg_m2", self.inertia_kg_m2)
        _vec3_positive("torque_max_nm", self.torque_max_nm)
        if not (isinstance(self.hover_thrust, (int, float)) and 0.0 < self.hover_thrust < 1.0):
            raise ConfigError(
                "hover_thrust",
                f"must be in (0, 1), got {self.hover_thrust!r}",
                "0.5 means the maximum thrust is twice the weight",
            )
        if not (isinstance(self.motor_tau_s, (int, float)) and 0.0 <= self.motor_tau_s < 1.0):
            raise ConfigError(
                "motor_tau_s",
                f"must be in [0, 1) s, got {self.motor_tau_s!r}",
                "use 0 for no motor lag, ~0.02-0.05 s for real motors",
            )
        _positive("gear_height_m", self.gear_height_m)
        _non_negative("drag_n_per_m_s", self.drag_n_per_m_s, "PX4 SIH uses 1.0 N/(m/s); 0 disables")
        _non_negative(
            "angular_damping_nm_per_rad_s",
            self.angular_damping_nm_per_rad_s,
            "PX4 SIH uses 0.025 N m/(rad/s); 0 disables",
        )
        _non_negative(
            "rotor_thrust_max_n",
            self.rotor_thrust_max_n,
            "0 keeps the collective-thrust model; PX4 SIH uses 5 N per rotor",
        )
        _positive("arm_length_m", self.arm_length_m)
        _positive("rotor_yaw_torque_max_nm", self.rotor_yaw_torque_max_nm)

    @property
    def has_rotors(self) -> bool:
        """True for the quad-X rotor model (per-rotor saturation), false for the collective model."""
        return self.rotor_thrust_max_n > 0.0

    @property
    def thrust_max_n(self) -> float:
        """Collective thrust at normalized thrust 1 (4 T_max with rotors, else m g / hover_thrust)."""
        if self.rotor_thrust_max_n > 0.0:
            return 4.0 * self.rotor_thrust_max_n
        return self.mass_kg * GRAVITY_M_S2 / self.hover_thrust

    @property
    def physical_hover_thrust(self) -> float:
        """The normalized thrust that really hovers (equals `hover_thrust` without rotors)."""
        return self.mass_kg * GRAVITY_M_S2 / self.thrust_max_n

    @property
    def rotor_torque_per_unit_nm(self) -> Vec3:
        """Rotor model: body torque (FLU magnitudes) at normalized torque command 1, unsaturated:
        roll/pitch 4 L T_max / sqrt(2) (PX4 normalises the quad-X roll/pitch mix to 1/sqrt(2)),
        yaw 4 Q_max (yaw mix normalised to 1)."""
        rp = 4.0 * self.arm_length_m * self.rotor_thrust_max_n / math.sqrt(2.0)
        return (rp, rp, 4.0 * self.rotor_yaw_torque_max_nm)

    def thrust_n_from_norm(self, thrust_norm: float) -> float:
        return thrust_norm * self.thrust_max_n


def _positive(name: str, value: object) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ConfigError(name, f"must be a positive number, got {value!r}")


def _non_negative(name: str, value: object, hint: str) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value < 0
    ):
        raise ConfigError(name, f"must be a number >= 0, got {value!r}", hint)


def _vec3_positive(name: str, value: object) -> None:
    if not (isinstance(value, (tuple, list)) and len(value) == 3):
        raise ConfigError(
            name, f"must be a list of 3 positive numbers, got {value!r}", "e.g. [0.029, 0.029, 0.055]"
        )
    for v in value:
        _positive(name, v)


_VECTOR_KEYS = {"inertia_kg_m2", "torque_max_nm"}


def load_vehicle_model(path: str | Path) -> VehicleModel:
    """Read a TOML model file; keys not given keep their defaults. Unknown keys are rejected."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(
            "--model", f"file {str(p)!r} not found", "give the path of a TOML model file"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), f"is not valid TOML: {exc}") from None
    known = {f.name for f in fields(VehicleModel)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{p}: {unknown[0]}", "unknown key", f"known keys: {', '.join(sorted(known))}")
    kwargs = {}
    for key, value in data.items():
        if key in _VECTOR_KEYS:
            _vec3_positive(key, value)
            value = tuple(float(v) for v in value)
        kwargs[key] = value
    return VehicleModel(**kwargs)
