"""`offboard tune`: search the predictive controller's parameters with Optuna's TPE sampler.

Each trial proposes one value per `--param NAME=LOW:HIGH` range, flies every MISSION with every
seed of the trial (`--seeds K`, the same seeds in every trial) through a campaign engine (local
pool or Ray), and scores it:

* objective: the mean over those runs of a report metric (`--objective`, default rmse_ss_m,
  the steady-state RMSE), minimised (or `direction="maximize"`); a run without that metric
  (null) leaves the trial without a score (Optuna state FAIL);
* hard constraints, judged on every run: completed, no control step with infeasible no-fly-zone
  constraints (`infeasible_steps` == 0), and each `--require METRIC>=VALUE` rule (`>=`, `<=`,
  `>`, `<`; a null metric violates its rule). A trial is feasible only with none violated; the
  sampler is told the count of violations as its constraint (Optuna's constrained TPE), and the
  best trial is the best feasible one.

The defaults come first: trial 0 is the preset's own values of the searched parameters
(enqueued in the study, so the sampler learns from them too), and ties go to the lower trial
number, so the best trial is never worse than the defaults; `TuneResult.improved` says whether
any searched trial beat them.

Seeded: `TPESampler(seed=S)` and deterministic runs (lockstep) give the same trials for the
same seed. The best parameters print as the `[controller]` block of `offboard run --config`:
position-law fields under ``[controller.position]``, `rho_s` under ``[controller.attitude]``.
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from offboard.control.params import PRESETS, resolve_preset_profile
from offboard.control.position import PositionParams
from offboard.errors import ConfigError
from offboard.evaluation.campaign import expand, run_campaign, sim_worker
from offboard.evaluation.engines import require

OPS: dict[str, Callable[[float, float], bool]] = {
    ">=": lambda a, b: a >= b,
    "<=": lambda a, b: a <= b,
    ">": lambda a, b: a > b,
    "<": lambda a, b: a < b,
}


def tunable_params() -> tuple[str, ...]:
    """Numeric PositionParams fields (the daemon's [controller.position]) and rho_s."""
    names = [
        f.name
        for f in dataclasses.fields(PositionParams)
        if f.init and not f.name.startswith("_") and f.type in ("float", float)
    ]
    return tuple(names) + ("rho_s",)


@dataclass(frozen=True)
class ParamRange:
    """`--param NAME=LOW:HIGH[:log]`: a float searched in [LOW, HIGH] (log scale with :log)."""

    name: str
    low: float
    high: float
    log: bool = False


def parse_param(text: str) -> ParamRange:
    m = re.fullmatch(r"\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*([^:]+):([^:]+?)(:log)?\s*", text)
    if not m:
        raise ConfigError(
            "--param",
            f"cannot read {text!r}",
            "write NAME=LOW:HIGH, e.g. --param h_s=0.3:1.5 (add :log for a log scale)",
        )
    name = m.group(1)
    known = tunable_params()
    if name not in known:
        raise ConfigError("--param", f"{name!r} is not a tunable parameter", "known: " + ", ".join(known))
    try:
        low, high = float(m.group(2)), float(m.group(3))
    except ValueError:
        raise ConfigError(
            "--param", f"{text!r}: LOW and HIGH must be numbers", "e.g. --param h_s=0.3:1.5"
        ) from None
    log = bool(m.group(4))
    if not (math.isfinite(low) and math.isfinite(high) and low < high and (low > 0 or not log)):
        raise ConfigError(
            "--param", f"{text!r}: needs finite LOW < HIGH (LOW > 0 with :log)", "e.g. --param h_s=0.3:1.5"
        )
    return ParamRange(name, low, high, log)


@dataclass(frozen=True)
class Requirement:
    """`--require METRIC>=VALUE`: a hard constraint on every run's report metric."""

    metric: str
    op: str
    bound: float

    def violation(self, report: Mapping[str, Any]) -> str | None:
        """None when the run satisfies it, else why not."""
        value = report.get(self.metric)
        if value is None:
            return f"{self.metric} is null"
        if not OPS[self.op](float(value), self.bound):
            return f"{self.metric}={float(value):.4g} (needs {self.op}{self.bound:g})"
        return None


def parse_require(text: str) -> Requirement:
    m = re.fullmatch(r"\s*([A-Za-z_][A-Za-z0-9_.]*)\s*(>=|<=|>|<)\s*(\S+)\s*", text)
    if not m:
        raise ConfigError(
            "--require",
            f"cannot read {text!r}",
            "write METRIC>=VALUE (or <=, >, <), e.g. --require min_clearance_m>=0",
        )
    try:
        bound = float(m.group(3))
    except ValueError:
        raise ConfigError(
            "--require", f"{text!r}: the bound must be a number", "e.g. --require min_clearance_m>=0"
        ) from None
    return Requirement(m.group(1), m.group(2), bound)


@dataclass(frozen=True)
class TrialResult:
    """One evaluated parameter set (trial 0: the preset's defaults)."""

    number: int
    params: tuple[tuple[str, float], ...]
    objective: float | None
    violations: tuple[str, ...]
    runs: int

    @property
    def feasible(self) -> bool:
        return not self.violations and self.objective is not None


def score(
    reports: Sequence[Mapping[str, Any]], objective: str, requires: Sequence[Requirement]
) -> tuple[float | None, tuple[str, ...]]:
    """(mean objective over the runs or None, the constraint violations, one per run and rule)."""
    violations: list[str] = []
    for r in reports:
        seed = f"{r.get('mission')} seed {r.get('seed')}"
        if not r.get("completed"):
            violations.append(f"{seed}: not completed ({r.get('exit_reason')})")
        if r.get("infeasible_steps"):
            violations.append(f"{seed}: {r['infeasible_steps']} infeasible steps")
        for req in requires:
            why = req.violation(r)
            if why:
                violations.append(f"{seed}: {why}")
    values = [r.get(objective) for r in reports]
    if not values or any(v is None for v in values):
        return None, tuple(violations)
    numbers = [float(v) for v in values if v is not None]
    return sum(numbers) / len(numbers), tuple(violations)


@dataclass(frozen=True)
class TuneResult:
    """Every trial in order; `trials[0]` is the defaults."""

    trials: tuple[TrialResult, ...]
    objective: str
    direction: str
    preset: str

    @property
    def defaults(self) -> TrialResult:
        return self.trials[0]

    def ranked(self) -> list[TrialResult]:
        """Feasible trials best first, then the rest in trial order."""
        sign = 1.0 if self.direction == "minimize" else -1.0
        ok = sorted(
            (t for t in self.trials if t.feasible),
            key=lambda t: (sign * (t.objective or 0.0), t.number),  # feasible: objective is not None
        )
        return ok + [t for t in self.trials if not t.feasible]

    @property
    def best(self) -> TrialResult | None:
        """The best feasible trial (the defaults on a tie), None when none is feasible."""
        ranked = self.ranked()
        return ranked[0] if ranked and ranked[0].feasible else None

    @property
    def improved(self) -> bool:
        """Whether a searched trial beat the defaults (or the defaults were infeasible)."""
        best = self.best
        return best is not None and best.number != self.defaults.number

    @property
    def best_searched(self) -> TrialResult | None:
        """The best feasible trial other than the defaults."""
        return next((t for t in self.ranked() if t.feasible and t.number != self.defaults.number), None)


def tune(
    missions: Sequence[str],
    ranges: Sequence[ParamRange],
    *,
    trials: int,
    seeds: Sequence[int],
    engine: Any,
    seed: int = 0,
    objective: str = "rmse_ss_m",
    direction: str = "minimize",
    requires: Sequence[Requirement] = (),
    preset: str | None = None,
    profile: str | None = None,
    duration_s: float | None = None,
    worker: Callable[[Any], dict[str, Any]] | None = None,
    on_trial: Callable[[TrialResult], None] | None = None,
) -> TuneResult:
    """Run the search on an entered engine (`offboard.evaluation.engines`): trial 0 flies the
    defaults, then `trials` sampled trials; see the module docstring."""
    optuna = require("optuna", "offboard tune")
    if trials < 1:
        raise ConfigError("--trials", f"must be >= 1, got {trials}", "e.g. --trials 30")
    if direction not in ("minimize", "maximize"):
        raise ConfigError("--direction", f"unknown {direction!r}", "minimize or maximize")
    if not ranges:
        raise ConfigError("--param", "nothing to search", "give at least one --param NAME=LO:HI")
    worker = worker or sim_worker

    def evaluate(number: int, params: tuple[tuple[str, float], ...]) -> TrialResult:
        specs = expand(
            missions,
            ["predictive"],
            seeds,
            grid=[params],
            preset=preset,
            duration_s=duration_s,
            profile=profile,
        )
        reports = run_campaign(specs, engine=engine, worker=worker).reports
        obj, violations = score(reports, objective, requires)
        result = TrialResult(number, params, obj, violations, len(reports))
        if on_trial:
            on_trial(result)
        return result

    preset_name = resolve_preset_profile(preset, profile)[0]
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    # the constraint: the count of violations (<= 0 feasible); Optuna >= 5 takes it from the
    # trial (Trial.set_constraint), older versions through the sampler's constraints_func
    per_trial = hasattr(optuna.trial.Trial, "set_constraint")
    sampler = (
        optuna.samplers.TPESampler(seed=seed)
        if per_trial
        else optuna.samplers.TPESampler(
            seed=seed, constraints_func=lambda t: (float(t.user_attrs["violations"]),)
        )
    )
    study = optuna.create_study(direction=direction, sampler=sampler)
    study.enqueue_trial(default_values(preset_name, [r.name for r in ranges]))
    done: list[TrialResult] = []
    for _ in range(trials + 1):
        trial = study.ask()
        with warnings.catch_warnings():
            # trial 0 is the defaults, enqueued: a default outside its --param range is flown
            # as it is (Optuna warns that it is out of range)
            warnings.filterwarnings("ignore", message="Fixed parameter .* is out of range")
            params = tuple((r.name, trial.suggest_float(r.name, r.low, r.high, log=r.log)) for r in ranges)
        result = evaluate(trial.number, params)
        trial.set_user_attr("violations", len(result.violations))
        if per_trial:
            trial.set_constraint("violations", float(len(result.violations)))
        if result.objective is None:
            study.tell(trial, state=optuna.trial.TrialState.FAIL)
        else:
            study.tell(trial, result.objective)
        done.append(result)
    return TuneResult(tuple(done), objective, direction, preset_name)


def default_values(preset: str, names: Sequence[str]) -> dict[str, float]:
    """The preset's own values of the parameters `names` (rho_s from its attitude law)."""
    base = PRESETS[preset]
    return {n: float(base.attitude.rho_s if n == "rho_s" else getattr(base.position, n)) for n in names}


def config_block(preset: str, params: Sequence[tuple[str, float]]) -> str:
    """The `[controller]` TOML block of `offboard run --config` for these parameters."""
    position = [(k, v) for k, v in params if k != "rho_s"]
    attitude = [(k, v) for k, v in params if k == "rho_s"]
    lines = ["[controller]", f'preset = "{preset}"']
    for table, items in (("position", position), ("attitude", attitude)):
        if items:
            lines += ["", f"[controller.{table}]"] + [f"{k} = {float(v)!r}" for k, v in items]
    return "\n".join(lines) + "\n"


def trials_table(result: TuneResult, top: int = 10) -> tuple[list[str], list[list[Any]]]:
    """(headers, rows) of the best `top` trials, then the defaults (trial 0) when they are not
    among them; the defaults' row is labelled "0 (defaults)"."""
    names = [n for n, _ in result.defaults.params]
    headers = ["trial"] + names + [f"{result.objective} mean", "feasible", "first violation"]
    rows = []
    items = result.ranked()[:top]
    if result.defaults not in items:
        items.append(result.defaults)
    for t in items:
        values = dict(t.params)
        rows.append(
            [f"{t.number} (defaults)" if t.number == result.defaults.number else t.number]
            + [values.get(n) for n in names]
            + [t.objective, "yes" if t.feasible else "no", t.violations[0] if t.violations else "-"]
        )
    return headers, rows
