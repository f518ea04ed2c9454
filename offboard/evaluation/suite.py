"""`offboard bench --suite`: every controller on every benchmark scenario, one table.

For each controller x scenario (hover step, helix 2 m/s, lemniscate 5 m/s, the two circles flown
on the real PX4, the waypoint mission with zones, a head-on approach, the paper scenario), one
lockstep `offboard sim` run (seed 0) on the plant profile (default px4-sih: PX4's SIH quad-X
with PX4's inner loop; runs of the paper preset fly the paper's plant with its disturbances and
gyro noise unless a profile is given); the report metrics in one table (Markdown and JSON), the
per-step controller cost beside the predictive controller's (ratio), the whole-loop lockstep
real-time factor, and the issue's targets checked one by one (met / missed by how much).

This is a benchmark, not a test: it prints numbers; nothing here asserts.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from offboard.evaluation.campaign import RunSpec, run_campaign, sim_worker
from offboard.evaluation.progress import ProgressBar
from offboard.evaluation.report import markdown_table, text_table

#: (scenario label, bundled mission name)
SCENARIOS: tuple[tuple[str, str], ...] = (
    ("hover step", "hover_step"),
    ("helix 2 m/s", "helix"),
    ("lemniscate 5 m/s", "lemniscate"),
    ("circle r 3 m, 2 m/s", "circle"),
    ("circle r 4 m, 4 m/s", "circle_fast"),
    ("waypoints + zones", "default"),
    ("head-on 5 m/s", "head_on"),
    ("paper scenario", "paper"),
)

#: what PX4's own position controller got on the real PX4 on the r = 3 m / 2 m/s circle
#: (docs/PX4-SIH-DYNAMICS.md: time-aligned RMSE over the steady window), m
PX4_NATIVE_CIRCLE_RMSE_M = 1.20

#: (row label, controller, preset); preset None: the one tuned for the plant profile (default on
#: px4-sih, idealised on paper; `offboard.control.params.resolve_preset_profile`)
CONTROLLERS: tuple[tuple[str, str, str | None], ...] = (
    ("predictive", "predictive", None),
    ("predictive (paper h, rho)", "predictive", "paper"),
    ("PX4-style cascade", "pid", None),
    ("SMPC", "smpc", None),
    ("linear MPC (OSQP)", "linear_mpc", None),
    ("NMPC (CasADi)", "nmpc", None),
)


def available_controllers() -> tuple[tuple[str, str, str | None], ...]:
    """CONTROLLERS without linear MPC when osqp is not installed, without the NMPC when casadi
    is not."""
    missing = {
        ctrl
        for ctrl, module in (("linear_mpc", "osqp"), ("nmpc", "casadi"))
        if importlib.util.find_spec(module) is None
    }
    return tuple(c for c in CONTROLLERS if c[1] not in missing)


@dataclass(frozen=True)
class Target:
    """One of the issue's targets: `value(rows)` -> measured, compared with `limit` by `op`."""

    name: str
    op: str  # "<=" or ">="
    limit: float
    value: Callable[[Mapping[tuple[str, str], Mapping[str, Any]]], float | None]


def row_value(rows, scenario, controller, key):
    r = rows.get((scenario, controller))
    return None if r is None else r.get(key)


def ratio(a, b):
    return None if a is None or b in (None, 0) else a / b


def _min_over(rows, key):
    vals = [r.get(key) for r in rows.values() if r.get(key) is not None]
    return min(vals) if vals else None


def _max_over(rows, key, controller=None):
    vals = [
        r.get(key)
        for (s, c), r in rows.items()
        if r.get(key) is not None and (controller is None or c == controller)
    ]
    return max(vals) if vals else None


TARGETS: tuple[Target, ...] = (
    Target(
        "whole-loop lockstep real-time factor (default mission, run alone)",
        ">=",
        20.0,
        lambda rows: row_value(rows, "real-time check", "predictive", "realtime_factor"),
    ),
    Target(
        "predictive steady-state RMSE, helix [m]",
        "<=",
        0.005,
        lambda rows: row_value(rows, "helix 2 m/s", "predictive", "rmse_ss_m"),
    ),
    Target(
        "predictive steady-state RMSE, lemniscate [m]",
        "<=",
        0.010,
        lambda rows: row_value(rows, "lemniscate 5 m/s", "predictive", "rmse_ss_m"),
    ),
    Target(
        "cascade / predictive steady-state RMSE, helix",
        ">=",
        10.0,
        lambda rows: ratio(
            row_value(rows, "helix 2 m/s", "PX4-style cascade", "rmse_ss_m"),
            row_value(rows, "helix 2 m/s", "predictive", "rmse_ss_m"),
        ),
    ),
    Target(
        "cascade / predictive steady-state RMSE, lemniscate",
        ">=",
        10.0,
        lambda rows: ratio(
            row_value(rows, "lemniscate 5 m/s", "PX4-style cascade", "rmse_ss_m"),
            row_value(rows, "lemniscate 5 m/s", "predictive", "rmse_ss_m"),
        ),
    ),
    Target(
        "predictive whole-run RMSE vs cascade, helix (1 - ratio)",
        ">=",
        0.30,
        lambda rows: (
            None
            if ratio(
                row_value(rows, "helix 2 m/s", "predictive", "rmse_m"),
                row_value(rows, "helix 2 m/s", "PX4-style cascade", "rmse_m"),
            )
            is None
            else 1.0
            - ratio(
                row_value(rows, "helix 2 m/s", "predictive", "rmse_m"),
                row_value(rows, "helix 2 m/s", "PX4-style cascade", "rmse_m"),
            )
        ),
    ),
    Target(
        "predictive whole-run RMSE vs cascade, lemniscate (1 - ratio)",
        ">=",
        0.30,
        lambda rows: (
            None
            if ratio(
                row_value(rows, "lemniscate 5 m/s", "predictive", "rmse_m"),
                row_value(rows, "lemniscate 5 m/s", "PX4-style cascade", "rmse_m"),
            )
            is None
            else 1.0
            - ratio(
                row_value(rows, "lemniscate 5 m/s", "predictive", "rmse_m"),
                row_value(rows, "lemniscate 5 m/s", "PX4-style cascade", "rmse_m"),
            )
        ),
    ),
    Target(
        "paper scenario min clearance, predictive [m]",
        ">=",
        0.0,
        lambda rows: row_value(rows, "paper scenario", "predictive", "min_clearance_m"),
    ),
    Target(
        "paper scenario whole-run RMSE, predictive [m]",
        "<=",
        3.5,
        lambda rows: row_value(rows, "paper scenario", "predictive", "rmse_m"),
    ),
    Target(
        "zone violation anywhere, predictive [s]",
        "<=",
        0.0,
        lambda rows: _max_over(rows, "zone_violation_s", "predictive"),
    ),
    # issue 10: on the PX4-faithful plant (the default profile)
    Target(
        "predictive steady-state RMSE, circle r 3 m 2 m/s [m]",
        "<=",
        0.030,
        lambda rows: row_value(rows, "circle r 3 m, 2 m/s", "predictive", "rmse_ss_m"),
    ),
    Target(
        "cascade / predictive steady-state RMSE, circle r 3 m",
        ">=",
        10.0,
        lambda rows: ratio(
            row_value(rows, "circle r 3 m, 2 m/s", "PX4-style cascade", "rmse_ss_m"),
            row_value(rows, "circle r 3 m, 2 m/s", "predictive", "rmse_ss_m"),
        ),
    ),
    Target(
        "predictive steady-state RMSE, circle r 4 m 4 m/s [m]",
        "<=",
        0.060,
        lambda rows: row_value(rows, "circle r 4 m, 4 m/s", "predictive", "rmse_ss_m"),
    ),
    Target(
        "cascade steady-state RMSE / PX4's own 1.20 m, circle r 3 m (0.7..1.3)",
        ">=",
        0.7,
        lambda rows: ratio(
            row_value(rows, "circle r 3 m, 2 m/s", "PX4-style cascade", "rmse_ss_m"), PX4_NATIVE_CIRCLE_RMSE_M
        ),
    ),
    Target(
        "cascade steady-state RMSE / PX4's own 1.20 m, circle r 3 m (upper)",
        "<=",
        1.3,
        lambda rows: ratio(
            row_value(rows, "circle r 3 m, 2 m/s", "PX4-style cascade", "rmse_ss_m"), PX4_NATIVE_CIRCLE_RMSE_M
        ),
    ),
    Target(
        "predictive max error, waypoints + zones [m]",
        "<=",
        0.5,
        lambda rows: row_value(rows, "waypoints + zones", "predictive", "max_error_m"),
    ),
    Target(
        "head-on min clearance, predictive [m]",
        ">=",
        0.0,
        lambda rows: row_value(rows, "head-on 5 m/s", "predictive", "min_clearance_m"),
    ),
)


def check_targets(
    rows: Mapping[tuple[str, str], Mapping[str, Any]], targets: Sequence[Target] = TARGETS
) -> list[dict[str, Any]]:
    """Each target with its measured value, met (bool or None if not measured) and the miss."""
    out: list[dict[str, Any]] = []
    for t in targets:
        v = t.value(rows)
        if v is None:
            out.append(
                {"target": t.name, "limit": f"{t.op} {t.limit:g}", "value": None, "met": None, "miss": None}
            )
            continue
        met = v <= t.limit if t.op == "<=" else v >= t.limit
        miss = 0.0 if met else abs(v - t.limit)
        out.append({"target": t.name, "limit": f"{t.op} {t.limit:g}", "value": v, "met": met, "miss": miss})
    return out


#: the targets table's columns (`target_cells`)
TARGET_HEADERS = ["target", "limit", "measured", "met", "missed by"]


def target_cells(targets: Sequence[Mapping]) -> list[list[Any]]:
    """Rows of the targets table for `check_targets`' output."""
    return [
        [
            t["target"],
            t["limit"],
            t["value"],
            "n/a" if t["met"] is None else ("yes" if t["met"] else "NO"),
            t["miss"],
        ]
        for t in targets
    ]


SUITE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("scenario", "scenario"),
    ("controller", "controller"),
    ("done", "completed"),
    ("RMSE [m]", "rmse_m"),
    ("RMSE>5s [m]", "rmse_ss_m"),
    ("MAE [m]", "mae_m"),
    ("max err [m]", "max_error_m"),
    ("min clear [m]", "min_clearance_m"),
    ("inside [s]", "zone_violation_s"),
    ("max abs torque [N m]", "max_abs_torque_max_nm"),
    ("RMS tau xyz [N m]", "control_effort"),
    ("step med/p99 [us]", "controller_step_us"),
    ("cost ratio", "cost_ratio"),
    ("solver fails", "solver_failures"),
    ("RTF", "realtime_factor"),
)


def suite_rows(
    specs: Sequence[tuple[str, str, RunSpec]], reports: Sequence[Mapping[str, Any]]
) -> dict[tuple[str, str], dict[str, Any]]:
    """{(scenario label, controller label): report + derived columns} in suite order."""
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    for (scen, ctrl, _), rep in zip(specs, reports):
        r = dict(rep)
        r["scenario"], r["controller"] = scen, ctrl
        tau = rep.get("max_abs_torque_nm")
        r["max_abs_torque_max_nm"] = max(tau) if tau else None
        solver = rep.get("solver")  # the NMPC's solver outcomes (null for the others)
        r["solver_failures"] = solver.get("failures") if isinstance(solver, Mapping) else None
        rows[(scen, ctrl)] = r
    for (scen, _ctrl), r in rows.items():
        base = rows.get((scen, "predictive"), {}).get("controller_step_us") or {}
        mine = r.get("controller_step_us") or {}
        r["cost_ratio"] = ratio(mine.get("median"), base.get("median"))
    return rows


def suite_tables(
    rows: Mapping[tuple[str, str], Mapping[str, Any]], targets: Sequence[Mapping]
) -> tuple[str, str]:
    """(terminal text, Markdown) for the metrics table and the targets table."""
    headers = [h for h, _ in SUITE_COLUMNS]
    cells = [[r.get(k) for _, k in SUITE_COLUMNS] for r in rows.values()]
    t_headers, t_cells = TARGET_HEADERS, target_cells(targets)
    text = text_table(headers, cells) + "\n\n" + text_table(t_headers, t_cells)
    md = markdown_table(headers, cells) + "\n\n" + markdown_table(t_headers, t_cells)
    return text, md


def run_suite(
    *,
    dynamics: str = "jsbsim",
    seed: int = 0,
    workers: int | None = None,
    scenarios: Sequence[tuple[str, str]] = SCENARIOS,
    controllers: Sequence[tuple[str, str, str | None]] | None = None,
    duration_s: float | None = None,
    on_done: Callable[[int, int], None] | None = None,
    out_dir: str | Path | None = None,
    profile: str | None = None,
) -> dict[str, Any]:
    """Run the suite on SITL plant `profile` (None: px4-sih, paper for the paper preset's
    runs); returns {rows, targets, text, markdown, wall_time_s}; writes suite.json and
    suite.md into `out_dir` when given."""
    controllers = tuple(controllers or available_controllers())
    specs = [
        (
            scen,
            label,
            RunSpec(
                mission=mission,
                controller=ctrl,
                preset=preset,
                dynamics=dynamics,
                seed=seed,
                disturbances=True,
                duration_s=duration_s,
                profile=profile,
            ),
        )
        for scen, mission in scenarios
        for label, ctrl, preset in controllers
    ]
    res = run_campaign([s for _, _, s in specs], workers=workers, worker=sim_worker, on_done=on_done)
    rows = suite_rows(specs, res.reports)
    # The real-time factor target is for the whole loop alone: the table's runs share the
    # cores with each other, so one more run of the waypoint mission goes alone, here.
    alone = sim_worker(RunSpec(mission="default", dynamics=dynamics, seed=seed, profile=profile))
    rows[("real-time check", "predictive")] = dict(
        alone,
        scenario="real-time check (alone)",
        controller="predictive",
        cost_ratio=None,
        max_abs_torque_max_nm=max(alone.get("max_abs_torque_nm") or [0.0]),
    )
    targets = check_targets(rows)
    text, md = suite_tables(rows, targets)
    out = {
        "rows": list(rows.values()),
        "targets": targets,
        "text": text,
        "markdown": md,
        "wall_time_s": res.wall_time_s,
        "dynamics": dynamics,
        "seed": seed,
        "profile": profile,
    }
    if out_dir is not None:
        d = Path(out_dir)
        d.mkdir(parents=True, exist_ok=True)
        (d / "suite.json").write_text(
            json.dumps({k: v for k, v in out.items() if k not in ("text", "markdown")}, indent=1) + "\n"
        )
        (d / "suite.md").write_text(md + "\n")
    return out


# ---------------------------------------------------------------------------------------------
# Command line (`offboard bench --suite`; the flag is added to offboard/commands/bench.py)
# ---------------------------------------------------------------------------------------------


def add_suite_arguments(parser) -> None:
    """The options of `offboard bench --suite` (added to the bench parser)."""
    g = parser.add_argument_group("closed-loop suite (--suite)")
    g.add_argument(
        "--suite",
        action="store_true",
        help="run the closed-loop benchmark suite instead of the per-step cases: "
        "every controller on hover step, helix 2 m/s, lemniscate 5 m/s, the two "
        "circles flown on the real PX4 (r 3 m at 2 m/s, r 4 m at 4 m/s), the "
        "waypoint mission with zones, a head-on approach and the paper scenario, "
        "in lockstep on the plant profile (default px4-sih); prints the metrics "
        "table, the "
        "per-step cost ratio to the predictive controller, the real-time factor "
        "and the targets met or missed",
    )
    g.add_argument(
        "--suite-out",
        default="bench-suite",
        metavar="DIR",
        help="where --suite writes suite.json and suite.md (default: bench-suite)",
    )
    g.add_argument(
        "--suite-dynamics",
        choices=("jsbsim", "rigid"),
        default="jsbsim",
        help="plant dynamics for --suite (default: jsbsim)",
    )
    g.add_argument(
        "--profile",
        choices=("px4-sih", "paper"),
        default=None,
        help="SITL plant profile for --suite: px4-sih (PX4's SIH quad-X, 1 kg, drag 1 N per "
        "m/s, PX4's inner loop) or paper (the paper's idealised 1.5 kg plant); "
        "default: px4-sih, paper for the paper-preset runs",
    )
    g.add_argument(
        "--suite-workers",
        type=int,
        default=None,
        metavar="N",
        help="worker processes for --suite (default: the CPU count)",
    )
    g.add_argument(
        "--px4-sitl",
        default=None,
        metavar="DIR",
        help="fly the suite on the real PX4 instead: DIR is the build/px4_sitl_default folder "
        "of a PX4 checkout built for SITL (README: 'Flying the real PX4'). Each scenario x "
        "controller (predictive, PX4-style cascade, PX4 (own controller): the reference as "
        "SET_POSITION_TARGET_LOCAL_NED at 50 Hz) is one run on a freshly started PX4 SITL with "
        "its SIH plant, in real time (~1-2 minutes each); errors against PX4's estimate "
        "(the report keys) and against the SIH ground truth (keys ending _truth_m); then the "
        "same rows on the bundled px4-sih plant and the table real | px4-sih | ratio; "
        "writes suite-px4.json / suite-px4.md into --suite-out",
    )
    g.add_argument(
        "--px4-instance",
        type=int,
        default=0,
        metavar="N",
        help="PX4 SITL instance for --px4-sitl (px4 -i N: offboard link UDP 14540+N, "
        "ground-station link 14550+N, system id N+1); default: 0",
    )
    g.add_argument(
        "--suite-scenarios",
        default=None,
        metavar="NAMES",
        help="comma list of scenario missions to fly (default: all: "
        + ",".join(m for _, m in SCENARIOS)
        + "); with --px4-sitl",
    )
    g.add_argument(
        "--suite-controllers",
        default=None,
        metavar="NAMES",
        help="comma list of controllers for --px4-sitl: predictive, pid (the PX4-style "
        "cascade), px4 (PX4's own position controller); default: all three",
    )
    g.add_argument(
        "--no-compare",
        action="store_true",
        help="with --px4-sitl: skip the bundled px4-sih runs and the comparison table",
    )
    g.add_argument(
        "--suite-duration",
        type=float,
        default=None,
        metavar="SECONDS",
        help="cut every scenario after this many simulated seconds (quick look)",
    )


def run_from_args(args) -> int:
    """`offboard bench --suite`: run, print the tables, write suite.json / suite.md."""
    controllers = available_controllers()
    n = len(SCENARIOS) * len(controllers)
    bar = ProgressBar(n, "suite", unit="runs")
    out = run_suite(
        dynamics=args.suite_dynamics,
        seed=0,
        workers=args.suite_workers,
        controllers=controllers,
        duration_s=args.suite_duration,
        on_done=lambda d, _n: bar.update(d),
        out_dir=args.suite_out,
        profile=getattr(args, "profile", None),
    )
    bar.close()
    print(out["text"])
    print(
        f"\n{n} runs (+ 1 alone for the real-time factor) in {out['wall_time_s']:.1f} s wall "
        f"(the run alone not included); {args.suite_out}/suite.md, "
        f"{args.suite_out}/suite.json",
        file=sys.stderr,
    )
    return 0
