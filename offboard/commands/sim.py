"""`offboard sim [MISSION]`: fly a mission in the bundled SITL, end to end over MAVLink/UDP."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from offboard.daemon.flightlog import new_run_dir
from offboard.errors import ConfigError
from offboard.evaluation import plots
from offboard.evaluation.progress import ProgressBar
from offboard.evaluation.report import _fmt, markdown_table, summary_table, text_table
from offboard.evaluation.sim import CONTROLLERS, DYNAMICS, PRESETS, SimConfig, continuous_yaw, run_sim
from offboard.evaluation.sim_config import load_sim_mission
from offboard.link.signing import load_key
from offboard.mission.bundled import bundled_mission_names
from sitl.faults import parse_fault_flags


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "sim",
        help="fly a mission in the bundled SITL and print a metrics table",
        description=(
            "Start the bundled PX4-compatible SITL and the offboard daemon as two MAVLink "
            "endpoints on loopback UDP (free ports, so parallel runs never collide), fly MISSION "
            "and print a summary table. Lockstep by default: the plant advances one control "
            "period per setpoint, so the run is deterministic and faster than real time. Units "
            "are SI: metres, seconds, newtons, N*m; the report JSON says what each metric is."
        ),
    )
    p.add_argument(
        "mission",
        nargs="?",
        default="default",
        help=f"a bundled mission name ({', '.join(bundled_mission_names())}) "
        "or a mission file (.toml or QGroundControl .plan); default: %(default)s",
    )
    p.add_argument(
        "--controller",
        choices=CONTROLLERS,
        default="predictive",
        help="offboard position controller: predictive (the paper's law), pid "
        "(PX4-style cascade with PX4's default gains), smpc (sliding-mode "
        "predictive control, the paper's comparison), linear_mpc (OSQP; extra "
        "'mpc'), nmpc (nonlinear MPC with the zones in the horizon, CasADi + "
        "IPOPT; extra 'nmpc'); default: %(default)s",
    )
    p.add_argument(
        "--preset",
        choices=PRESETS,
        default=None,
        help="predictive-law parameters: default (the offset-free, lag-aware law tuned "
        "on the PX4-faithful plant), idealised (the paper's law tuned on the "
        "paper's idealised plant: h = 0.8 s) or paper (h = 0.1 s outer, rho = 1.1 s "
        "inner, as printed); default: the one tuned for --profile (default on "
        "px4-sih, idealised on paper)",
    )
    p.add_argument(
        "--profile",
        choices=("px4-sih", "paper"),
        default=None,
        help="SITL plant profile: px4-sih (PX4's SIH quad-X: 1 kg, 4 x 5 N rotors, drag "
        "1 N per m/s, PX4's attitude/rate loops and allocator, an EKF-like state on "
        "the wire) or paper (the paper's idealised 1.5 kg plant, predictive inner "
        "law, the paper's disturbances); default: px4-sih, paper with --preset paper",
    )
    p.add_argument(
        "--attitude-controller",
        choices=("predictive", "px4"),
        default=None,
        help="the SITL's inner attitude loop: predictive (the paper's eq. 27) or px4 "
        "(PX4-style attitude/rate cascade); default: px4 on the px4-sih profile; "
        "on paper px4 for --controller pid, else predictive",
    )
    p.add_argument(
        "--dynamics",
        choices=DYNAMICS,
        default="jsbsim",
        help="plant: jsbsim (JSBSim quadrotor model) or rigid (RK4 of the paper's "
        "eqs. 2-5); default: %(default)s",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the gyro noise and any random element; default: %(default)s",
    )
    p.add_argument(
        "--no-disturbances",
        action="store_true",
        help="switch off the paper's thrust/torque disturbances and the gyro noise",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="pace the SITL by the wall clock (1 s simulated = 1 s real) instead of lockstep",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="SECONDS",
        help="stop the mission after this many simulated seconds of flight",
    )
    p.add_argument(
        "--report", type=Path, default=None, metavar="FILE.json", help="write the report JSON here"
    )
    p.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="FILE.png",
        help="draw the paper's Figures 2-4 for this run (needs matplotlib)",
    )
    p.add_argument(
        "--log-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="keep the daemon's flight log / tlog and the SITL's log in DIR/<UTC>-<mission>/ "
        "(a new directory per run, printed at the end)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one controller parameter (repeatable), e.g. --set h_s=0.8",
    )
    p.add_argument(
        "--compare",
        default=None,
        metavar="SPEC,SPEC,...",
        help="fly the mission once per SPEC = CONTROLLER[/PRESET] (e.g. "
        "predictive/paper,predictive,smpc) and print the paper's Table 1 layout "
        "(MSE, RMSE, MAE, control effort, computation time) side by side; "
        "--plot overlays them, --report writes a list of reports",
    )
    p.add_argument(
        "--table",
        type=Path,
        default=None,
        metavar="FILE.md",
        help="with --compare: write the Table 1 layout as Markdown (for the paper "
        "mission with the paper's published values beside ours)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=600.0,
        metavar="SECONDS",
        help="wall-clock limit for the whole run; default: %(default)s",
    )
    p.add_argument(
        "--all-streams",
        action="store_true",
        help="keep every PX4 onboard stream on the offboard link (by default a "
        "lockstep sim switches off those the daemon does not read, with "
        "SET_MESSAGE_INTERVAL -1, which is faster)",
    )
    p.add_argument(
        "--no-gcs-streams",
        action="store_true",
        help="the SITL's ground-station link (which nothing reads in a sim: its datagrams go to "
        "a sink) sends only its 1 Hz HEARTBEAT instead of PX4's normal streams (~260 "
        "messages/s); the same flight, a faster one. Default: PX4's streams on both links",
    )
    p.add_argument(
        "--no-pin-cpu",
        action="store_true",
        help="lockstep: let the OS place the SITL and the daemon on any CPUs. By default a "
        "lockstep run keeps both on one CPU for its length: they take turns, so a second CPU "
        "buys nothing, and a hand-off between CPUs costs a wake-up (~30 us each on the 2-core VM, two per "
        "10 ms period). --realtime is never pinned",
    )
    p.add_argument(
        "--sitl-in",
        choices=("auto", "thread", "process"),
        default="auto",
        help="where the SITL server runs: a thread of this process (faster in "
        "lockstep, where the two ends alternate) or a worker process (needed "
        "to keep real time); auto (default) = thread in lockstep, process with "
        "--realtime",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="inject a fault in the SITL (repeatable; the keys of `sitl --fault`, "
        "seeded by --seed, times in simulated seconds since boot). Wire faults "
        "on the offboard link per direction (uplink = daemon->SITL, downlink = "
        "SITL->daemon, both = each): DIR.loss_pct (%%), DIR.latency_s, "
        "DIR.jitter_s (uniform 0..jitter, s), DIR.duplicate_pct, "
        "DIR.reorder_pct, DIR.reorder_hold_s; plant faults: freeze_at_s + "
        "freeze_for_s, gyro_bias_at_s + gyro_bias_step_rad_s=X,Y,Z (FLU), "
        "thrust_loss_at_s + thrust_loss_fraction (0.2 = -20 %%), gust_at_s + "
        "gust_enu_m_s=E,N,U + gust_duration_s. The report's 'faults' key holds "
        "the settings and the SITL's datagram counters. E.g. --fault "
        "both.loss_pct=10 --fault both.jitter_s=0.02",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        default=None,
        help="MAVLink 2 signing on both ends with the key in FILE (32 raw bytes, 64 "
        "hex digits or a passphrase line; mode 0600): the SITL and the daemon "
        "sign everything and drop unsigned, wrongly signed and replayed frames "
        "(counted in the report's 'signing' key); the key is never printed",
    )
    p.add_argument(
        "--mass-scale",
        type=float,
        default=1.0,
        metavar="FACTOR",
        help="the plant's mass relative to the profile's, in [0.5, 1.8] (1.3 = a 30 %% "
        "heavier vehicle than the autopilot and the controller believe); default 1",
    )
    p.add_argument(
        "--wind-enu-m-s",
        type=float,
        nargs=3,
        default=None,
        metavar=("E", "N", "U"),
        help="steady wind, m/s ENU (the plant's drag acts on airspeed); default calm",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    p.set_defaults(func=run)
    return p


def parse_overrides(items) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError("--set", f"{item!r} is not KEY=VALUE", "e.g. --set h_s=0.8")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise ConfigError("--set", f"{item!r}: value must be a number", "e.g. --set h_s=0.8") from None
    return out


def faults_and_key(args):
    """(FaultConfig or None, SigningKey or None) from --fault / --signing-key, with the SITL's
    own parsers (`sitl.faults.parse_fault_flags`, `offboard.link.signing.load_key`)."""
    faults = key = None
    if args.fault:
        faults = parse_fault_flags(args.fault, seed=args.seed)
    if args.signing_key:
        key = load_key(args.signing_key)
    return faults, key


def parse_compare(text: str) -> list[tuple[str, str | None]]:
    out: list[tuple[str, str | None]] = []
    for item in (x.strip() for x in text.split(",")):
        if not item:
            continue
        ctrl, _, given = item.partition("/")
        preset = given or None  # None: the preset tuned for the plant profile
        if ctrl not in CONTROLLERS or (preset is not None and preset not in PRESETS):
            raise ConfigError(
                "--compare",
                f"{item!r} is not CONTROLLER[/PRESET]",
                f"controllers: {', '.join(CONTROLLERS)}; presets: {', '.join(PRESETS)}",
            )
        out.append((ctrl, preset))
    if not out:
        raise ConfigError("--compare", "no controller given", "e.g. --compare predictive,smpc")
    return out


def table1(reports) -> str:
    """The paper's Table 1 layout: one column per run."""

    def vec(v):
        return "-" if v is None else "[" + ", ".join(f"{x:.4f}" for x in v) + "]"

    def step(r):
        s = r.get("controller_step_us") or {}
        return "-" if s.get("median") is None else f"{s['median']:.1f} / {s['p99']:.1f}"

    rows = [
        ("MSE [m^2]", lambda r: _fmt(r["mse_m2"])),
        ("RMSE [m]", lambda r: _fmt(r["rmse_m"])),
        ("MAE 3-D [m]", lambda r: _fmt(r["mae_m"])),
        ("MAE per-axis mean [m]", lambda r: _fmt(r["mae_axis_mean_m"])),
        ("control effort (RMS torque xyz) [N m]", lambda r: vec(r["control_effort"])),
        ("comp. time per step med/p99 [us]", step),
        ("min clearance [m]", lambda r: _fmt(r["min_clearance_m"])),
        (
            "max |torque| [N m]",
            lambda r: _fmt(max(r["max_abs_torque_nm"])) if r.get("max_abs_torque_nm") else "-",
        ),
        ("completed", lambda r: _fmt(r["completed"])),
    ]
    headers = ["metric"] + [r["controller"] for r in reports]
    return text_table(headers, [[label] + [fn(r) for r in reports] for label, fn in rows])


#: The paper's Table 1 (Jamshidi et al., section 5): proposed method and SMPC.
PAPER_TABLE1 = {
    "Proposed (paper)": {
        "MSE": "2.2281",
        "RMSE": "1.4927",
        "MAE": "0.1768",
        "effort": "[0.4356, 0.4258, 0.4869]",
        "time": "1.0829 s (total)",
    },
    "SMPC (paper)": {
        "MSE": "3.3494",
        "RMSE": "1.8301",
        "MAE": "0.3790",
        "effort": "[0.4951, 0.4806, 0.5374]",
        "time": "6.5579 s (total)",
    },
}


def table1_markdown(reports, with_paper: bool) -> str:
    """Table 1 in Markdown: the paper's two columns (when `with_paper`) and one per report."""

    def f(x, nd=4):
        return "-" if x is None else f"{x:.{nd}f}"

    def vec(v):
        return "-" if v is None else "[" + ", ".join(f"{x:.4f}" for x in v) + "]"

    def step(r):
        s = r.get("controller_step_us") or {}
        return "-" if s.get("median") is None else f"{s['median']:.1f} / {s['p99']:.1f} µs per step"

    cols = []
    if with_paper:
        for name, v in PAPER_TABLE1.items():
            cols.append(
                (
                    name,
                    [v["MSE"], v["RMSE"], v["MAE"], "-", v["effort"], "-", v["time"], "≥ 0 (Fig. 4)", "0.2"],
                )
            )
    for r in reports:
        tau = r.get("max_abs_torque_nm")
        cols.append(
            (
                f"{r['controller']} (ours)",
                [
                    f(r["mse_m2"]),
                    f(r["rmse_m"]),
                    f(r["mae_m"]),
                    f(r["mae_axis_mean_m"]),
                    vec(r["control_effort"]),
                    f(r["rmse_ss_m"]),
                    step(r),
                    f(r["min_clearance_m"], 3),
                    f(max(tau), 3) if tau else "-",
                ],
            )
        )
    labels = [
        "MSE [m²]",
        "RMSE [m]",
        "MAE, 3-D [m]",
        "MAE, per-axis mean [m]",
        "Control effort (ours: RMS torque xyz) [N·m]",
        "RMSE after 5 s [m]",
        "Comp. time",
        "min clearance to the zones [m]",
        "max \\|torque\\| [N·m]",
    ]
    headers = ["Controller"] + [c[0] for c in cols]
    rows = [[lab] + [c[1][i] for c in cols] for i, lab in enumerate(labels)]
    return markdown_table(headers, rows)


def _log_dir(args) -> Path | None:
    """DIR/<UTC>-<mission> of --log-dir DIR (a new one per run, as `offboard run` makes)."""
    if args.log_dir is None:
        return None
    return new_run_dir(args.log_dir, load_sim_mission(args.mission, args.duration).name)


def run_compare(args, specs) -> int:
    faults, key = faults_and_key(args)
    log_dir = _log_dir(args)
    results = []
    for ctrl, preset in specs:
        config = SimConfig(
            mission=args.mission,
            controller=ctrl,
            preset=preset,
            attitude_controller=args.attitude_controller,
            dynamics=args.dynamics,
            profile=args.profile,
            seed=args.seed,
            disturbances=not args.no_disturbances,
            realtime=args.realtime,
            duration_s=args.duration,
            log_dir=(log_dir / f"{ctrl}-{preset}") if log_dir else None,
            overrides=parse_overrides(args.set),
            timeout_s=args.timeout,
            faults=faults,
            signing_key=key,
            mass_scale=args.mass_scale,
            wind_enu_m_s=tuple(args.wind_enu_m_s) if args.wind_enu_m_s else None,
            gcs_streams=not args.no_gcs_streams,
        )
        bar = None if args.quiet else ProgressBar(1.0, config.label, unit="s")
        results.append(
            run_sim(
                config,
                progress=bar,
                sitl_in=args.sitl_in,
                trim=not args.all_streams,
                pin_cpu=not args.no_pin_cpu,
            )
        )
        if bar:
            bar.close()
    reports = [r.report.to_dict() for r in results]
    if args.report:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(reports, indent=2) + "\n")
    if args.plot:
        first = results[0]
        plots.plot_flight(
            {r.report["controller"]: continuous_yaw(r.trace) for r in results},
            args.plot,
            zones=first.zones,
            limits=plots.PlotLimits(
                torque_limit_nm=first.torque_limit_nm, thrust_min_n=0.0, thrust_max_n=first.thrust_max_n
            ),
            title=f"{reports[0]['mission']}: "
            + " vs ".join(r["controller"] for r in reports)
            + f" ({args.dynamics}, seed {args.seed})",
        )
    if args.table:
        args.table.parent.mkdir(parents=True, exist_ok=True)
        args.table.write_text(table1_markdown(reports, reports[0]["mission"] == "paper") + "\n")
    if not args.quiet:
        print(table1(reports))
    failed = [r for r in reports if not r["completed"]]
    for r in failed:
        print(f"offboard sim: {r['controller']}: mission not completed: {r['exit_reason']}", file=sys.stderr)
    if log_dir is not None:
        print(f"offboard sim: logs in {log_dir}", file=sys.stderr)
    return 0 if not failed else 1


def run(args) -> int:
    if args.compare:
        return run_compare(args, parse_compare(args.compare))
    faults, key = faults_and_key(args)
    log_dir = _log_dir(args)
    config = SimConfig(
        mission=args.mission,
        controller=args.controller,
        preset=args.preset,
        attitude_controller=args.attitude_controller,
        dynamics=args.dynamics,
        seed=args.seed,
        profile=args.profile,
        disturbances=not args.no_disturbances,
        realtime=args.realtime,
        duration_s=args.duration,
        log_dir=log_dir,
        overrides=parse_overrides(args.set),
        timeout_s=args.timeout,
        faults=faults,
        signing_key=key,
        mass_scale=args.mass_scale,
        wind_enu_m_s=tuple(args.wind_enu_m_s) if args.wind_enu_m_s else None,
        gcs_streams=not args.no_gcs_streams,
    )
    bar = None if args.quiet else ProgressBar(1.0, "sim", unit="s")
    result = run_sim(
        config, progress=bar, sitl_in=args.sitl_in, trim=not args.all_streams, pin_cpu=not args.no_pin_cpu
    )
    if bar:
        bar.close()
    report = result.report.to_dict()
    if args.report:
        result.report.write(args.report)
    if args.plot:
        result.plot(args.plot)
    if not args.quiet:
        print(summary_table(report))
        if args.report:
            print(f"report: {args.report}")
        if args.plot:
            print(f"plot:   {args.plot}")
    if log_dir is not None:
        print(f"offboard sim: logs in {log_dir}", file=sys.stderr)
    if report["completed"]:
        return 0
    print(f"offboard sim: mission not completed: {report['exit_reason']}", file=sys.stderr)
    return 1
