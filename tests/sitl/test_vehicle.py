"""Vehicle model defaults and the TOML model file loader."""

from __future__ import annotations

import pytest

from offboard.errors import ConfigError
from offboard.frames import GRAVITY_M_S2
from sitl.vehicle import VehicleModel, load_vehicle_model


def test_defaults_are_the_papers_quadrotor():
    """Defaults: m 1.5 kg, J diag(0.029, 0.029, 0.055), torque box 0.2 N m, hover 0.5 ->
    maximum collective thrust 2 m g (analytic)."""
    m = VehicleModel()
    assert (m.mass_kg, m.inertia_kg_m2, m.torque_max_nm, m.hover_thrust, m.motor_tau_s) == (
        1.5,
        (0.029, 0.029, 0.055),
        (0.2, 0.2, 0.2),
        0.5,
        0.0,
    )
    assert m.thrust_max_n == pytest.approx(2 * 1.5 * GRAVITY_M_S2)
    assert m.thrust_n_from_norm(0.5) == pytest.approx(1.5 * GRAVITY_M_S2)


def test_model_file_overrides(tmp_path):
    """A TOML file overrides only the keys it gives."""
    f = tmp_path / "m.toml"
    f.write_text("mass_kg = 2.0\ninertia_kg_m2 = [0.03, 0.03, 0.06]\nmotor_tau_s = 0.03\n")
    m = load_vehicle_model(f)
    assert (m.mass_kg, m.inertia_kg_m2, m.motor_tau_s, m.hover_thrust) == (2.0, (0.03, 0.03, 0.06), 0.03, 0.5)


def test_unknown_key_rejected(tmp_path):
    """Unknown keys are rejected with the key and the list of known keys."""
    f = tmp_path / "m.toml"
    f.write_text("mass = 2.0\n")
    with pytest.raises(ConfigError) as e:
        load_vehicle_model(f)
    assert str(e.value) == (
        f"{f}: mass: unknown key (known keys: angular_damping_nm_per_rad_s, arm_length_m, "
        "drag_n_per_m_s, gear_height_m, hover_thrust, inertia_kg_m2, "
        "mass_kg, motor_tau_s, rotor_thrust_max_n, rotor_yaw_torque_max_nm, torque_max_nm)"
    )


@pytest.mark.parametrize(
    "text,msg",
    [
        (
            "hover_thrust = 1.2\n",
            "hover_thrust: must be in (0, 1), got 1.2 (0.5 means the maximum thrust is twice the weight)",
        ),
        (
            "inertia_kg_m2 = [0.03, 0.03]\n",
            "inertia_kg_m2: must be a list of 3 positive numbers, got [0.03, 0.03] (e.g. [0.029, 0.029, 0.055])",
        ),
        ("mass_kg = -1\n", "mass_kg: must be a positive number, got -1"),
    ],
)
def test_bad_values_rejected_with_fix(tmp_path, text, msg):
    """Bad values name the field, the problem and the fix."""
    f = tmp_path / "m.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_vehicle_model(f)
    assert str(e.value) == msg
