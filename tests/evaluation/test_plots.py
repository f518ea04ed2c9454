"""`offboard.evaluation.plots`: the Figure 2-4 panels draw the trace's own numbers and valid PNGs."""

from __future__ import annotations

import struct

import numpy as np
import pytest

pytest.importorskip("matplotlib", reason="plots need the optional matplotlib extra")

from offboard.evaluation.plots import PlotLimits, flight_figure, plot_flight, zone_wireframes
from offboard.evaluation.report import FlightTrace


def _trace():
    t = np.linspace(0.0, 10.0, 101)
    p_ref = np.c_[np.cos(t), np.sin(t), 0.2 * t]
    p = p_ref + 0.01
    tp = np.linspace(0.0, 10.0, 501)
    return FlightTrace(
        t_s=t,
        p_enu_m=p,
        p_ref_enu_m=p_ref,
        clearance_m=np.c_[3.0 - 0.1 * t, 5.0 + 0 * t],
        zone_names=("a", "b"),
        t_plant_s=tp,
        torque_flu_nm=0.1 * np.c_[np.sin(tp), np.cos(tp), 0 * tp],
        euler_rad=0.05 * np.c_[np.sin(tp), np.cos(tp), tp / 10],
        euler_sp_rad=np.zeros((501, 3)),
        thrust_n=np.full(501, 14.7),
    )


def test_sphere_wireframe_lies_on_the_sphere():
    """Analytic: every outline point of a sphere zone is at radius_m from center_m."""
    zone = {"kind": "sphere", "center_m": [0.9, 253.0, 75.0], "radius_m": 5.0}
    pts = np.vstack(zone_wireframes(zone))
    assert np.allclose(np.linalg.norm(pts - [0.9, 253.0, 75.0], axis=1), 5.0, atol=1e-12)


def test_cylinder_wireframe_stays_on_its_side_and_caps():
    """Cylinder outline: horizontal distance = radius, heights within z_range_m."""
    zone = {"kind": "cylinder", "center_m": [1.0, 2.0], "radius_m": 3.0, "z_range_m": [0.0, 10.0]}
    pts = np.vstack(zone_wireframes(zone))
    assert np.allclose(np.hypot(pts[:, 0] - 1.0, pts[:, 1] - 2.0), 3.0, atol=1e-12)
    assert pts[:, 2].min() == 0.0 and pts[:, 2].max() == 10.0


def test_figure_panels_carry_the_trace_data():
    """The 3-D panel holds the reference and the path; the error panel holds |p - p_ref|
    (0.01*sqrt(3) here); the torque panel draws +/- the limit."""
    tr = _trace()
    fig = flight_figure({"predictive": tr}, limits=PlotLimits(torque_limit_nm=0.2))
    try:
        ax3d, ax_err = fig.axes[0], fig.axes[1]
        xs = [np.asarray(line.get_data_3d()[0]) for line in ax3d.lines]
        assert any(np.array_equal(x, tr.p_ref_enu_m[:, 0]) for x in xs)
        assert any(np.array_equal(x, tr.p_enu_m[:, 0]) for x in xs)
        y = ax_err.lines[0].get_ydata()
        assert np.allclose(y, 0.01 * np.sqrt(3.0))
        torque_ax = fig.axes[-1]
        hlines = sorted(
            line.get_ydata()[0]
            for line in torque_ax.lines
            if len(set(line.get_ydata())) == 1 and line.get_xdata()[0] == 0
        )
        assert hlines[0] == -0.2 and hlines[-1] == 0.2
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


def test_plot_flight_writes_a_png_of_the_figure_size(tmp_path):
    """PNG signature and IHDR size = 16 x 12 in at the requested dpi."""
    out = plot_flight(
        _trace(),
        tmp_path / "f.png",
        zones=[{"kind": "sphere", "center_m": [0, 0, 0], "radius_m": 1.0}],
        dpi=50,
    )
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", data[16:24])
    assert (w, h) == (800, 600)


def test_geometry_zone_objects_are_drawn():
    """offboard.geometry's SphereZone outline lies on its sphere, like the mapping form."""
    from offboard.geometry import SphereZone

    z = SphereZone(center_enu_m=(1.0, 2.0, 3.0), radius_m=2.0)
    pts = np.vstack(zone_wireframes(z))
    assert np.allclose(np.linalg.norm(pts - [1.0, 2.0, 3.0], axis=1), 2.0, atol=1e-12)
