"""Campaigns: many closed-loop sims (scenarios x controllers x seeds x parameter grid) in
parallel worker processes, aggregated into one table.

Each run is an independent `offboard.sim.run_sim` in its own worker process with its own
loopback ports (the sim picks free ports), so runs never collide. The aggregation is pure:
`aggregate(reports)` groups the report dicts by (mission, controller, preset, dynamics,
overrides) and computes, per group: runs, completed, RMSE mean / median / p95 / max, steady-state
RMSE mean / max, min clearance (worst over the group), total zone-violation time, max |torque|
(worst axis), mean real-time factor.
"""

from __future__ import annotations

import concurrent.futures as cf
import itertools
import json
import multiprocessing
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from offboard.errors import ConfigError
from offboard.report import markdown_table, text_table


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign (picklable; the worker turns it into a `SimConfig`)."""

    mission: str
    controller: str = "predictive"
    #: predictive-law preset; None: the one tuned for the profile (`offboard.sim.resolve_preset_profile`)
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

    def __post_init__(self) -> None:
        from offboard.control.params import resolve_preset_profile

        object.__setattr__(self, "preset", resolve_preset_profile(self.preset, self.profile)[0])

    def group_key(self) -> tuple:
        return (self.mission, self.controller, self.preset, self.dynamics, self.disturbances,
                self.overrides, self.profile)

    def fault_config(self):
        """The run's `FaultConfig` (None without faults); fault randomness follows `seed`."""
        if not self.faults:
            return None
        from sitl.faults import parse_fault_flags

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
        raise ConfigError("--seeds", f"cannot read {text!r}",
                          "give a count (100), a range (5:10) or a list (1,4,9)") from None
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
) -> list[RunSpec]:
    """Every combination, seeds innermost; `faults` (--fault items) and the plant `profile`
    apply to every run."""
    return [RunSpec(mission=m, controller=c, preset=preset, dynamics=dynamics, seed=s,
                    disturbances=disturbances, overrides=g, duration_s=duration_s,
                    faults=tuple(faults), profile=profile)
            for m in missions for c in controllers for g in grid for s in seeds]


def sim_worker(spec: RunSpec) -> dict[str, Any]:
    """Run one closed-loop sim for `spec` and return its report dict (in a worker process)."""
    from offboard.sim import SimConfig, run_sim

    cfg = SimConfig(mission=spec.mission, controller=spec.controller, preset=spec.preset,
                    dynamics=spec.dynamics, seed=spec.seed, disturbances=spec.disturbances,
                    overrides=dict(spec.overrides), duration_s=spec.duration_s,
                    faults=spec.fault_config(), profile=spec.profile)
    # One SITL thread inside the worker: the campaign's parallelism is the worker processes.
    result = run_sim(cfg, sitl_in="thread")
    out = result.report.to_dict()
    out["preset"] = spec.preset
    out["overrides"] = dict(spec.overrides)
    return out


def _failed_report(spec: RunSpec, exc: BaseException) -> dict[str, Any]:
    return {"completed": False, "exit_reason": f"error: {type(exc).__name__}: {exc}",
            "mission": spec.mission, "controller": spec.controller, "dynamics": spec.dynamics,
            "profile": spec.profile, "seed": spec.seed, "preset": spec.preset,
            "overrides": dict(spec.overrides)}


@dataclass
class CampaignResult:
    specs: list[RunSpec]
    reports: list[dict[str, Any]]
    wall_time_s: float
    workers: int
    rows: list[dict[str, Any]] = field(default_factory=list)


def run_campaign(
    specs: Sequence[RunSpec],
    *,
    workers: int | None = None,
    worker: Callable[[RunSpec], dict[str, Any]] = sim_worker,
    on_done: Callable[[int, int], None] | None = None,
    clock: Callable[[], float] | None = None,
) -> CampaignResult:
    """Run `specs` on `workers` processes (default: CPU count); reports come back in spec order.

    A run that raises becomes a report with completed = False and the exception as exit_reason;
    the campaign goes on."""
    import time

    clock = clock or time.monotonic
    workers = max(1, int(workers or os.cpu_count() or 1))
    t0 = clock()
    reports: list[dict[str, Any] | None] = [None] * len(specs)
    done = 0
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(worker, spec): i for i, spec in enumerate(specs)}
        for fut in cf.as_completed(futures):
            i = futures[fut]
            try:
                reports[i] = fut.result()
            except Exception as exc:  # noqa: BLE001 - one failed run must not end the campaign
                reports[i] = _failed_report(specs[i], exc)
            done += 1
            if on_done:
                on_done(done, len(specs))
    final = [r for r in reports if r is not None]
    result = CampaignResult(specs=list(specs), reports=final, wall_time_s=clock() - t0,
                            workers=workers)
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
    for key, members in groups.items():
        spec = members[0][0]
        reps = [r for _, r in members]
        rmse = _vals(reps, "rmse_m")
        ss = _vals(reps, "rmse_ss_m")
        clear = _vals(reps, "min_clearance_m")
        viol = _vals(reps, "zone_violation_s")
        rtf = _vals(reps, "realtime_factor")
        torques = [max(r["max_abs_torque_nm"]) for r in reps if r.get("max_abs_torque_nm")]
        rows.append({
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
        })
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


def campaign_tables(rows: Sequence[Mapping[str, Any]]) -> tuple[str, str]:
    """(plain text for the terminal, Markdown) of the aggregated rows."""
    headers = [h for h, _ in TABLE_COLUMNS]
    cells = [_cells(r) for r in rows]
    return text_table(headers, cells), markdown_table(headers, cells)


def write_outputs(result: CampaignResult, out_dir: str | Path) -> dict[str, Path]:
    """campaign.json (every report + rows), campaign.md (the table) in `out_dir`."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _, md = campaign_tables(result.rows)
    paths = {"json": out / "campaign.json", "markdown": out / "campaign.md"}
    paths["json"].write_text(json.dumps({
        "wall_time_s": result.wall_time_s, "workers": result.workers, "rows": result.rows,
        "reports": result.reports}, indent=1) + "\n")
    paths["markdown"].write_text(md + "\n")
    return paths
