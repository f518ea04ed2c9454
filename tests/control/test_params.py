"""Tests of the parameter presets and loaders (offboard.control.params).

Evidence: the paper's section 5 values for the paper preset; exact error messages.
"""

from __future__ import annotations

import pytest

from offboard.control.params import (
    DEFAULT,
    PAPER,
    ControllerParams,
    load_params,
    paper_zones,
)
from offboard.errors import ConfigError


def test_paper_preset_values():
    """The paper preset has h = 0.1 s, rho = 1.1 s, 0.2 N m torque limits, the one-step zones,
    and its two zones are the paper's centres with D = 5 m."""
    assert PAPER.position.h_s == 0.1
    assert PAPER.attitude.rho_s == 1.1
    assert PAPER.attitude.torque_max_nm == (0.2, 0.2, 0.2)
    assert PAPER.position.zone_mode == "one_step"
    zones = paper_zones()
    assert [z.center_enu_m for z in zones] == [(0.9, 253.0, 75.0), (-1.0, 75.0, 23.0)]
    assert [z.radius_m for z in zones] == [5.0, 5.0]


def test_default_preset_values():
    """The measured default is the offset-free, lag-aware law (lag, delay, observer and drag
    estimate on) with the exponential barrier; the inner horizon stays rho = 0.2 s."""
    pos = DEFAULT.position
    assert DEFAULT.attitude.rho_s == 0.2
    assert pos.zone_mode == "barrier"
    assert pos.lag_tau_s > 0 and pos.delay_s > 0 and pos.observer_bandwidth_rad_s > 0
    assert pos.drag_adapt > 0


def test_paper_preset_is_the_paper_law():
    """The paper preset keeps the paper's law exactly: h = 0.1 s, one-step zones, and none of
    the offset-free additions (so Table 1 and Figures 2-4 stay reproducible)."""
    pos = PAPER.position
    assert (pos.h_s, pos.zone_mode, PAPER.attitude.rho_s) == (0.1, "one_step", 1.1)
    assert (
        pos.lag_tau_s,
        pos.delay_s,
        pos.observer_bandwidth_rad_s,
        pos.drag_per_s,
        pos.barrier_braking_m_s2,
    ) == (0.0, 0.0, 0.0, 0.0, 0.0)


def test_from_dict_overrides_preset():
    """A [position] table overrides only the keys it names, on top of the chosen preset."""
    p = ControllerParams.from_dict({"preset": "paper", "position": {"h_s": 0.5}})
    assert p.position.h_s == 0.5
    assert p.position.zone_mode == "one_step"
    assert p.attitude == PAPER.attitude


def test_from_dict_unknown_top_level_key():
    """An unknown top-level key is a ConfigError naming it."""
    with pytest.raises(ConfigError) as info:
        ControllerParams.from_dict({"postion": {}})
    assert str(info.value) == "postion: unknown key (known keys: preset, position, attitude)"


def test_from_dict_unknown_nested_key():
    """An unknown key in [position] names the dotted key and lists the known ones."""
    with pytest.raises(ConfigError) as info:
        ControllerParams.from_dict({"position": {"h": 0.5}})
    assert info.value.field == "position.h"
    assert "h_s" in info.value.fix


def test_from_dict_invalid_value_names_dotted_field():
    """A negative h in the table is a ConfigError for `position.h_s`."""
    with pytest.raises(ConfigError) as info:
        ControllerParams.from_dict({"position": {"h_s": -1.0}})
    assert info.value.field == "position.h_s"


def test_unknown_preset():
    """An unknown preset name lists the presets."""
    with pytest.raises(ConfigError) as info:
        ControllerParams.from_dict({"preset": "fast"})
    assert str(info.value) == "preset: 'fast' is not a preset (use one of: default, idealised, paper)"


def test_load_params_toml(tmp_path):
    """A TOML file with a preset and overrides loads; a bad key in it names the key."""
    good = tmp_path / "ctl.toml"
    good.write_text('preset = "default"\n[attitude]\nrho_s = 0.25\n[position]\ntilt_max_deg = 35.0\n')
    p = load_params(str(good))
    assert p.attitude.rho_s == 0.25 and p.position.tilt_max_deg == 35.0
    bad = tmp_path / "bad.toml"
    bad.write_text("[attitude]\nrho = 0.25\n")
    with pytest.raises(ConfigError) as info:
        load_params(str(bad))
    assert info.value.field == "attitude.rho"


def test_load_params_missing_file(tmp_path):
    """A missing file is a ConfigError naming the path."""
    path = str(tmp_path / "nope.toml")
    with pytest.raises(ConfigError) as info:
        load_params(path)
    assert info.value.field == path
