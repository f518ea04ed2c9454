"""Campaigns: many closed-loop sims (scenarios x controllers x seeds x parameter grid) in
parallel worker processes, aggregated into one table.

Each run is an independent `offboard.evaluation.sim.run_sim` in its own worker process with its own
loopback ports (the sim picks free ports), so runs never collide. The aggregation is pure:
`aggregate(reports)` groups the report dicts by (mission, controller, preset, dynamics,
overrides) and computes, per group: runs, completed, RMSE mean / median / p95 / max, steady-state
RMSE mean / max, min clearance (worst over the group), total zone-violation time, max |torque|
(worst axis), mean real-time factor.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from offboard.control.params import resolve_preset_profile
from offboard.errors import ConfigError
from offboard.evaluation.engines import DEFAULT_MAX_RETRIES, failed_report, open_engine, require
from offboard.evaluation.plots import _pyplot
from offboard.evaluation.report import markdown_table, text_table
from offboard.evaluation.sim import SimConfig, run_sim
from sitl.faults import parse_fault_flags


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign (picklable; the worker turns it into a `SimConfig`)."""

    mission: str
    controller: str = "predictive"
    #: predictive-law preset; None: the one tuned for the profile (`offboard.evaluation.sim.resolve_preset_profile`)
    preset: str | None = None
    dynamics: str = "jsbsim"
    seed: int = 0
    disturbances: bool = True
    overrides: tuple[tuple[str, float], ...] = ()
    duration_s: float | None = None
    #: `--fault KEY=VALUE` items (`sitl.faults.parse_fault_flags`), seeded by the run's seed
    faults: tuple[str, ...] = ()
    #: SITL plant profile (`--profile`, sitl.profiles); None: px4-sih, paper under preset paper
    profile: str | None = None
    #: fleets (a fleet file or `encounters` as the mission): keep separation inside the law
    #: (False: `--no-deconfliction`, traffic ignored)
    deconfliction: bool = True
    #: False (`--no-gcs-streams`): the SITLs' ground-station links stream only HEARTBEAT; not
    #: part of the run's key (`spec_key`): the flight and its report are the same
    gcs_streams: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "preset", resolve_preset_profile(self.preset, self.profile)[0])

    def group_key(self) -> tuple:
        return (
            self.mission,
            self.controller,
            self.preset,
            self.dynamics,
            self.disturbances,
            self.overrides,
            self.profile,
            self.deconfliction,
        )

    def fault_config(self):
        """The run's `FaultConfig` (None without faults); fault randomness follows `seed`."""
        if not self.faults:
            return None
        return parse_fault_flags(list(self.faults), seed=self.seed)


def parse_seeds(text: str) -> list[int]:
    """`"100"` -> 0..99; `"5:10"` -> 5..9; `"1,4,9"` -> those."""
    text = text.strip()
    try:
        if ":" in text:
            a, b = text.split(":", 1)
            seeds = list(range(int(a), int(b)))
        elif "," in text:
            seeds = [int(s) for s in text.split(",") if s.strip()]
        else:
            seeds = list(range(int(text)))
    except ValueError:
        raise ConfigError(
            "--seeds", f"cannot read {text!r}", "give a count (100), a range (5:10) or a list (1,4,9)"
        ) from None
    if not seeds:
        raise ConfigError("--seeds", f"{text!r} selects no seed", "give at least one seed")
    return seeds


def parse_grid(items: Sequence[str]) -> list[tuple[tuple[str, float], ...]]:
    """`["h_s=0.5,0.7", "rho_s=0.2"]` -> the cartesian product as override tuples."""
    axes: list[list[tuple[str, float]]] = []
    for item in items:
        if "=" not in item:
            raise ConfigError("--grid", f"{item!r} is not KEY=V1,V2,...", "e.g. --grid h_s=0.5,0.7")
        key, values = item.split("=", 1)
        key = key.strip()
        try:
            vals = [float(v) for v in values.split(",") if v.strip()]
        except ValueError:
            raise ConfigError("--grid", f"{item!r}: values must be numbers", "e.g. h_s=0.5,0.7") from None
        if not key or not vals:
            raise ConfigError("--grid", f"{item!r} has no key or no values", "e.g. h_s=0.5,0.7")
        axes.append([(key, v) for v in vals])
    if not axes:
        return [()]
    return [tuple(combo) for combo in itertools.product(*axes)]


def expand(
    missions: Sequence[str],
    controllers: Sequence[str],
    seeds: Sequence[int],
    *,
    grid: Sequence[tuple[tuple[str, float], ...]] = ((),),
    preset: str | None = None,
    dynamics: str = "jsbsim",
    disturbances: bool = True,
    duration_s: float | None = None,
    faults: Sequence[str] = (),
    profile: str | None = None,
    deconfliction: bool = True,
    gcs_streams: bool = True,
) -> list[RunSpec]:
    """Every combination, seeds innermost; `faults` (--fault items) and the plant `profile`
    apply to every run."""
    return [
        RunSpec(
            mission=m,
            controller=c,
            preset=preset,
            dynamics=dynamics,
            seed=s,
            disturbances=disturbances,
            overrides=g,
            duration_s=duration_s,
            faults=tuple(faults),
            profile=profile,
            deconfliction=deconfliction,
            gcs_streams=gcs_streams,
        )
        for m in missions
        for c in controllers
        for g in grid
        for s in seeds
    ]


def fleet_worker(spec: RunSpec) -> dict[str, Any]:
    """Fly one fleet (a fleet file, or the encounter `offboard.mission.encounters` draws from the
    seed) and return its report with the campaign's per-run keys: rmse_m (the vehicles' mean),
    min_clearance_m (their worst), realtime_factor, and the fleet's min_margin_m,
    separation_losses and delay_max_s / delays_s (each vehicle against its mission alone)."""
    import tempfile  # lazy: fleets only

    from offboard.evaluation.fleet import FleetRun, run_fleet  # lazy: fleets only
    from offboard.mission.encounters import ENCOUNTERS, encounter_fleet  # lazy: fleets only
    from offboard.mission.fleet import load_fleet  # lazy: fleets only

    with tempfile.TemporaryDirectory(prefix="offboard-fleet-") as tmp:
        fleet = encounter_fleet(spec.seed, tmp) if spec.mission == ENCOUNTERS else load_fleet(spec.mission)
        # without deconfliction the flight only shows the losses: no delays to measure
        run = FleetRun(
            profile=spec.profile,
            seed=spec.seed,
            deconfliction=spec.deconfliction,
            solo=spec.deconfliction,
            gcs_streams=spec.gcs_streams,
        )
        rep = run_fleet(fleet, run).report
    vs = list(rep["vehicles"].values())
    rmse = [v["rmse_m"] for v in vs if v["rmse_m"] is not None]
    clear = [v["min_clearance_m"] for v in vs if v["min_clearance_m"] is not None]
    delays = [v["delay_s"] for v in vs if v["delay_s"] is not None]
    return {
        **rep,
        "mission": spec.mission,
        "controller": spec.controller,
        "preset": spec.preset,
        "dynamics": spec.dynamics,
        "overrides": dict(spec.overrides),
        "rmse_m": float(np.mean(rmse)) if rmse else None,
        "min_clearance_m": min(clear) if clear else None,
        "zone_violation_s": 0.0,
        "delays_s": delays,
        "delay_max_s": max(delays) if delays else None,
        "vehicles_n": len(vs),
    }


def _is_fleet(mission: str) -> bool:
    from offboard.mission.encounters import ENCOUNTERS  # lazy: start-up time
    from offboard.mission.fleet import is_fleet_file  # lazy: start-up time

    return mission == ENCOUNTERS or is_fleet_file(mission)


def sim_worker(spec: RunSpec) -> dict[str, Any]:
    """Run one closed-loop sim for `spec` and return its report dict (in a worker process); a
    fleet file or `encounters` as the mission flies a fleet (`fleet_worker`)."""
    if _is_fleet(spec.mission):
        return fleet_worker(spec)

    cfg = SimConfig(
        mission=spec.mission,
        controller=spec.controller,
        preset=spec.preset,
        dynamics=spec.dynamics,
        seed=spec.seed,
        disturbances=spec.disturbances,
        overrides=dict(spec.overrides),
        duration_s=spec.duration_s,
        faults=spec.fault_config(),
        profile=spec.profile,
        gcs_streams=spec.gcs_streams,
    )
    # One SITL thread inside the worker: the campaign's parallelism is the worker processes.
    result = run_sim(cfg, sitl_in="thread")
    out = result.report.to_dict()
    out["preset"] = spec.preset
    out["overrides"] = dict(spec.overrides)
    # control steps whose no-fly-zone constraints the controller reported infeasible (the
    # daemon's records over the whole flight; `offboard tune` requires none)
    out["infeasible_steps"] = int(sum(1 for r in result.daemon_result.records if r.infeasible))
    return out


def _failed_report(spec: RunSpec, exc: BaseException) -> dict[str, Any]:
    return failed_report(spec, f"{type(exc).__name__}: {exc}")


@dataclass
class CampaignResult:
    specs: list[RunSpec]
    reports: list[dict[str, Any]]
    wall_time_s: float
    workers: int
    rows: list[dict[str, Any]] = field(default_factory=list)
    #: "local" or "ray"
    engine: str = "local"
    #: runs taken from a `--resume`d store instead of run again
    reused: int = 0


#: The per-run results file in a campaign's --out: one JSON line per finished run, appended (and
#: flushed to disk) as each run finishes, so a killed campaign loses no finished run.
RUNS_FILE = "campaign-runs.jsonl"


def spec_key(spec: RunSpec) -> str:
    """The inputs a run's report depends on, as one JSON string: every RunSpec field, and for a
    mission file the SHA-256 of its text (an edited file is a different run)."""
    data = dataclasses.asdict(spec)
    del data["gcs_streams"]  # how fast, not what: the same report either way
    path = Path(spec.mission)
    data["mission_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None
    return json.dumps(data, sort_keys=True, default=list)


def is_engine_failure(report: Mapping[str, Any]) -> bool:
    """A run that produced no report (it raised, or its worker died): `--resume` runs it again."""
    return str(report.get("exit_reason", "")).startswith("error: ")


class RunStore:
    """`RUNS_FILE` in `out_dir`. `resume` False starts it empty; True reads the runs already
    there (a torn last line from a kill is skipped) and `get(spec)` returns the report of a run
    with the same inputs (`spec_key`), except runs that produced no report."""

    def __init__(self, out_dir: str | Path, resume: bool = False) -> None:
        self.path = Path(out_dir) / RUNS_FILE
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._done: dict[str, dict[str, Any]] = {}
        if resume and self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    item = json.loads(line)
                    key, report = item["key"], item["report"]
                except (ValueError, KeyError, TypeError):
                    continue
                if is_engine_failure(report):
                    self._done.pop(key, None)
                else:
                    self._done[key] = report
        elif not resume:
            self.path.write_text("")

    def __len__(self) -> int:
        return len(self._done)

    def get(self, spec: RunSpec) -> dict[str, Any] | None:
        return self._done.get(spec_key(spec))

    def add(self, spec: RunSpec, report: Mapping[str, Any]) -> None:
        key = spec_key(spec)
        with self.path.open("a") as fh:
            fh.write(json.dumps({"key": key, "report": report}) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        if not is_engine_failure(report):
            self._done[key] = dict(report)


def run_campaign(
    specs: Sequence[RunSpec],
    *,
    workers: int | None = None,
    worker: Callable[[RunSpec], dict[str, Any]] = sim_worker,
    on_done: Callable[[int, int], None] | None = None,
    clock: Callable[[], float] | None = None,
    engine: Any = "local",
    address: str | None = None,
    max_retries: int | None = None,
    store: RunStore | None = None,
    on_result: Callable[[RunSpec, dict[str, Any]], None] | None = None,
    pin_cpus: bool = True,
) -> CampaignResult:
    """Run `specs` on an engine (`offboard.evaluation.engines`: "local", a process pool of `workers`
    processes, default the CPU count; "ray", Ray tasks, `address` as `--address`; or an engine
    already entered); reports come back in spec order.

    A run that raises becomes a report with completed = False and the exception as exit_reason;
    the campaign goes on. With a `store`, runs it already has are reused and not run again, and
    every run is added to it as it finishes. `on_done(done, total)` counts the runs actually
    run; `on_result(spec, report)` sees each of their reports as it arrives. `pin_cpus`: the
    local engine's workers each on a CPU of their own (`engines.LocalEngine`)."""
    clock = clock or time.monotonic
    t0 = clock()
    reports: list[dict[str, Any] | None] = [None] * len(specs)
    todo: list[int] = []
    for i, spec in enumerate(specs):
        old = store.get(spec) if store is not None else None
        if old is not None:
            reports[i] = old
        else:
            todo.append(i)
    reused = len(specs) - len(todo)
    done = 0

    def got(j: int, report: dict[str, Any]) -> None:
        nonlocal done
        i = todo[j]
        reports[i] = report
        if store is not None:
            store.add(specs[i], report)
        done += 1
        if on_result:
            on_result(specs[i], report)
        if on_done:
            on_done(done, len(todo))

    todo_specs = [specs[i] for i in todo]
    if isinstance(engine, str):
        eng = open_engine(
            engine,
            workers,
            address,
            DEFAULT_MAX_RETRIES if max_retries is None else max_retries,
            pin_cpus,
        )
        with eng:
            if todo_specs:
                eng.map(todo_specs, worker, got)
    else:
        eng = engine
        if todo_specs:
            eng.map(todo_specs, worker, got)
    final = [r for r in reports if r is not None]
    result = CampaignResult(
        specs=list(specs),
        reports=final,
        wall_time_s=clock() - t0,
        workers=eng.workers,
        engine=eng.name,
        reused=reused,
    )
    result.rows = aggregate(zip(specs, final))
    return result


def _vals(reports: Iterable[Mapping[str, Any]], key: str) -> np.ndarray:
    return np.array([float(r[key]) for r in reports if r.get(key) is not None], dtype=float)


def aggregate(pairs: Iterable[tuple[RunSpec, Mapping[str, Any]]]) -> list[dict[str, Any]]:
    """One row per group of runs that differ only by seed (see the module docstring)."""
    groups: dict[tuple, list[tuple[RunSpec, Mapping[str, Any]]]] = {}
    for spec, rep in pairs:
        groups.setdefault(spec.group_key(), []).append((spec, rep))
    rows = []
    for _key, members in groups.items():
        spec = members[0][0]
        reps = [r for _, r in members]
        rmse = _vals(reps, "rmse_m")
        ss = _vals(reps, "rmse_ss_m")
        clear = _vals(reps, "min_clearance_m")
        viol = _vals(reps, "zone_violation_s")
        rtf = _vals(reps, "realtime_factor")
        torques = [max(r["max_abs_torque_nm"]) for r in reps if r.get("max_abs_torque_nm")]
        rows.append(
            {
                "mission": spec.mission,
                "controller": spec.controller,
                "preset": spec.preset,
                "dynamics": spec.dynamics,
                "overrides": dict(spec.overrides),
                "runs": len(reps),
                "completed": int(sum(1 for r in reps if r.get("completed"))),
                "rmse_mean_m": float(np.mean(rmse)) if rmse.size else None,
                "rmse_median_m": float(np.median(rmse)) if rmse.size else None,
                "rmse_p95_m": float(np.percentile(rmse, 95)) if rmse.size else None,
                "rmse_max_m": float(np.max(rmse)) if rmse.size else None,
                "rmse_ss_mean_m": float(np.mean(ss)) if ss.size else None,
                "rmse_ss_max_m": float(np.max(ss)) if ss.size else None,
                "min_clearance_m": float(np.min(clear)) if clear.size else None,
                "zone_violation_s": float(np.sum(viol)) if viol.size else 0.0,
                "max_abs_torque_nm": float(max(torques)) if torques else None,
                "realtime_factor_mean": float(np.mean(rtf)) if rtf.size else None,
            }
        )
        margins = _vals(reps, "min_margin_m")
        if margins.size:  # fleets
            delays = np.array([d for r in reps for d in (r.get("delays_s") or ())], dtype=float)
            rows[-1].update(
                {
                    "min_margin_m": float(np.min(margins)),
                    "separation_losses": int(sum(int(r.get("separation_losses") or 0) for r in reps)),
                    "delay_median_s": float(np.median(delays)) if delays.size else None,
                    "delay_p95_s": float(np.percentile(delays, 95)) if delays.size else None,
                }
            )
    return rows


TABLE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("mission", "mission"),
    ("controller", "controller"),
    ("preset", "preset"),
    ("params", "overrides"),
    ("runs", "runs"),
    ("done", "completed"),
    ("RMSE mean [m]", "rmse_mean_m"),
    ("RMSE p95 [m]", "rmse_p95_m"),
    ("RMSE max [m]", "rmse_max_m"),
    ("RMSE>5s mean [m]", "rmse_ss_mean_m"),
    ("min clear [m]", "min_clearance_m"),
    ("inside [s]", "zone_violation_s"),
    ("max abs torque [N m]", "max_abs_torque_nm"),
    ("RTF", "realtime_factor_mean"),
)


def _cells(row: Mapping[str, Any]) -> list[Any]:
    out = []
    for _, key in TABLE_COLUMNS:
        v = row.get(key)
        if key == "overrides":
            v = ", ".join(f"{k}={x:g}" for k, x in v.items()) if v else "-"
        out.append(v)
    return out


#: the columns fleets add (`fleet_worker`)
FLEET_COLUMNS: tuple[tuple[str, str], ...] = (
    ("min margin [m]", "min_margin_m"),
    ("losses", "separation_losses"),
    ("delay median [s]", "delay_median_s"),
    ("delay p95 [s]", "delay_p95_s"),
)


def campaign_tables(rows: Sequence[Mapping[str, Any]]) -> tuple[str, str]:
    """(plain text for the terminal, Markdown) of the aggregated rows (with the fleet columns
    when a row is a fleet's)."""
    headers = [h for h, _ in TABLE_COLUMNS]
    cells = [_cells(r) for r in rows]
    if any("min_margin_m" in r for r in rows):
        headers += [h for h, _ in FLEET_COLUMNS]
        cells = [c + [r.get(k) for _, k in FLEET_COLUMNS] for c, r in zip(cells, rows)]
    return text_table(headers, cells), markdown_table(headers, cells)


def flatten_report(report: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested values as dotted columns: {"latency_ms": {"p99": x}} -> {"latency_ms.p99": x},
    lists by index ({"mae_axis_m": [a, b, c]} -> mae_axis_m.0 / .1 / .2); an empty mapping or
    list gives no column."""
    out: dict[str, Any] = {}
    for key, value in report.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten_report(value, name + "."))
        elif isinstance(value, (list, tuple)):
            out.update(flatten_report({str(i): v for i, v in enumerate(value)}, name + "."))
        else:
            out[name] = value
    return out


def write_parquet(reports: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """One row per run (column `run`: its index in the campaign), one column per flattened
    report metric (`flatten_report`; a metric a run lacks is null). Needs pyarrow (extra
    `cluster`)."""
    pa = require("pyarrow", "campaign.parquet")
    import pyarrow.parquet as pq  # optional (extra `cluster`): `require` above named the install

    flat = [flatten_report(r) for r in reports]
    names: dict[str, None] = {}
    for row in flat:
        names.update(dict.fromkeys(row))
    columns: dict[str, Any] = {"run": pa.array(list(range(len(flat))), type=pa.int64())}
    for name in names:
        values = [row.get(name) for row in flat]
        try:
            columns[name] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError):  # mixed kinds: keep as text
            columns[name] = pa.array([None if v is None else json.dumps(v) for v in values], type=pa.string())
    path = Path(path)
    pq.write_table(pa.table(columns), path)
    return path


#: (report key, axis label) of the panels of campaign.png
PLOT_METRICS: tuple[tuple[str, str], ...] = (
    ("rmse_m", "RMSE [m]"),
    ("rmse_ss_m", "steady-state RMSE (after 5 s) [m]"),
    ("min_clearance_m", "min clearance to a zone [m]"),
)


def plot_campaign(reports: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """campaign.png: per controller x mission, box plots (with every run as a dot) of RMSE,
    steady-state RMSE and minimum clearance over the seeds. A group with no value of a metric
    (e.g. clearance on a mission without zones) gets an empty slot. Needs matplotlib."""
    plt = _pyplot()
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in reports:
        groups.setdefault((str(r.get("controller")), str(r.get("mission"))), []).append(r)
    labels = [f"{c}\n{m}" for c, m in groups]
    fig, axes = plt.subplots(1, len(PLOT_METRICS), figsize=(4.5 * len(PLOT_METRICS) + 0.6 * len(groups), 4.2))
    rng = np.random.default_rng(0)  # jitter of the dots only
    for ax, (key, label) in zip(axes, PLOT_METRICS):
        data = [[float(r[key]) for r in reps if r.get(key) is not None] for reps in groups.values()]
        pos = list(range(1, len(data) + 1))
        present = [(p, d) for p, d in zip(pos, data) if d]
        if present:
            ax.boxplot(
                [d for _, d in present], positions=[p for p, _ in present], widths=0.5, showfliers=False
            )
            for p, d in present:
                ax.plot(
                    p + rng.uniform(-0.12, 0.12, len(d)), d, ".", color="tab:blue", alpha=0.5, markersize=4
                )
        if key == "min_clearance_m":
            ax.axhline(0.0, color="tab:red", linestyle="--", linewidth=1)
        ax.set_xticks(pos)
        ax.set_xticklabels(labels, fontsize=8)
        ax.set_xlim(0.5, len(pos) + 0.5)
        ax.set_ylabel(label)
        ax.grid(True, axis="y", alpha=0.3)
    n = max((len(v) for v in groups.values()), default=0)
    fig.suptitle(f"campaign: distribution over seeds ({n} runs per group)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_delays(reports: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """campaign-delays.png: the fleets' delays (each vehicle's completion time minus that of its
    mission flown alone), a histogram over every vehicle of every run. Needs matplotlib."""
    plt = _pyplot()
    delays = [float(d) for r in reports for d in (r.get("delays_s") or ())]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.hist(delays, bins=min(40, max(5, len(delays) // 5)), color="tab:blue", alpha=0.8)
    ax.set_xlabel("delay against the mission flown alone [s]")
    ax.set_ylabel("vehicles")
    losses = sum(int(r.get("separation_losses") or 0) for r in reports)
    done = sum(1 for r in reports if r.get("completed"))
    ax.set_title(
        f"{len(reports)} fleets: {done} completed, {losses} separation loss{'' if losses == 1 else 'es'}"
    )
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_outputs(result: CampaignResult, out_dir: str | Path) -> dict[str, Any]:
    """campaign.json (every report + rows), campaign.md (the table) in `out_dir`; and, when
    their packages are installed, campaign.parquet (pyarrow) and campaign.png (matplotlib).
    A missing package skips its file: `skipped` in the returned dict names why."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _, md = campaign_tables(result.rows)
    paths: dict[str, Any] = {"json": out / "campaign.json", "markdown": out / "campaign.md"}
    paths["json"].write_text(
        json.dumps(
            {
                "wall_time_s": result.wall_time_s,
                "workers": result.workers,
                "engine": result.engine,
                "reused": result.reused,
                "rows": result.rows,
                "reports": result.reports,
            },
            indent=1,
        )
        + "\n"
    )
    paths["markdown"].write_text(md + "\n")
    skipped: list[str] = []
    outputs: list[tuple[str, str, Callable[..., Path]]] = [
        ("parquet", "campaign.parquet", write_parquet),
        ("png", "campaign.png", plot_campaign),
    ]
    if any(r.get("delays_s") for r in result.reports):
        outputs.append(("delays_png", "campaign-delays.png", plot_delays))
    for key, name, fn in outputs:
        try:
            paths[key] = fn(result.reports, out / name)
        except ConfigError as exc:
            skipped.append(f"{name}: {exc}")
    if skipped:
        paths["skipped"] = skipped
    return paths
