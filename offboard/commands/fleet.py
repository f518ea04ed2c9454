"""`offboard fleet FLEET.toml`: several vehicles and traffic in the bundled SITL, one clock."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from offboard.control.traffic import TrafficParams
from offboard.errors import ConfigError
from offboard.evaluation.fleet import FleetRun, plot_fleet, run_fleet
from offboard.evaluation.report import text_table
from offboard.mission.fleet import load_fleet


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "fleet",
        help="fly several vehicles (and ADS-B traffic) in the bundled SITL, each by its own daemon",
        description=(
            "Fly the vehicles of FLEET.toml in the bundled SITL: one SITL instance per vehicle "
            "(system id = its index + 1, its own free ports) and one daemon each, all on one "
            "lockstep clock (deterministic with --seed). Each daemon sees the other vehicles' "
            "GLOBAL_POSITION_INT (as a MAVLink router forwards it) and the file's intruders as "
            "ADSB_VEHICLE, and keeps separation_m from them inside its position law (moving "
            "no-fly spheres; cooperative vehicles share the avoidance; each yields to its "
            "right). Prints a table and exits 0 when every vehicle completed with no loss of "
            "separation, 1 otherwise, 2 for a bad fleet file. Units: metres, seconds."
        ),
    )
    p.add_argument("fleet", help="the fleet file (TOML: separation_m, [[vehicles]], [[intruders]])")
    p.add_argument("--report", type=Path, help="write the report as JSON to FILE.json")
    p.add_argument(
        "--log-dir",
        type=Path,
        help="write DIR/fleet.csv (every vehicle's true position in the fleet frame at every "
        "control period: t_s, vehicle, e_m, n_m, u_m) and each vehicle's daemon logs in DIR/<vehicle>/",
    )
    p.add_argument(
        "--profile",
        choices=("px4-sih", "paper"),
        default=None,
        help="SITL plant profile of every vehicle; default: px4-sih",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="noise seed (vehicle i uses 1000 x seed + i); default: 0"
    )
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.add_argument("--plot", type=Path, help="top view of every track and the closest approach (PNG)")
    p.add_argument(
        "--no-deconfliction",
        action="store_true",
        help="the same flight with traffic ignored by every daemon (to show what the law prevents)",
    )
    p.add_argument(
        "--no-solo",
        action="store_true",
        help="skip flying each mission alone (the report's delay_s is then null); faster",
    )
    p.add_argument(
        "--no-gcs-streams",
        action="store_true",
        help="each SITL's ground-station link (which nothing reads here) sends only its 1 Hz "
        "HEARTBEAT instead of PX4's normal streams; the same flights, faster",
    )
    p.add_argument(
        "--margin",
        type=float,
        default=TrafficParams().margin_m,
        metavar="M",
        help="metres the law adds to separation_m for both vehicles' navigation error "
        "(each flies on its own estimate); default: %(default)s",
    )
    p.set_defaults(func=run)
    return p


def _progress(quiet: bool):
    """Progress on stderr: one updating line on a terminal, else a line per 10 simulated s."""
    if quiet:
        return None
    tty = sys.stderr.isatty()
    last: dict[str, float] = {}

    def show(what: str, t_s: float) -> None:
        if tty:
            print(f"\rfleet: {what}: {t_s:6.1f} s simulated   ", end="", file=sys.stderr, flush=True)
        elif what not in last or t_s - last[what] >= 10.0:
            last[what] = t_s
            print(f"fleet: {what}: {t_s:.1f} s simulated", file=sys.stderr, flush=True)

    return show


def run(args: argparse.Namespace) -> int:
    fleet = load_fleet(args.fleet)
    if not (args.margin >= 0.0):
        raise ConfigError("--margin", f"{args.margin!r} is not a distance >= 0", "give metres, e.g. 1.5")
    run_cfg = FleetRun(
        profile=args.profile,
        seed=args.seed,
        deconfliction=not args.no_deconfliction,
        log_dir=args.log_dir,
        traffic=TrafficParams(margin_m=args.margin),
        solo=not args.no_solo,
        gcs_streams=not args.no_gcs_streams,
    )
    result = run_fleet(fleet, run_cfg, _progress(args.quiet))
    rep = result.report
    if not args.quiet:
        if sys.stderr.isatty():
            print(file=sys.stderr)
        rows = [
            [
                name,
                "yes" if v["completed"] else "no",
                v["rmse_m"],
                v["max_error_m"],
                v["min_clearance_m"],
                v["delay_s"],
            ]
            for name, v in rep["vehicles"].items()
        ]
        print(text_table(["vehicle", "done", "RMSE [m]", "max err [m]", "min clear [m]", "delay [s]"], rows))
        c = rep["closest"]
        closest = f"{c['distance_m']:.2f} m ({c['pair'][0]}-{c['pair'][1]} at {c['t_s']:.1f} s)" if c else "-"
        print(
            f"separation {rep['separation_m']:g} m: min margin {rep['min_margin_m']} m, "
            f"losses {rep['separation_losses']}, closest {closest}; "
            f"deconfliction {'on' if rep['deconfliction'] else 'off'}; "
            f"{rep['sim_time_s']:.1f} s simulated in {rep['wall_time_s']:.1f} s"
        )
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(rep, indent=2) + "\n")
    if args.plot is not None:
        plot_fleet(result, fleet, args.plot)
    if args.log_dir is not None and not args.quiet:
        print(f"logs in {args.log_dir}")
    ok = rep["completed"] and rep["separation_losses"] == 0
    return 0 if ok else 1
