"""`offboard check MISSION [--plot out.png]`: validate a mission and summarise it.

Loads the mission exactly as the daemon would (validation, routing, reference), then prints the
legs, path length, estimated duration, peak reference speed/acceleration, the inserted detours and
the minimum clearance of the reference to every zone. Exit 0 when the mission is valid; a
`MissionError` is printed as one line by the CLI and exits 2.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from offboard.daemon.autopilot_plan import connect, fetch_mission
from offboard.errors import ConfigError
from offboard.geometry import CylinderZone, PolygonZone, SphereZone, Zone, signed_distance
from offboard.link.address import DEFAULT_CONNECTION
from offboard.mission import Mission, load_mission, mission_to_toml

#: Reference sampling step for the clearance and peak figures (s).
SAMPLE_DT_S = 0.01


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "check",
        help="validate a mission file and print its summary",
        description=(
            "Validate a mission (.toml, a QGroundControl .plan, or a bundled name such as "
            "'default' or 'paper'), route it around its no-fly zones and print: legs, path length "
            "(m), estimated duration (s, take-off and landing excluded), peak reference speed "
            "(m/s) and acceleration (m/s^2), detours, and the minimum clearance (m) of the "
            "reference to every zone. Coordinates are printed in local ENU metres (x east, "
            "y north, z up). Exit 0 if valid, 2 with the errors otherwise."
        ),
    )
    p.add_argument(
        "mission",
        help="mission file (.toml or .plan), bundled mission name, or "
        "'autopilot': download the mission and fences from --connect",
    )
    p.add_argument(
        "--connect",
        default=None,
        metavar="URL",
        help="with 'autopilot': where the autopilot is (as for offboard run); default: udpin://0.0.0.0:14540",
    )
    p.add_argument(
        "--plot",
        metavar="OUT.png",
        type=Path,
        help="draw the route, reference and zones (top and side views); needs "
        "matplotlib (pip install 'offboard[plot]')",
    )
    p.add_argument(
        "--export",
        metavar="OUT.toml",
        type=Path,
        help="also write the mission in the native TOML format (ENU), e.g. an imported .plan",
    )
    p.set_defaults(func=run)
    return p


def _fmt(p: Sequence[float]) -> str:
    return "(" + ", ".join(f"{c:.2f}" for c in p) + ")"


def _zone_kind(zone: Zone) -> str:
    return {SphereZone: "sphere", CylinderZone: "cylinder", PolygonZone: "polygon"}[type(zone)]


def summarize(mission: Mission, out: TextIO) -> None:
    """Print the human summary of a loaded mission."""
    n = max(2, int(math.ceil(mission.duration_s / SAMPLE_DT_S)) + 1)
    refs = [mission.sample(mission.duration_s * i / (n - 1)) for i in range(n)]
    v_peak = max(math.sqrt(sum(c * c for c in r.v_enu_m_s)) for r in refs)
    a_peak = max(math.sqrt(sum(c * c for c in r.a_enu_m_s2)) for r in refs)
    w = out.write
    w(
        f"mission '{mission.name}' ({mission.source}): {mission.kind}, file frame {mission.frame}, "
        f"on_complete {mission.on_complete}\n"
    )
    w(
        f"  start {_fmt(mission.start_enu_m)} m ENU (the vehicle takes off to here), end "
        f"{_fmt(mission.end_enu_m)} m\n"
    )
    traj = mission.trajectory
    if mission.kind == "waypoints":
        n_legs = len(mission.waypoints) - 1
        w(
            f"  legs: {n_legs} between {len(mission.waypoints)} waypoints "
            f"({len(mission.path_enu_m) - 1} straight segments after routing)\n"
        )
    else:
        w("  legs: 1 (parametric reference)\n")
    w(
        f"  length {traj.path_length_m:.1f} m, duration {mission.duration_s:.1f} s, peak speed "
        f"{v_peak:.2f} m/s, peak acceleration {a_peak:.2f} m/s^2\n"
    )
    if mission.kind == "waypoints":
        if mission.detours:
            w(f"  detours: {len(mission.detours)}\n")
            for d in mission.detours:
                w(
                    f"    leg {d.leg} -> {d.leg + 1} around {', '.join(repr(z) for z in d.zones)}: "
                    f"{len(d.points_enu_m)} point(s) inserted, +{d.added_length_m:.1f} m: "
                    + " ".join(_fmt(p) for p in d.points_enu_m)
                    + "\n"
                )
        else:
            w(
                "  detours: none\n"
                if mission.route or not mission.zones
                else "  detours: none (routing is off: route = false)\n"
            )
    if mission.zones:
        w(
            f"  minimum clearance of the reference (margin {mission.margin_m:g} m"
            f"{', routing off' if not mission.route else ''}):\n"
        )
        for zone in mission.zones:
            clearance_m = min(signed_distance(zone, r.p_enu_m)[0] for r in refs)
            flag = "  INSIDE" if clearance_m < 0.0 else ""
            w(f"    '{zone.name}' ({_zone_kind(zone)}): {clearance_m:.2f} m{flag}\n")
    else:
        w("  zones: none\n")
    g = mission.geofence
    if g is not None:
        parts = []
        if g.max_distance_m is not None:
            parts.append(f"max distance {g.max_distance_m:g} m")
        if g.max_altitude_m is not None:
            parts.append(f"max altitude {g.max_altitude_m:g} m")
        if g.inclusion:
            parts.append(f"{len(g.inclusion)} inclusion area(s)")
        w(f"  geofence: {', '.join(parts)}; the reference stays inside\n")
    for msg in mission.warnings:
        w(f"  warning: {msg}\n")


def plot_mission(mission: Mission, path: Path) -> None:
    """Top view (x-y) and side view (x-z and y-z as two panels) of the route, the reference and
    the zones."""
    try:
        # optional dependency (extra `plot`), and slow to import: only for --plot
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # optional (extra `plot`)
        from matplotlib.patches import Circle, Polygon, Rectangle  # optional (extra `plot`)
    except ImportError:
        raise ConfigError(
            "--plot", "matplotlib is not installed", "pip install 'offboard[plot]', or leave out --plot"
        ) from None
    n = max(2, int(math.ceil(mission.duration_s / 0.05)) + 1)
    refs = [mission.sample(mission.duration_s * i / (n - 1)) for i in range(n)]
    xs = [r.p_enu_m[0] for r in refs]
    ys = [r.p_enu_m[1] for r in refs]
    zs = [r.p_enu_m[2] for r in refs]
    fig, (top, side_x, side_y) = plt.subplots(
        1, 3, figsize=(15, 5), gridspec_kw={"width_ratios": [1.2, 1, 1]}
    )
    style: dict[str, Any] = dict(facecolor="tab:red", alpha=0.25, edgecolor="tab:red")
    for zone in mission.zones:
        if isinstance(zone, SphereZone):
            cx, cy, cz = zone.center_enu_m
            top.add_patch(Circle((cx, cy), zone.radius_m, **style))
            side_x.add_patch(Circle((cx, cz), zone.radius_m, **style))
            side_y.add_patch(Circle((cy, cz), zone.radius_m, **style))
            label_at = (cx, cy)
        else:
            lo, hi = max(zone.z_min_m, min(zs) - 50.0), min(zone.z_max_m, max(zs) + 50.0)
            if isinstance(zone, CylinderZone):
                cx, cy = zone.center_enu_m
                top.add_patch(Circle((cx, cy), zone.radius_m, **style))
                x0, x1, y0, y1 = (
                    cx - zone.radius_m,
                    cx + zone.radius_m,
                    cy - zone.radius_m,
                    cy + zone.radius_m,
                )
                label_at = (cx, cy)
            else:
                top.add_patch(Polygon(zone.vertices_enu_m, closed=True, **style))
                vx = [v[0] for v in zone.vertices_enu_m]
                vy = [v[1] for v in zone.vertices_enu_m]
                x0, x1, y0, y1 = min(vx), max(vx), min(vy), max(vy)
                label_at = (sum(vx) / len(vx), sum(vy) / len(vy))
            side_x.add_patch(Rectangle((x0, lo), x1 - x0, hi - lo, **style))
            side_y.add_patch(Rectangle((y0, lo), y1 - y0, hi - lo, **style))
        top.annotate(zone.name, label_at, ha="center", va="center", fontsize=8)
    if mission.path_enu_m:
        px = [p[0] for p in mission.path_enu_m]
        py = [p[1] for p in mission.path_enu_m]
        pz = [p[2] for p in mission.path_enu_m]
        top.plot(px, py, "o--", color="0.5", lw=0.8, ms=3, label="routed polyline")
        side_x.plot(px, pz, "o--", color="0.5", lw=0.8, ms=3)
        side_y.plot(py, pz, "o--", color="0.5", lw=0.8, ms=3)
    for d in mission.detours:
        top.plot(
            [p[0] for p in d.points_enu_m],
            [p[1] for p in d.points_enu_m],
            "s",
            color="tab:orange",
            ms=5,
            label="detour points" if d is mission.detours[0] else None,
        )
    top.plot(xs, ys, color="tab:blue", lw=1.5, label="reference")
    side_x.plot(xs, zs, color="tab:blue", lw=1.5)
    side_y.plot(ys, zs, color="tab:blue", lw=1.5)
    for ax in (top, side_x, side_y):
        ax.plot(
            *(
                [mission.start_enu_m[0], mission.start_enu_m[1]]
                if ax is top
                else [
                    mission.start_enu_m[0] if ax is side_x else mission.start_enu_m[1],
                    mission.start_enu_m[2],
                ]
            ),
            "g^",
            ms=8,
        )
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3)
    top.set(title=f"{mission.name}: top view", xlabel="x east (m)", ylabel="y north (m)")
    side_x.set(title="side view (looking north)", xlabel="x east (m)", ylabel="z up (m)")
    side_y.set(title="side view (looking west)", xlabel="y north (m)", ylabel="z up (m)")
    top.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    if args.mission == "autopilot":
        link, sysid = connect(args.connect or DEFAULT_CONNECTION)
        try:
            mission, _plan = fetch_mission(link, sysid)
        finally:
            link.close()
    else:
        mission = load_mission(args.mission)
    summarize(mission, sys.stdout)
    if args.export:
        args.export.write_text(mission_to_toml(mission))
        print(f"  exported to {args.export}")
    if args.plot:
        plot_mission(mission, args.plot)
        print(f"  plot written to {args.plot}")
    print("OK")
    return 0
