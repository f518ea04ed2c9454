"""`sitl` command line: serve the SITL (default) or benchmark it (`sitl bench`)."""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
from collections.abc import Sequence

from offboard.errors import ConfigError, OffboardError
from offboard.link.signing import load_key
from sitl.bench import build_parser as build_bench_parser
from sitl.bench import main as bench_main
from sitl.disturbances import WindParams
from sitl.faults import parse_fault_flags
from sitl.params import INDEX, SPECS
from sitl.profiles import DEFAULT_PROFILE, PROFILES, check_profile, sim_config
from sitl.replay import build_parser as build_replay_parser
from sitl.replay import main as replay_main
from sitl.sensors import NO_NOISE, GyroNoiseParams
from sitl.server import Sitl, SitlConfig
from sitl.vehicle import load_vehicle_model

DESCRIPTION = """\
PX4-compatible SITL quadrotor over MAVLink/UDP. With no arguments it serves instance 0 like a
PX4 SITL: offboard/API link binds 127.0.0.1:14580 and sends to 14540, ground-station link binds
18570 and sends to 14550 (instance i adds i to every port and uses sysid i+1). Each link latches
the first client address it hears. Units: SI (m, s, N, N m), angles in rad unless a flag says deg.
`sitl bench --help` benchmarks the plant in lockstep; `sitl replay --help` replays a recorded PX4
setpoint stream and compares. Plant profile (--profile): px4-sih (default) is PX4's SIH quad-X with
PX4's inner loop; paper is the paper's idealised 1.5 kg plant with the predictive inner law."""


def _params(values: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in values:
        name, sep, val = item.partition("=")
        if not sep:
            raise ConfigError("--param", f"{item!r} is not NAME=VALUE", "e.g. --param COM_OF_LOSS_T=0.5")
        if name not in INDEX:
            raise ConfigError("--param", f"unknown parameter {name!r}", f"known: {', '.join(sorted(INDEX))}")
        try:
            v = float(val)
        except ValueError:
            raise ConfigError("--param", f"{name}: {val!r} is not a number") from None
        spec = SPECS[INDEX[name]]
        if not (spec.lo <= v <= spec.hi) or (spec.type == 6 and not v.is_integer()):
            raise ConfigError(
                "--param", f"{name} = {val} is out of range", f"{spec.doc}; allowed {spec.lo:g}..{spec.hi:g}"
            )
        out[name] = v
    return out


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("plant")
    g.add_argument(
        "--profile",
        default=DEFAULT_PROFILE,
        metavar="|".join(PROFILES),
        help="plant profile (default px4-sih): px4-sih = PX4's SIH quad-X (1 kg, 4 x 5 N rotors, drag "
        "1 N per m/s, angular damping 0.025 N m per rad/s, 50 ms rotor lag) flown by PX4's attitude/rate "
        "loops and allocator at 400 Hz, no paper disturbances; paper = the paper's 1.5 kg plant with the "
        "predictive inner law at 300 Hz. The flags below override the profile's values when given",
    )
    g.add_argument(
        "--dynamics",
        choices=("jsbsim", "rigid"),
        default="jsbsim",
        help="plant backend: JSBSim (default) or RK4 of the paper's eqs. 2-5",
    )
    g.add_argument(
        "--model",
        metavar="FILE",
        help="vehicle model TOML (mass_kg, inertia_kg_m2, hover_thrust, torque_max_nm, motor_tau_s, "
        "gear_height_m, drag_n_per_m_s, angular_damping_nm_per_rad_s, rotor_thrust_max_n, arm_length_m, "
        "rotor_yaw_torque_max_nm) replacing the profile's airframe; keys the file leaves out take the "
        "paper quadrotor's values (1.5 kg). Default: the profile's airframe (px4-sih: SIH's 1 kg "
        "quad-X; paper: the paper's 1.5 kg quadrotor)",
    )
    g.add_argument(
        "--inner-hz",
        type=float,
        default=None,
        help="inner (attitude) loop rate, Hz, >= 250 (profile default: 400 px4-sih, 300 paper)",
    )
    g.add_argument(
        "--attitude-controller",
        choices=("predictive", "px4"),
        default=None,
        help="inner loop: the paper's predictive law with the exact torque box or a PX4-style "
        "attitude/rate cascade (profile default: px4 for px4-sih, predictive for paper)",
    )
    g.add_argument(
        "--rho-s", type=float, default=0.2, help="predictive inner-loop horizon rho, s (default 0.2)"
    )
    g.add_argument(
        "--setpoint-derivatives",
        choices=("fd", "zero"),
        default="fd",
        help="xi_d derivatives for the predictive law: finite differences of the received setpoints "
        "extrapolated across the hold (default), or zero",
    )
    g.add_argument(
        "--no-disturbances",
        action="store_true",
        help="turn off the paper's thrust delta(t) and torque tau_d(t) disturbances (on in the paper "
        "profile, off in px4-sih)",
    )
    g.add_argument(
        "--no-gyro-noise", action="store_true", help="ideal gyro (default: ARW + bias instability + bias)"
    )
    g.add_argument(
        "--wind-enu-m-s",
        type=float,
        nargs=3,
        metavar=("E", "N", "U"),
        help="mean wind, m/s ENU: acts through the model's drag on airspeed (px4-sih: SIH's 1 N per "
        "m/s); a model without drag (paper) gets a linear drag of 0.25 N per m/s of airspeed for it",
    )
    g.add_argument(
        "--wind-gust-m-s", type=float, default=0.0, help="gust standard deviation, m/s (with wind)"
    )
    g.add_argument("--seed", type=int, default=0, help="seed of every random element (default 0)")
    g.add_argument(
        "--boot-s",
        type=float,
        default=3.0,
        help="simulated boot time with system_status UNINIT and arming refused, s (PX4: ~3)",
    )
    g.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a PX4 parameter at start, e.g. COM_OF_LOSS_T=0.5 or COM_OBL_RC_ACT=4 (repeatable)",
    )
    g = p.add_argument_group("fault injection (seeded by --seed; times are simulated seconds since boot)")
    g.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="inject a fault (repeatable). Wire faults on the offboard link, per direction "
        "(uplink = client->SITL, downlink = SITL->client, both = each): DIR.loss_pct (%%), "
        "DIR.latency_s, DIR.jitter_s (uniform 0..jitter, s), DIR.duplicate_pct, DIR.reorder_pct, "
        "DIR.reorder_hold_s. Plant faults: freeze_at_s + freeze_for_s (no telemetry but HEARTBEAT), "
        "gyro_bias_at_s + gyro_bias_step_rad_s=X,Y,Z (FLU), thrust_loss_at_s + thrust_loss_fraction "
        "(0.2 = -20 %%), gust_at_s + gust_enu_m_s=E,N,U + gust_duration_s (1-cos gust). "
        "E.g. --fault both.loss_pct=10 --fault both.jitter_s=0.02",
    )


def build_sim_config(args):
    profile = check_profile(getattr(args, "profile", "paper"))
    model = load_vehicle_model(args.model) if args.model else None
    wind = None
    if args.wind_enu_m_s is not None:
        if not all(math.isfinite(v) for v in args.wind_enu_m_s) or not (args.wind_gust_m_s >= 0):
            raise ConfigError("--wind-enu-m-s", "must be finite numbers, gusts >= 0")
        wind = WindParams(mean_enu_m_s=tuple(args.wind_enu_m_s), gust_sigma_m_s=args.wind_gust_m_s)
    faults = None
    if getattr(args, "fault", None):
        faults = parse_fault_flags(args.fault, seed=args.seed)
    return sim_config(
        profile,
        model=model,
        dynamics=args.dynamics,
        inner_hz=args.inner_hz,
        faults=faults,
        attitude_controller=args.attitude_controller,
        rho_s=args.rho_s,
        setpoint_derivatives=args.setpoint_derivatives,
        disturbances=False if args.no_disturbances else None,
        gyro=NO_NOISE if args.no_gyro_noise else GyroNoiseParams(),
        wind=wind,
        seed=args.seed,
        boot_s=args.boot_s,
        params=_params(args.param),
    )


def build_serve_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sitl", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    g = p.add_argument_group("links")
    g.add_argument(
        "--instance", type=int, default=0, help="PX4 instance i: ports + i, sysid i + 1 (default 0)"
    )
    g.add_argument("--bind-host", default="127.0.0.1", help="address the links bind (default loopback)")
    g.add_argument("--remote-host", default="127.0.0.1", help="where the links send before a client is heard")
    g.add_argument("--offboard-port", type=int, help="offboard link local port (default 14580 + i; 0 = free)")
    g.add_argument(
        "--offboard-remote-port", type=int, help="offboard link default remote port (default 14540 + i)"
    )
    g.add_argument(
        "--gcs-port", type=int, help="ground-station link local port (default 18570 + i; 0 = free)"
    )
    g.add_argument(
        "--gcs-remote-port", type=int, help="ground-station link default remote port (default 14550 + i)"
    )
    g = p.add_argument_group("clock")
    g.add_argument(
        "--clock",
        choices=("realtime", "lockstep"),
        default="realtime",
        help="realtime (with --speed) or lockstep: one control period per SET_ATTITUDE_TARGET",
    )
    g.add_argument("--speed", type=float, default=1.0, help="realtime speed factor (default 1)")
    g.add_argument(
        "--lockstep-period-s",
        type=float,
        default=0.01,
        help="control period advanced per setpoint, s; a whole number of inner steps (default 0.01)",
    )
    g.add_argument(
        "--lockstep-timeout-s",
        type=float,
        default=0.2,
        help="wall seconds without a setpoint after which lockstep runs at real time (default 0.2; "
        "before the first setpoint: without any datagram from a client)",
    )
    g.add_argument(
        "--home",
        type=float,
        nargs=3,
        metavar=("LAT_DEG", "LON_DEG", "ALT_M"),
        default=(47.397742, 8.545594, 488.0),
        help="home position (default PX4's Zurich SITL home)",
    )
    g.add_argument(
        "--signing-key",
        metavar="FILE",
        help="require MAVLink 2 signing on both links with the key in FILE (32 raw bytes, 64 hex digits, "
        "or a passphrase line -> sha256 as pymavlink/MAVProxy do); FILE must be mode 0600; unsigned, "
        "wrongly signed and replayed frames are dropped and counted; the key is never printed",
    )
    g.add_argument("-v", "--verbose", action="store_true", help="log STATUSTEXT and input problems to stderr")
    add_sim_arguments(p)
    return p


def build_sitl_config(args):
    lat, lon, alt = args.home
    if not (
        math.isfinite(lat)
        and -90 <= lat <= 90
        and math.isfinite(lon)
        and -180 <= lon <= 180
        and math.isfinite(alt)
    ):
        raise ConfigError("--home", f"{args.home} is not a valid LAT_DEG LON_DEG ALT_M")
    key = None
    if getattr(args, "signing_key", None):
        key = load_key(args.signing_key)
    return SitlConfig(
        sim=build_sim_config(args),
        instance=args.instance,
        bind_host=args.bind_host,
        signing_key=key,
        remote_host=args.remote_host,
        offboard_port=args.offboard_port,
        offboard_remote_port=args.offboard_remote_port,
        gcs_port=args.gcs_port,
        gcs_remote_port=args.gcs_remote_port,
        clock=args.clock,
        speed=args.speed,
        lockstep_period_s=args.lockstep_period_s,
        lockstep_timeout_s=args.lockstep_timeout_s,
        home_lat_deg=lat,
        home_lon_deg=lon,
        home_alt_m=alt,
    )


def serve(argv: Sequence[str]) -> int:
    args = build_serve_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr, format="sitl: %(message)s"
    )
    sitl = Sitl(build_sitl_config(args)).start()
    print(sitl.ready_line(), flush=True)

    def _term(signum, frame):
        sitl.request_stop()

    signal.signal(signal.SIGTERM, _term)
    # Ctrl-C / `kill -INT` stop it too when started in the background (the shell hands it SIGINT
    # ignored, and Python then installs no KeyboardInterrupt handler of its own)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        sitl.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        sitl.stop()
    return 0


#: `sitl WORD ...` runs SUBCOMMANDS[WORD] on the rest; anything else serves (`build_serve_parser`).
SUBCOMMANDS = {"bench": bench_main, "replay": replay_main}


def command_parsers() -> dict[str, argparse.ArgumentParser]:
    """Every `sitl` command line by its command ("sitl", "sitl bench", "sitl replay"): what
    `main` parses, and what the docs' CLI reference and tests/test_docs.py read."""
    return {
        "sitl": build_serve_parser(),
        "sitl bench": build_bench_parser(),
        "sitl replay": build_replay_parser(),
    }


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] in SUBCOMMANDS:
            return SUBCOMMANDS[argv[0]](argv[1:])
        return serve(argv)
    except OffboardError as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
