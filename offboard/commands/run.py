"""`offboard run`: fly a mission on a PX4 (real or SITL) over MAVLink, as an offboard controller."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from offboard.commands.check import summarize
from offboard.control.traffic import TrafficParams
from offboard.daemon import DaemonOptions, run_mission
from offboard.daemon.autopilot_plan import fetch_mission, wait_autopilot
from offboard.daemon.config import RunConfig, load_run_config
from offboard.daemon.controllers import RUN_CONTROLLERS, control_rate_line, run_controller_factory
from offboard.daemon.flightlog import new_run_dir
from offboard.daemon.runner import open_link
from offboard.daemon.supervisor import BATTERY_ACTIONS
from offboard.errors import (
    ConfigError,
    DaemonCrash,
    FailsafeExit,
    OffboardError,
    OffboardProtocolError,
    PilotTakeover,
)
from offboard.evaluation.latency import format_benchmark, run_latency_benchmark
from offboard.link.address import DEFAULT_CONNECTION, parse_connection
from offboard.link.protocol import ExitReason
from offboard.link.signing import load_key
from offboard.mission import load_mission

EPILOG = """\
what it does:
  waits for the autopilot's HEARTBEAT, asks for LOCAL_POSITION_NED and ATTITUDE_QUATERNION at
  --telemetry-rate-hz, reads MPC_THR_HOVER / MPC_TILTMAX_AIR, streams SET_ATTITUDE_TARGET (one per
  position sample, >= 20 Hz), switches to OFFBOARD after 1 s of stream, arms (--arm) or waits for
  a pilot to arm, takes off to the mission's start, flies it, then holds (AUTO.LOITER) or lands
  (AUTO.LAND, waiting for the disarm) as the mission says.

failsafes (each logged with its reason):
  telemetry lost > --telemetry-timeout-s  stop streaming, ask for hold       exit 5
  mode changed / disarmed by someone else stop commanding at once, no fight   exit 6
                                           (--resume-after-takeover: pause, resume on OFFBOARD)
  no-fly-zone constraint infeasible        hold                              exit 5
  --mission autopilot, fence changed in flight: the new zones apply at once, the rest of the
    route is re-planned from where the vehicle is; vehicle inside a new zone, or no route
    around it                              hold                              exit 5
    (a new mission uploaded in flight is refused with a log line)
  geofence breached                        hold                              exit 5
  battery below --battery-min-percent      --battery-action (land)           exit 5
  SIGINT / SIGTERM (Ctrl-C)                hold (a second one: leave now)    exit 0
  OFFBOARD / arming / landing refused      stop streaming                    exit 4
  no heartbeat within --heartbeat-timeout-s                                  exit 3
  bad arguments, config or mission                                           exit 2

connection strings (mavutil or MAVSDK style):
  udpin://0.0.0.0:14540  udp://:14540  udpin:0.0.0.0:14540   listen (PX4 SITL sends here)
  udpout://127.0.0.1:14580  udpout:127.0.0.1:14580          send to a fixed address
  tcp://127.0.0.1:5760  tcpin://0.0.0.0:5760                TCP client / server
  serial:///dev/ttyACM0:921600  /dev/ttyACM0,921600         serial port at a baud rate

heartbeat type: the daemon announces itself as an onboard controller (MAV_TYPE 18). PX4 then
sends it no STATUSTEXT (only links that heard a ground-station heartbeat get those), and a daemon
that exits is not mistaken for a lost ground station (which can trigger PX4's data-link-loss
failsafe when NAV_DLL_ACT is set). It relies on COMMAND_ACKs and heartbeats instead; --gcs-heartbeat trades that for
PX4's text messages in the event log.
"""


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "run",
        help="fly a mission on a PX4 (real or SITL) as an offboard controller",
        description=(
            "Connect to a PX4-style autopilot over MAVLink and fly MISSION with the predictive\n"
            "position controller: take-off, the mission, then hold or land. Units: metres,\n"
            "seconds, hertz, percent; positions are local ENU (the mission file may be NED)."
        ),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--connect",
        default=DEFAULT_CONNECTION,
        metavar="URL",
        help="where the autopilot is (see below); default: %(default)s",
    )
    p.add_argument(
        "--mission",
        metavar="FILE",
        help="mission file (.toml or QGroundControl .plan), a bundled mission name "
        "(default, helix, lemniscate, hover_step, paper), or 'autopilot': the "
        "mission and fences uploaded to the autopilot (QGroundControl, MAVSDK, "
        "offboard upload); required unless --bench-latency",
    )
    p.add_argument(
        "--arm",
        action="store_true",
        help="arm the vehicle (after OFFBOARD is engaged); without it the daemon waits for a pilot to arm",
    )
    p.add_argument(
        "--sysid",
        type=int,
        default=None,
        metavar="N",
        help="MAVLink system id of the autopilot to fly (1-255); default: the first "
        "autopilot heard. Other systems are ignored and counted",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="TOML file with [controller] (preset, [controller.position] h_s, "
        "hover_thrust_norm, tilt_max_deg, ...), [failsafe] and [takeoff] "
        "tables; unknown keys are rejected",
    )
    p.add_argument(
        "--log-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="write DIR/<UTC time>-<mission>/flight.csv (one row per control step), "
        "flight.tlog (all MAVLink traffic; MAVExplorer/MAVProxy open it) and "
        "events.log; default: no files",
    )
    p.add_argument(
        "--telemetry-rate-hz",
        type=float,
        default=100.0,
        metavar="HZ",
        help="LOCAL_POSITION_NED / ATTITUDE_QUATERNION rate asked for with "
        "SET_MESSAGE_INTERVAL, = the control rate; default: %(default)s (about "
        "PX4's estimator output rate; the default law, h = 0.22 s, closes its loop "
        "near 1 Hz and predicts across a 115 ms dead time, so keep it >= 50 Hz)",
    )
    p.add_argument(
        "--state-source",
        choices=("local", "odometry"),
        default="local",
        help="state from LOCAL_POSITION_NED + ATTITUDE_QUATERNION (local) or ODOMETRY; default: %(default)s",
    )
    p.add_argument(
        "--heartbeat-timeout-s",
        type=float,
        default=10.0,
        metavar="S",
        help="how long to wait for the autopilot's heartbeat, seconds; default: %(default)s",
    )
    p.add_argument(
        "--telemetry-timeout-s",
        type=float,
        default=None,
        metavar="S",
        help="telemetry-loss failsafe: no valid state for this long (wall seconds) "
        "-> hold; default: 0.5 (or the config's failsafe.telemetry_timeout_s)",
    )
    p.add_argument(
        "--battery-min-percent",
        type=float,
        default=None,
        metavar="PCT",
        help="low-battery failsafe threshold, percent (0 disables); default: 20",
    )
    p.add_argument(
        "--battery-action",
        choices=BATTERY_ACTIONS,
        default=None,
        help="what the low-battery failsafe asks for; default: land",
    )
    p.add_argument(
        "--resume-after-takeover",
        action="store_true",
        help="after a pilot takes over (mode change), pause instead of exiting: send "
        "no command, keep streaming setpoints (PX4 ignores them outside "
        "OFFBOARD; they let the pilot select OFFBOARD again) and resume the "
        "mission when OFFBOARD is selected again",
    )
    p.add_argument(
        "--gcs-heartbeat",
        action="store_true",
        help="announce the daemon as a ground station (PX4 then sends STATUSTEXT; see below)",
    )
    p.add_argument(
        "--no-params",
        action="store_true",
        help="do not read MPC_THR_HOVER / MPC_TILTMAX_AIR from the autopilot; use the config's values",
    )
    p.add_argument(
        "--source-system",
        type=int,
        default=254,
        metavar="N",
        help="the daemon's own MAVLink system id; default: %(default)s",
    )
    p.add_argument(
        "--source-component",
        type=int,
        default=191,
        metavar="N",
        help="the daemon's own component id (191 = onboard computer); default: %(default)s",
    )
    p.add_argument(
        "--verbose",
        "-v",
        action="store_true",
        help="print every protocol event (phase changes, commands, ACKs) to stderr",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        default=None,
        help="MAVLink 2 signing: sign every message and accept only validly signed, "
        "non-replayed ones, with the key in FILE (32 raw bytes, 64 hex digits, or "
        "a passphrase line -> sha256 as pymavlink/MAVProxy do; UDP links only). "
        "FILE must be mode 0600; the key is never printed or logged",
    )
    p.add_argument(
        "--controller",
        choices=RUN_CONTROLLERS,
        default="predictive",
        help="position controller: predictive (the paper's law, configured by "
        "--config), nmpc (the nonlinear-MPC baseline, CasADi; extra 'nmpc'; "
        "one solve per telemetry sample: the achieved rate is printed at the "
        "end) or px4 (no law of this project: the mission's reference streamed as "
        "SET_POSITION_TARGET_LOCAL_NED, position + velocity + acceleration "
        "feed-forward + yaw at 50 Hz, flown by PX4's own position controller: "
        "the baseline); default: %(default)s",
    )
    p.add_argument(
        "--traffic",
        action="append",
        default=[],
        metavar="URL",
        help="an extra endpoint that carries other aircraft only (a MAVLink router output, a "
        "ground-station bus; the --connect forms), repeatable. Traffic is always also read on "
        "the autopilot link: other systems' GLOBAL_POSITION_INT, ADSB_VEHICLE and "
        "OPEN_DRONE_ID_LOCATION",
    )
    p.add_argument(
        "--separation",
        type=float,
        default=TrafficParams().separation_m,
        metavar="M",
        help="metres to keep between this vehicle's centre and any other aircraft's (plus its "
        "announced radius, plus --traffic-margin); default: %(default)s",
    )
    p.add_argument(
        "--traffic-margin",
        type=float,
        default=TrafficParams().margin_m,
        metavar="M",
        help="metres added to --separation for the navigation error of both estimates; default: %(default)s",
    )
    p.add_argument(
        "--cooperative",
        action="append",
        type=int,
        default=[],
        metavar="SYSID",
        help="system id of a vehicle flown by another offboard daemon (it shares the avoidance, "
        "half each); repeatable; any other aircraft is avoided in full",
    )
    p.add_argument(
        "--no-traffic",
        action="store_true",
        help="ignore other aircraft (no traffic rows in the law)",
    )
    p.add_argument(
        "--bench-latency",
        action="store_true",
        help="instead of flying: measure telemetry-receipt -> setpoint-sent latency "
        "against a fake autopilot on loopback UDP and print p50/p99",
    )
    p.add_argument(
        "--bench-rate-hz",
        type=float,
        default=250.0,
        metavar="HZ",
        help="telemetry rate of the latency benchmark; default: %(default)s",
    )
    p.add_argument(
        "--bench-duration-s",
        type=float,
        default=10.0,
        metavar="S",
        help="length of the latency benchmark, seconds; default: %(default)s",
    )
    p.set_defaults(func=run)
    return p


def _check_args(args: argparse.Namespace) -> None:
    if args.sysid is not None and not 1 <= args.sysid <= 255:
        raise ConfigError("--sysid", f"{args.sysid} is not a MAVLink system id", "give 1-255")
    for name in ("source_system", "source_component"):
        value = getattr(args, name)
        if not 1 <= value <= 255:
            raise ConfigError("--" + name.replace("_", "-"), f"{value} is out of range", "give 1-255")
    if not (args.telemetry_rate_hz > 0 and args.telemetry_rate_hz <= 1000):
        raise ConfigError(
            "--telemetry-rate-hz",
            f"{args.telemetry_rate_hz:g} is out of range",
            "give a rate in (0, 1000] Hz, e.g. 100",
        )
    for flag, v in (("--separation", args.separation), ("--traffic-margin", args.traffic_margin)):
        if not (v >= 0.0 and v < 1e4):
            raise ConfigError(flag, f"{v!r} is not a distance", "give metres >= 0, e.g. 3")
    for sid in args.cooperative:
        if not 1 <= sid <= 255:
            raise ConfigError("--cooperative", f"{sid} is not a MAVLink system id", "give 1-255")
    for url in args.traffic:
        parse_connection(url)  # a bad URL is the --connect error, naming the form
    if not args.heartbeat_timeout_s > 0:
        raise ConfigError(
            "--heartbeat-timeout-s", f"{args.heartbeat_timeout_s:g} is not positive", "give seconds, e.g. 10"
        )


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    if args.bench_latency:
        print(format_benchmark(run_latency_benchmark(args.bench_rate_hz, args.bench_duration_s)))
        return 0
    if not args.mission:
        raise ConfigError(
            "--mission",
            "is required",
            "give a mission file or a bundled name, e.g. --mission examples/missions/default.toml",
        )
    spec = parse_connection(args.connect)
    cfg = load_run_config(args.config) if args.config else RunConfig()
    failsafe = cfg.failsafe
    changes = {
        k: v
        for k, v in (
            ("telemetry_timeout_s", args.telemetry_timeout_s),
            ("battery_min_percent", args.battery_min_percent),
            ("battery_action", args.battery_action),
        )
        if v is not None
    }
    if changes:
        failsafe = replace(failsafe, **changes)
    from_autopilot = args.mission == "autopilot"
    mission = None if from_autopilot else load_mission(args.mission)
    key = None
    if args.signing_key:
        key = load_key(args.signing_key)
    log_dir = new_run_dir(args.log_dir, mission.name if mission else "autopilot") if args.log_dir else None
    options = DaemonOptions(
        arm=args.arm,
        sysid=args.sysid,
        source_system=args.source_system,
        source_component=args.source_component,
        heartbeat_timeout_s=args.heartbeat_timeout_s,
        telemetry_rate_hz=args.telemetry_rate_hz,
        state_source=args.state_source,
        gcs_heartbeat=args.gcs_heartbeat,
        read_params=not args.no_params,
        resume_after_takeover=args.resume_after_takeover,
        takeoff=cfg.takeoff,
        supervisor=failsafe,
        log_dir=log_dir,
        echo_events=args.verbose,
        signing_key=key,
        setpoint="position" if getattr(args, "controller", "predictive") == "px4" else "attitude",
        traffic=None
        if args.no_traffic
        else TrafficParams(separation_m=args.separation, margin_m=args.traffic_margin),
        cooperative_sysids=tuple(args.cooperative),
        traffic_connections=tuple(args.traffic),
    )
    link = None
    autopilot_plan = None
    if from_autopilot:
        # the plan lives on the autopilot: download, validate and route it (the same errors as a
        # file, exit 2) and print its summary before anything is armed
        print(f"offboard run: mission from the autopilot via {spec}; waiting for it...", file=sys.stderr)
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)
        link = open_link(spec, options, log_dir / "flight.tlog" if log_dir else None)
        try:
            sysid = wait_autopilot(link, args.sysid, args.heartbeat_timeout_s)
            mission, autopilot_plan = fetch_mission(link, sysid)
        except BaseException:
            link.close()
            raise
        options = replace(options, sysid=sysid)
        summarize(mission, sys.stdout)
    assert mission is not None  # loaded from the file above, or fetched from the autopilot
    print(
        f"offboard run: {mission.name!r} ({mission.duration_s:.1f} s, on completion "
        f"{mission.on_complete}) via {spec}; waiting for the autopilot...",
        file=sys.stderr,
    )
    try:
        factory = run_controller_factory(
            getattr(args, "controller", "predictive"), cfg.controller, tuple(getattr(mission, "zones", ()))
        )
        result = run_mission(
            link if link is not None else spec,
            mission,
            options=options,
            controller_params=cfg.controller,
            controller_factory=factory,
            handle_signals=True,
            autopilot_plan=autopilot_plan,
        )
    except (OffboardError, KeyboardInterrupt):
        raise
    except Exception as exc:  # a bug: one line, the logs say the rest
        raise DaemonCrash(f"{type(exc).__name__}: {exc}", str(log_dir or "")) from exc
    finally:
        if link is not None:
            link.close()
    summary = (
        f"{result.exit_reason.value}: {result.detail}; flight {result.flight_time_s:.1f} s, "
        f"{result.setpoints_sent} setpoints"
    )
    if result.latency.n:
        summary += f", latency p50 {result.latency.p50_us:.0f} us p99 {result.latency.p99_us:.0f} us"
    summary += f", telemetry rejected {sum(result.telemetry_rejected.values())}"
    if result.link_rejected:
        summary += ", ignored from other sources: " + ", ".join(
            f"{k} {v}" for k, v in sorted(result.link_rejected.items())
        )
    if getattr(args, "controller", "predictive") == "nmpc":
        summary += f"; {args.controller} " + control_rate_line(result, args.telemetry_rate_hz)
    if result.log_path is not None:
        summary += f"; logs in {result.log_path.parent}"
    reason = result.exit_reason
    if reason in (ExitReason.COMPLETED, ExitReason.INTERRUPTED):
        print(f"offboard run: {summary}")
        return 0
    if result.log_path is not None:
        print(f"offboard run: logs in {result.log_path.parent}", file=sys.stderr)
    if reason in (ExitReason.PILOT_TAKEOVER, ExitReason.DISARMED):
        raise PilotTakeover(reason.value, result.detail)
    if reason is ExitReason.COMMAND_FAILED:
        raise OffboardProtocolError(result.detail)
    raise FailsafeExit(reason.value, result.detail)
