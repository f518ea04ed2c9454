"""`offboard bench --suite --px4-sitl DIR`: the suite flown on the real PX4, and the bundled
plant's figures beside it.

Each scenario x controller is one run on a freshly started PX4 SITL (SIH, real time; see
`offboard.evaluation.px4_run`), in order, with a progress bar: the same report keys and table as
the bundled suite, with the row "PX4 (own controller)" (the reference as
SET_POSITION_TARGET_LOCAL_NED at 50 Hz: what a PX4 user flies without this project) and the
ground-truth columns (`*_truth_m`). Then, unless `compare=False`, the same rows on the bundled
px4-sih profile (lockstep, seed 0) and the comparison table real | px4-sih | ratio, where the
px4-sih counterpart of "PX4 (own controller)" is the PX4-style cascade (PX4's PositionControl,
`offboard.control.baselines.px4`). The targets of the real-PX4 issue are checked one by one.

A benchmark: it prints and writes numbers; nothing here asserts.
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from offboard.errors import ConfigError
from offboard.evaluation.campaign import RunSpec
from offboard.evaluation.engines import failed_report
from offboard.evaluation.progress import ProgressBar
from offboard.evaluation.px4_run import PX4_OWN, fly_px4
from offboard.evaluation.px4_sitl import check_build_dir, check_instance
from offboard.evaluation.report import markdown_table, text_table
from offboard.evaluation.suite import (
    SCENARIOS,
    TARGET_HEADERS,
    Target,
    check_targets,
    ratio,
    row_value,
    run_suite,
    target_cells,
)

#: (row label, controller, preset) flown on the real PX4
PX4_CONTROLLERS: tuple[tuple[str, str, str | None], ...] = (
    ("predictive", "predictive", None),
    ("PX4-style cascade", "pid", None),
    ("PX4 (own controller)", PX4_OWN, None),
)
#: the bundled-plant row a real row is compared with
COUNTERPART = {
    "predictive": "predictive",
    "PX4-style cascade": "PX4-style cascade",
    "PX4 (own controller)": "PX4-style cascade",
}

COLUMNS: tuple[tuple[str, str], ...] = (
    ("scenario", "scenario"),
    ("controller", "controller"),
    ("done", "completed"),
    ("RMSE [m]", "rmse_m"),
    ("RMSE>5s [m]", "rmse_ss_m"),
    ("max err [m]", "max_error_m"),
    ("min clear [m]", "min_clearance_m"),
    ("inside [s]", "zone_violation_s"),
    ("RMSE>5s truth [m]", "rmse_ss_truth_m"),
    ("max err truth [m]", "max_error_truth_m"),
    ("min clear truth [m]", "min_clearance_truth_m"),
    ("est. err truth [m]", "estimate_error_rms_truth_m"),
    ("step med/p99 [us]", "controller_step_us"),
    ("latency med/p99 [ms]", "latency_ms"),
)

#: metrics compared real vs px4-sih
COMPARED = (("RMSE>5s", "rmse_ss_m"), ("max err", "max_error_m"), ("min clear", "min_clearance_m"))


def px4_commit(build_dir: str | Path) -> str | None:
    """PX4's git commit of the build (its generated build_git_version.h), or None."""
    header = Path(build_dir) / "src" / "lib" / "version" / "build_git_version.h"
    try:
        m = re.search(r'PX4_GIT_VERSION_STR\s+"([0-9a-f]+)"', header.read_text())
    except OSError:
        return None
    return m.group(1) if m else None


def _within(rows, sim_rows, scen, ctrl, sim_ctrl, key):
    """px4-sih / real for one metric (the +-30 % targets)."""
    return ratio(row_value(sim_rows, scen, sim_ctrl, key), row_value(rows, scen, ctrl, key))


def _ratio_of(
    sim_rows: Mapping, scen: str, ctrl: str, sim_ctrl: str, key: str
) -> Callable[[Mapping], float | None]:
    def value(rows: Mapping) -> float | None:
        return _within(rows, sim_rows, scen, ctrl, sim_ctrl, key)

    return value


def px4_targets(rows: Mapping, sim_rows: Mapping) -> list[Target]:
    """The real-PX4 issue's targets (values from `rows`, the real runs, and `sim_rows`)."""
    c3, c4, dm = "circle r 3 m, 2 m/s", "circle r 4 m, 4 m/s", "waypoints + zones"
    own, pred, casc = "PX4 (own controller)", "predictive", "PX4-style cascade"
    t = [
        Target(f"{c3}: predictive RMSE>5s [m]", "<=", 0.040, lambda r: row_value(r, c3, pred, "rmse_ss_m")),
        Target(
            f"{c3}: PX4 own / predictive RMSE>5s",
            ">=",
            20.0,
            lambda r: ratio(row_value(r, c3, own, "rmse_ss_m"), row_value(r, c3, pred, "rmse_ss_m")),
        ),
        Target(f"{c4}: predictive RMSE>5s [m]", "<=", 0.060, lambda r: row_value(r, c4, pred, "rmse_ss_m")),
        Target(
            f"{c4}: PX4 own / predictive RMSE>5s",
            ">=",
            20.0,
            lambda r: ratio(row_value(r, c4, own, "rmse_ss_m"), row_value(r, c4, pred, "rmse_ss_m")),
        ),
        Target(
            f"{dm}: predictive completed (1 = yes)",
            ">=",
            1.0,
            lambda r: (
                None
                if row_value(r, dm, pred, "completed") is None
                else float(bool(row_value(r, dm, pred, "completed")))
            ),
        ),
        Target(
            f"{dm}: predictive max error [m]", "<=", 0.30, lambda r: row_value(r, dm, pred, "max_error_m")
        ),
        Target(
            f"{dm}: predictive min clearance [m]",
            ">=",
            1.0,
            lambda r: row_value(r, dm, pred, "min_clearance_m"),
        ),
        Target(
            "head-on 5 m/s: predictive min clearance [m]",
            ">=",
            0.0,
            lambda r: row_value(r, "head-on 5 m/s", pred, "min_clearance_m"),
        ),
        Target(
            "paper scenario: predictive min clearance [m]",
            ">=",
            0.0,
            lambda r: row_value(r, "paper scenario", pred, "min_clearance_m"),
        ),
    ]
    for scen, ctrl, sim_ctrl, key, what in (
        (c3, pred, pred, "rmse_ss_m", f"{c3}: predictive"),
        (c4, pred, pred, "rmse_ss_m", f"{c4}: predictive"),
        (c3, own, casc, "rmse_ss_m", f"{c3}: cascade (px4-sih) vs PX4 own (real)"),
        (c4, own, casc, "rmse_ss_m", f"{c4}: cascade (px4-sih) vs PX4 own (real)"),
        (dm, pred, pred, "max_error_m", f"{dm}: predictive max error"),
    ):
        for op, lim in ((">=", 0.7), ("<=", 1.3)):
            t.append(
                Target(
                    f"{what}, px4-sih / real ({'lower' if op == '>=' else 'upper'})",
                    op,
                    lim,
                    _ratio_of(sim_rows, scen, ctrl, sim_ctrl, key),
                )
            )
    return t


def comparison_rows(rows: Mapping, sim_rows: Mapping) -> list[list[Any]]:
    """[scenario, real controller, metric, real, px4-sih (counterpart), ratio] per metric."""
    out = []
    for (scen, ctrl), r in rows.items():
        sim_ctrl = COUNTERPART.get(ctrl, ctrl)
        s = sim_rows.get((scen, sim_ctrl))
        if s is None:
            continue
        for label, key in COMPARED:
            a, b = r.get(key), s.get(key)
            if a is None and b is None:
                continue
            out.append(
                [scen, ctrl if sim_ctrl == ctrl else f"{ctrl} vs {sim_ctrl}", label, a, b, ratio(b, a)]
            )
    return out


def _tables(rows, sim_rows, targets) -> tuple[str, str]:
    headers = [h for h, _ in COLUMNS]
    cells = [[r.get(k) for _, k in COLUMNS] for r in rows.values()]
    c_headers = [
        "scenario",
        "controller (real vs px4-sih)",
        "metric [m]",
        "real PX4",
        "px4-sih",
        "px4-sih / real",
    ]
    c_cells = comparison_rows(rows, sim_rows)
    t_headers, t_cells = TARGET_HEADERS, target_cells(targets)
    parts_text = [text_table(headers, cells)]
    parts_md = [markdown_table(headers, cells)]
    if c_cells:
        parts_text.append(text_table(c_headers, c_cells))
        parts_md.append(markdown_table(c_headers, c_cells))
    parts_text.append(text_table(t_headers, t_cells))
    parts_md.append(markdown_table(t_headers, t_cells))
    return "\n\n".join(parts_text), "\n\n".join(parts_md)


def select_scenarios(names: str | None) -> tuple[tuple[str, str], ...]:
    """SCENARIOS, or those whose mission names are in the comma list `names`."""
    if not names:
        return SCENARIOS
    wanted = [n.strip() for n in names.split(",") if n.strip()]
    known = {m: (label, m) for label, m in SCENARIOS}
    bad = [n for n in wanted if n not in known]
    if bad:
        raise ConfigError(
            "--suite-scenarios",
            f"unknown scenario {bad[0]!r}",
            "choose from " + ", ".join(m for _, m in SCENARIOS),
        )
    return tuple(known[n] for n in wanted)


def select_controllers(names: str | None) -> tuple[tuple[str, str, str | None], ...]:
    if not names:
        return PX4_CONTROLLERS
    wanted = [n.strip() for n in names.split(",") if n.strip()]
    known = {c: (label, c, p) for label, c, p in PX4_CONTROLLERS}
    bad = [n for n in wanted if n not in known]
    if bad:
        raise ConfigError(
            "--suite-controllers",
            f"unknown controller {bad[0]!r}",
            "choose from " + ", ".join(c for _, c, _ in PX4_CONTROLLERS),
        )
    return tuple(known[n] for n in wanted)


def run_px4_suite(
    build_dir: str | Path,
    *,
    instance: int = 0,
    scenarios: Sequence[tuple[str, str]] = SCENARIOS,
    controllers: Sequence[tuple[str, str, str | None]] = PX4_CONTROLLERS,
    compare: bool = True,
    out_dir: str | Path | None = None,
    on_done: Callable[[int, int], None] | None = None,
    overrides: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """Fly the suite on the real PX4 (and the bundled plant unless `compare` is False)."""
    build = check_build_dir(build_dir)
    check_instance(instance)
    out_path = Path(out_dir) if out_dir is not None else None
    specs = [
        (
            scen,
            label,
            RunSpec(
                mission=mission,
                controller=ctrl,
                preset=preset,
                overrides=tuple((overrides or {}).items()) if ctrl == "predictive" else (),
            ),
        )
        for scen, mission in scenarios
        for label, ctrl, preset in controllers
    ]
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    for i, (scen, label, spec) in enumerate(specs):
        log_dir = out_path / "runs" / f"{spec.mission}-{spec.controller}" if out_path is not None else None
        try:
            rep = fly_px4(spec, build, instance, log_dir=log_dir)
        except Exception as exc:  # one failed run is a row that says why; the suite goes on
            rep = failed_report(spec, f"{type(exc).__name__}: {exc}")
        rep = dict(rep, scenario=scen, controller=label)
        rows[(scen, label)] = rep
        if on_done is not None:
            on_done(i + 1, len(specs))
    sim_rows: dict[tuple[str, str], dict[str, Any]] = {}
    if compare:
        sim_ctrls = {COUNTERPART[label] for _, label, _ in specs}
        wanted = tuple(
            c
            for c in (("predictive", "predictive", None), ("PX4-style cascade", "pid", None))
            if c[0] in sim_ctrls
        )
        sim = run_suite(scenarios=scenarios, controllers=wanted, profile="px4-sih")
        sim_rows = {
            (r["scenario"], r["controller"]): r
            for r in sim["rows"]
            if r["scenario"] != "real-time check (alone)"
        }
    targets = check_targets(rows, px4_targets(rows, sim_rows))
    text, md = _tables(rows, sim_rows, targets)
    out = {
        "rows": list(rows.values()),
        "px4_sih_rows": list(sim_rows.values()),
        "targets": targets,
        "text": text,
        "markdown": md,
        "px4_commit": px4_commit(build),
        "build_dir": str(build),
    }
    if out_path is not None:
        out_path.mkdir(parents=True, exist_ok=True)
        (out_path / "suite-px4.json").write_text(
            json.dumps({k: v for k, v in out.items() if k not in ("text", "markdown")}, indent=1, default=str)
            + "\n"
        )
        head = f"PX4 {out['px4_commit'] or '(commit unknown)'}, SITL with SIH, {build}\n\n"
        (out_path / "suite-px4.md").write_text(head + md + "\n")
    return out


def run_from_args(args: Any) -> int:
    """`offboard bench --suite --px4-sitl DIR`."""
    scenarios = select_scenarios(getattr(args, "suite_scenarios", None))
    controllers = select_controllers(getattr(args, "suite_controllers", None))
    n = len(scenarios) * len(controllers)
    bar = ProgressBar(n, "suite on PX4", unit="runs")
    out = run_px4_suite(
        args.px4_sitl,
        instance=args.px4_instance,
        scenarios=scenarios,
        controllers=controllers,
        compare=not args.no_compare,
        out_dir=args.suite_out,
        on_done=lambda d, _n: bar.update(d),
    )
    bar.close()
    print(f"PX4 {out['px4_commit'] or '(commit unknown)'} (SITL, SIH), {out['build_dir']}")
    print(out["text"])
    print(
        f"\n{n} runs on the real PX4; {args.suite_out}/suite-px4.md, {args.suite_out}/suite-px4.json",
        file=sys.stderr,
    )
    return 0
