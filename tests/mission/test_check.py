"""`offboard check`: every example passes, broken variants fail with the named error and exit 2,
--plot draws a PNG (or says clearly that matplotlib is missing), --export round-trips."""

from __future__ import annotations

import builtins
from pathlib import Path

import pytest

from offboard.cli import main
from offboard.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "examples" / "missions").glob("*.toml"))
PLAN = Path(__file__).parent / "data" / "survey_site.plan"


@pytest.mark.parametrize("path", EXAMPLES + [PLAN], ids=lambda p: p.name)
def test_every_example_passes(path, capsys):
    """Each bundled example (and the hand-written plan) is valid: exit 0, the summary ends with OK."""
    assert main(["check", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[-1] == "OK"
    assert out.startswith(f"mission '{path.stem}' ({path}): ")


def test_default_summary_lines(capsys):
    """The default mission's summary reports its legs, both detours and every zone's clearance
    (>= the 1 m margin)."""
    assert main(["check", str(ROOT / "examples/missions/default.toml")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "  legs: 4 between 5 waypoints (8 straight segments after routing)" in lines
    assert "  detours: 2" in lines
    assert any(line.startswith("    leg 0 -> 1 around 'tower': 2 point(s) inserted, +") for line in lines)
    assert any(line.startswith("    leg 2 -> 3 around 'balloon': 2 point(s) inserted, +") for line in lines)
    clearances = [line for line in lines if line.startswith("    '")]
    assert [c.split("'")[1] for c in clearances] == ["tower", "balloon", "building"]
    assert all(float(c.rsplit(": ", 1)[1].split(" m")[0]) >= 1.0 for c in clearances)


def test_paper_summary_warns_that_routing_is_off(capsys):
    """paper.toml passes but says its reference enters both zones (the controller must keep out)."""
    assert main(["check", "paper"]) == 0
    out = capsys.readouterr().out
    assert "    'obs1' (sphere): -2.08 m  INSIDE" in out
    assert "    'obs2' (sphere): -3.25 m  INSIDE" in out
    assert "  warning: routing is off: the reference passes 3.25 m inside no-fly zone 'obs2'" in out


BROKEN = {
    "unknown_key": (
        'frame = "enu"\n[[waypoints]]\nposition_m = [0.0, 0.0, 5.0]\nyaw = 3\n',
        "waypoints[0].yaw: unknown key (allowed here: hold_s, position_m, speed_m_s, yaw_deg)",
    ),
    "inside_zone": (
        'frame = "enu"\n[[waypoints]]\nposition_m = [0.0, 0.0, 5.0]\n[[waypoints]]\n'
        'position_m = [10.0, 0.0, 5.0]\n[[zones]]\nname = "tower"\nkind = "cylinder"\n'
        "center_m = [10.0, 0.0]\nradius_m = 3.0\nz_range_m = [0.0, 30.0]\n",
        "waypoints[1].position_m: (10.00, 0.00, 5.00) (ENU) is inside no-fly zone 'tower' "
        "(3.00 m deep): move the waypoint out of the zone",
    ),
    "nan": (
        'frame = "enu"\n[[waypoints]]\nposition_m = [0.0, nan, 5.0]\n',
        "waypoints[0].position_m[1]: nan is not a finite number (NaN and inf are not allowed)",
    ),
    "empty": ('frame = "enu"\n', "empty mission: give [[waypoints]] (at least one) or a [trajectory]"),
}


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_broken_variant_fails_with_the_named_error(name, tmp_path, capsys):
    """A broken mission exits 2 with exactly one line: the file, the item and the problem."""
    text, message = BROKEN[name]
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    assert main(["check", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.err == f"offboard check: error: {path}: {message}\n"
    assert captured.out == ""


def test_plot_writes_a_png(tmp_path, capsys):
    """--plot out.png writes a PNG file (top and side views)."""
    out = tmp_path / "route.png"
    assert main(["check", "default", "--plot", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"  plot written to {out}" in capsys.readouterr().out


def test_plot_without_matplotlib_is_a_clear_error(tmp_path, capsys, monkeypatch):
    """Without matplotlib, --plot fails with an install hint and exit 2, not a traceback."""
    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError("No module named 'matplotlib'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    assert main(["check", "default", "--plot", str(tmp_path / "x.png")]) == 2
    assert capsys.readouterr().err == (
        "offboard check: error: --plot: matplotlib is not installed "
        "(pip install 'offboard[plot]', or leave out --plot)\n"
    )


def test_export_round_trips_an_imported_plan(tmp_path):
    """--export writes the imported plan as native TOML that loads to the same mission."""
    out = tmp_path / "site.toml"
    assert main(["check", str(PLAN), "--export", str(out)]) == 0
    a, b = load_mission(PLAN), load_mission(out)
    assert b.waypoints == a.waypoints and b.zones == a.zones and b.geofence == a.geofence
    assert b.duration_s == a.duration_s
