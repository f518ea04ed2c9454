"""`offboard bench --suite` wiring: the flag reaches `offboard.evaluation.suite` (suite run replaced by a
recorder here; the suite's own logic is tested in test_suite.py, the sims in test_sim_e2e.py)."""

from __future__ import annotations

from offboard.cli import main


def test_bench_suite_flag_runs_the_suite_with_its_options(monkeypatch, tmp_path, capsys):
    """--suite with --suite-dynamics rigid --suite-duration 3 --suite-out DIR calls run_suite with
    those values and prints its text table; exit code 0."""
    import offboard.evaluation.suite as suite

    seen = {}

    def fake_run_suite(**kw):
        seen.update(kw)
        return {"text": "TABLE", "wall_time_s": 1.0}

    monkeypatch.setattr(suite, "run_suite", fake_run_suite)
    rc = main(
        [
            "bench",
            "--suite",
            "--suite-dynamics",
            "rigid",
            "--suite-duration",
            "3",
            "--suite-out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    assert seen["dynamics"] == "rigid" and seen["duration_s"] == 3.0
    assert seen["out_dir"] == str(tmp_path) and seen["seed"] == 0
    assert "TABLE" in capsys.readouterr().out
