"""`offboard tune`: the seeded Optuna search, its hard constraints and the config block it
prints for `offboard run --config`."""

from __future__ import annotations

import pytest

from offboard.cli import main
from offboard.control.params import PRESETS
from offboard.daemon.config import load_run_config
from offboard.errors import ConfigError
from offboard.evaluation.engines import LocalEngine
from offboard.evaluation.tune import config_block, parse_param, parse_require, tune
from tests.evaluation._workers import param_worker

pytest.importorskip("optuna")


def test_constraints_keep_the_best_trial_out_of_the_zone():
    """A worker whose objective improves as h_s falls but whose clearance is h_s - 0.5: over 12
    trials the sampler proposes sets below 0.5 (better objective, inside the zone), and the
    best trial is still one with h_s >= 0.5; the others are ranked infeasible with the rule
    named. Independent evidence: the worker's closed-form clearance."""
    with LocalEngine(2) as engine:
        res = tune(
            ["m"],
            [parse_param("h_s=0:1")],
            trials=12,
            seeds=[0, 1],
            engine=engine,
            requires=[parse_require("min_clearance_m>=0")],
            worker=param_worker,
        )
    inside = [t for t in res.trials if dict(t.params)["h_s"] < 0.5]
    assert inside, "the search never tried a set inside the zone"
    assert all(not t.feasible and "min_clearance_m=" in t.violations[0] for t in inside)
    assert dict(res.best.params)["h_s"] >= 0.5
    assert res.best.objective == min(t.objective for t in res.trials if t.feasible)


def test_tune_is_reproducible_and_its_block_loads_with_config(tmp_path, capsys):
    """`offboard tune helix` (the defaults and 2 trials, 1 seed, 6 s) twice with --seed 3: the
    same printed table and block; the block written with --out (--write-even-if-worse: written
    whether or not a trial beat the defaults) loads through `offboard run --config`'s
    loader (load_run_config) with the best h_s. Independent evidence: the second search."""
    outs = []
    for name in ("a.toml", "b.toml"):
        args = [
            "tune",
            "helix",
            "--param",
            "h_s=0.3:1.5",
            "--trials",
            "2",
            "--seeds",
            "1",
            "--duration",
            "6",
            "--seed",
            "3",
            "--write-even-if-worse",
            "--workers",
            "1",
            "--quiet",
            "--out",
            str(tmp_path / name),
        ]
        assert main(args) == 0
        outs.append(capsys.readouterr().out)
    first = outs[0].replace("a.toml", "X")
    assert first == outs[1].replace("b.toml", "X")
    text = (tmp_path / "a.toml").read_text()
    assert text.startswith('[controller]\npreset = "default"\n\n[controller.position]\nh_s = ')
    cfg = load_run_config(tmp_path / "a.toml")
    h_s = float(text.split("h_s = ")[1].splitlines()[0])
    assert 0.3 <= h_s <= 1.5
    assert cfg.controller.position.h_s == h_s
    assert cfg.controller.preset == "default+overrides"


def test_config_block_routes_rho_s_to_the_attitude_table(tmp_path):
    """rho_s goes under [controller.attitude], position fields under [controller.position];
    the file loads with those values. Independent evidence: the loaded ControllerParams."""
    path = tmp_path / "c.toml"
    path.write_text(config_block("default", [("h_s", 0.5), ("rho_s", 0.25), ("barrier_omega_rad_s", 1.5)]))
    cfg = load_run_config(path).controller
    assert (cfg.position.h_s, cfg.position.barrier_omega_rad_s) == (0.5, 1.5)
    assert cfg.attitude.rho_s == 0.25


@pytest.mark.parametrize(
    "text, field",
    [("h_s", "--param"), ("nope=0:1", "--param"), ("h_s=2:1", "--param"), ("rmse~1", "--require")],
)
def test_bad_param_and_require_are_config_errors_naming_the_flag(text, field):
    """Unreadable, unknown or empty ranges and rules: ConfigErrors naming the flag."""
    parse = parse_require if field == "--require" else parse_param
    with pytest.raises(ConfigError, match=f"^{field}: "):
        parse(text)


DEFAULT_H_S = PRESETS["default"].position.h_s


def _tune_m(monkeypatch, capsys, tmp_path, h_range: str, *extra: str) -> tuple[int, str, object]:
    """`offboard tune m --param h_s=RANGE --trials 4 --out best.toml` with `param_worker` (its
    rmse_ss_m is h_s, so the smallest h_s wins) in place of the SITL: (exit code, stdout, path)."""
    monkeypatch.setattr("offboard.evaluation.tune.sim_worker", param_worker)
    out = tmp_path / "best.toml"
    argv = ["tune", "m", "--param", f"h_s={h_range}", "--trials", "4", "--seeds", "1"]
    code = main(argv + ["--workers", "1", "--quiet", "--out", str(out), *extra])
    return code, capsys.readouterr().out, out


def test_defaults_are_trial_0_and_the_best_is_never_worse():
    """Trial 0 flies the preset's own h_s (what the worker received, read back from its
    report); with a range entirely above it (every searched h_s is worse under `param_worker`,
    whose objective is h_s) the best trial is trial 0 and `improved` is False."""
    with LocalEngine(1) as engine:
        res = tune(
            ["m"], [parse_param("h_s=0.5:1.5")], trials=4, seeds=[0], engine=engine, worker=param_worker
        )
    assert res.trials[0].number == 0 and dict(res.trials[0].params) == {"h_s": DEFAULT_H_S}
    assert res.trials[0].objective == pytest.approx(DEFAULT_H_S)
    assert len(res.trials) == 5 and all(dict(t.params)["h_s"] >= 0.5 for t in res.trials[1:])
    assert res.best is res.trials[0] and not res.improved


def test_no_trial_beats_the_defaults_says_so_and_writes_nothing(monkeypatch, capsys, tmp_path):
    """Every searched h_s above the default's: exit 0, the output says no trial beat the
    defaults and that nothing was written, prints no [controller] block, and --out does not
    exist."""
    code, out, path = _tune_m(monkeypatch, capsys, tmp_path, "0.5:1.5")
    assert code == 0
    assert "no trial beat the defaults: the best searched, trial " in out
    assert f"nothing written to {path}" in out
    assert "[controller]" not in out and not path.exists()


def test_write_even_if_worse_writes_the_best_searched_trial(monkeypatch, capsys, tmp_path):
    """The same search with --write-even-if-worse: --out holds the best searched trial's h_s
    (the smallest sampled, all >= 0.5), not the defaults'."""
    code, out, path = _tune_m(monkeypatch, capsys, tmp_path, "0.5:1.5", "--write-even-if-worse")
    assert code == 0 and "no trial beat the defaults" in out
    h_s = load_run_config(path).controller.position.h_s
    assert 0.5 <= h_s <= 1.5 and h_s != DEFAULT_H_S


def test_a_trial_that_beats_the_defaults_is_written(monkeypatch, capsys, tmp_path):
    """A range reaching below the default h_s: a searched trial beats trial 0 (it says 'best:
    trial N', N > 0) and --out holds its h_s, smaller than the default's."""
    code, out, path = _tune_m(monkeypatch, capsys, tmp_path, "0.0:0.3")
    assert code == 0 and "no trial beat" not in out
    number = int(out.split("best: trial ", 1)[1].split(",", 1)[0])
    assert number > 0
    assert load_run_config(path).controller.position.h_s < DEFAULT_H_S
