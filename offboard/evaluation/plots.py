"""The paper's Figures 2-4 from a `FlightTrace`: one PNG with nine panels.

Panels: 3-D path vs reference with the no-fly zones (Fig. 2); position error over time; the
clearance to each zone with the zone surface (0) and the minimum reached (Fig. 4); roll, pitch
and yaw against their setpoints (Fig. 3a/b); collective thrust and the body torques with their
limits (Fig. 3c). Several traces (e.g. predictive vs SMPC, as the paper compares) share the
panels, one colour each.

matplotlib is optional (extra `plot`); it is imported only when a plot is drawn, with the Agg
backend (no display needed).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from offboard.errors import ConfigError
from offboard.evaluation.report import FlightTrace

_COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown")


@dataclass(frozen=True)
class PlotLimits:
    """Limits drawn as dashed lines: torque box (symmetric, N*m) and thrust range (N)."""

    torque_limit_nm: float | Sequence[float] | None = None
    thrust_min_n: float | None = None
    thrust_max_n: float | None = None


def _pyplot():
    # lazy: matplotlib is optional (extra `plot`) and costs ~0.3 s to import
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # optional, as above (after the Agg backend is chosen)
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ConfigError(
            "--plot", "matplotlib is not installed", "pip install -e '.[plot]' or pip install matplotlib"
        ) from exc
    return plt


def _zone_attr(zone: Any, name: str, default: Any = None) -> Any:
    if isinstance(zone, Mapping):
        return zone.get(name, default)
    return getattr(zone, name, default)


def _zone_kind(zone: Any) -> str:
    kind = _zone_attr(zone, "kind")
    if kind:
        return str(kind)
    name = type(zone).__name__.lower()  # offboard.geometry: SphereZone, CylinderZone, PolygonZone
    for k in ("sphere", "cylinder", "polygon"):
        if name.startswith(k):
            return k
    raise ValueError(f"zone {zone!r}: unknown shape (expected sphere, cylinder or polygon)")


def _zone_z_range(zone: Any) -> tuple[float, float]:
    zr = _zone_attr(zone, "z_range_m")
    if zr is not None:
        return float(zr[0]), float(zr[1])
    return float(_zone_attr(zone, "z_min_m")), float(_zone_attr(zone, "z_max_m"))


def zone_wireframes(zone: Any, n: int = 24) -> list[np.ndarray]:
    """Line strips (each (k, 3), ENU metres) outlining a zone for a 3-D plot.

    Accepts the `offboard.geometry` zones (SphereZone, CylinderZone, PolygonZone) or any object
    or mapping with the mission-file keys: ``kind``, ``center_m``, ``radius_m``, ``z_range_m``,
    ``vertices_m``."""
    kind = _zone_kind(zone)
    centre = _zone_attr(zone, "center_enu_m", _zone_attr(zone, "center_m"))
    lines: list[np.ndarray] = []
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    if kind == "sphere":
        c = np.asarray(centre, dtype=float)
        r = float(_zone_attr(zone, "radius_m"))
        for lat in np.linspace(-math.pi / 2, math.pi / 2, 7)[1:-1]:
            lines.append(
                np.c_[
                    c[0] + r * math.cos(lat) * np.cos(a),
                    c[1] + r * math.cos(lat) * np.sin(a),
                    np.full_like(a, c[2] + r * math.sin(lat)),
                ]
            )
        b = np.linspace(-math.pi / 2, math.pi / 2, n // 2 + 1)
        for lon in np.linspace(0.0, math.pi, 6, endpoint=False):
            lines.append(
                np.c_[
                    c[0] + r * np.cos(b) * math.cos(lon),
                    c[1] + r * np.cos(b) * math.sin(lon),
                    c[2] + r * np.sin(b),
                ]
            )
            lines.append(
                np.c_[
                    c[0] - r * np.cos(b) * math.cos(lon),
                    c[1] - r * np.cos(b) * math.sin(lon),
                    c[2] + r * np.sin(b),
                ]
            )
    elif kind == "cylinder":
        c = np.asarray(centre, dtype=float)
        r = float(_zone_attr(zone, "radius_m"))
        z0, z1 = _zone_z_range(zone)
        for z in (z0, z1):
            lines.append(np.c_[c[0] + r * np.cos(a), c[1] + r * np.sin(a), np.full_like(a, z)])
        for ang in np.linspace(0.0, 2.0 * math.pi, 8, endpoint=False):
            x, y = c[0] + r * math.cos(ang), c[1] + r * math.sin(ang)
            lines.append(np.array([[x, y, z0], [x, y, z1]]))
    elif kind == "polygon":
        v = np.asarray(_zone_attr(zone, "vertices_enu_m", _zone_attr(zone, "vertices_m")), dtype=float)
        z0, z1 = _zone_z_range(zone)
        ring = np.vstack([v, v[:1]])
        for z in (z0, z1):
            lines.append(np.c_[ring, np.full(len(ring), z)])
        for x, y in v:
            lines.append(np.array([[x, y, z0], [x, y, z1]]))
    return lines


def _as_items(traces: FlightTrace | Mapping[str, FlightTrace]) -> list[tuple[str, FlightTrace]]:
    if isinstance(traces, FlightTrace):
        return [("vehicle", traces)]
    return list(traces.items())


def flight_figure(
    traces: FlightTrace | Mapping[str, FlightTrace],
    *,
    zones: Sequence[Any] = (),
    limits: PlotLimits = PlotLimits(),
    title: str = "",
    dpi: int = 110,
):
    """The nine-panel matplotlib Figure for one or several traces (caller closes it)."""
    plt = _pyplot()
    items = _as_items(traces)
    fig = plt.figure(figsize=(16, 12), dpi=dpi)
    gs = fig.add_gridspec(3, 3, hspace=0.38, wspace=0.28)

    # Fig. 2: 3-D path vs reference and zones.
    ax3d = fig.add_subplot(gs[0, 0], projection="3d")
    ref_t = items[0][1]
    ax3d.plot(*ref_t.p_ref_enu_m.T, "k--", lw=1.0, label="reference")
    for (label, tr), col in zip(items, _COLOURS):
        ax3d.plot(*tr.p_enu_m.T, color=col, lw=1.2, label=label)
    for zone in zones:
        for line in zone_wireframes(zone):
            ax3d.plot(*line.T, color="0.55", lw=0.5)
    ax3d.set_xlabel("east [m]")
    ax3d.set_ylabel("north [m]")
    ax3d.set_zlabel("up [m]")
    ax3d.set_title("path vs reference (ENU)")
    ax3d.legend(loc="upper left", fontsize=7)

    # Position error.
    ax = fig.add_subplot(gs[0, 1])
    for (label, tr), col in zip(items, _COLOURS):
        ax.plot(tr.t_s, tr.error_m, color=col, lw=1.0, label=label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|p - p_ref| [m]")
    ax.set_title("3-D position error")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)

    # Fig. 4: clearance per zone.
    ax = fig.add_subplot(gs[0, 2])
    any_zone = False
    for (label, tr), col in zip(items, _COLOURS):
        styles = ("-", "--", ":", "-.")
        for k, name in enumerate(tr.zone_names):
            any_zone = True
            ax.plot(
                tr.t_s, tr.clearance_m[:, k], color=col, ls=styles[k % 4], lw=1.0, label=f"{label}: {name}"
            )
        if tr.clearance_m.size:
            m = float(np.min(tr.clearance_m))
            ax.axhline(m, color=col, lw=0.8, ls=(0, (1, 3)))
            ax.annotate(
                f"min {m:.2f} m",
                (tr.t_s[0], m),
                fontsize=7,
                color=col,
                xytext=(0, 3),
                textcoords="offset points",
            )
    ax.axhline(0.0, color="k", lw=1.0, label="zone surface")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("signed distance to zone surface [m]")
    ax.set_title("clearance to no-fly zones" if any_zone else "clearance (no zones)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6)

    # Fig. 3a/b: attitude vs setpoint.
    for i, name in enumerate(("roll", "pitch", "yaw")):
        ax = fig.add_subplot(gs[1, i])
        for (label, tr), col in zip(items, _COLOURS):
            if tr.euler_rad.shape[0]:
                ax.plot(tr.t_plant_s, np.degrees(tr.euler_rad[:, i]), color=col, lw=1.0, label=f"{label}")
            if tr.euler_sp_rad.shape[0]:
                ax.plot(
                    tr.t_plant_s,
                    np.degrees(tr.euler_sp_rad[:, i]),
                    color=col,
                    lw=0.8,
                    ls="--",
                    label=f"{label} setpoint",
                )
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{name} [deg]")
        ax.set_title(f"{name} vs setpoint")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6)

    # Fig. 3c: thrust and torques with limits.
    ax = fig.add_subplot(gs[2, 0])
    for (label, tr), col in zip(items, _COLOURS):
        if tr.thrust_n.shape[0]:
            ax.plot(tr.t_plant_s, tr.thrust_n, color=col, lw=1.0, label=label)
    for lim, txt in ((limits.thrust_min_n, "min"), (limits.thrust_max_n, "max")):
        if lim is not None:
            ax.axhline(lim, color="k", ls="--", lw=0.8, label=f"thrust {txt}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("collective thrust [N]")
    ax.set_title("thrust")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)

    ax = fig.add_subplot(gs[2, 1:])
    axis_styles = ("-", "--", ":")
    for (label, tr), col in zip(items, _COLOURS):
        if tr.torque_flu_nm.shape[0]:
            for j, a in enumerate("xyz"):
                ax.plot(
                    tr.t_plant_s,
                    tr.torque_flu_nm[:, j],
                    color=col,
                    ls=axis_styles[j],
                    lw=0.8,
                    label=f"{label} tau_{a}",
                )
    if limits.torque_limit_nm is not None:
        lim = np.max(np.atleast_1d(np.asarray(limits.torque_limit_nm, dtype=float)))
        ax.axhline(lim, color="k", ls="--", lw=0.8, label=f"limit +/-{lim:g} N m")
        ax.axhline(-lim, color="k", ls="--", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("body torque (FLU) [N m]")
    ax.set_title("control torques")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6, ncol=3)

    if title:
        fig.suptitle(title)
    return fig


def plot_flight(
    traces: FlightTrace | Mapping[str, FlightTrace],
    path: str | Path,
    *,
    zones: Sequence[Any] = (),
    limits: PlotLimits = PlotLimits(),
    title: str = "",
    dpi: int = 110,
) -> Path:
    """Draw the nine panels for one or several traces into `path` (PNG). Returns the path."""
    plt = _pyplot()
    fig = flight_figure(traces, zones=zones, limits=limits, title=title, dpi=dpi)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(path)
    finally:
        plt.close(fig)
    return path


def plot_series(
    series: Mapping[str, tuple[Sequence[float], Sequence[float]]],
    path: str | Path,
    *,
    xlabel: str,
    ylabel: str,
    title: str = "",
    logy: bool = False,
    dpi: int = 110,
) -> Path:
    """A simple line plot of named (x, y) series (used e.g. for a divergence plot)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=dpi)
    for (label, (x, y)), col in zip(series.items(), _COLOURS):
        ax.plot(x, y, color=col, lw=1.0, label=label)
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
