"""The one progress display of the long commands (`offboard.evaluation.progress`; clock injected)."""

from __future__ import annotations

import io

from offboard.evaluation import sim
from offboard.evaluation.progress import ProgressBar


def test_render_shows_fraction_count_and_eta():
    """25 of 100 after 10 s: 25 %, 8 of 30 cells, ETA = 10 s * 0.75 / 0.25 = 30 s."""
    t = [0.0]
    bar = ProgressBar(100, "campaign", enabled=False, width=30, unit="runs", clock=lambda: t[0])
    t[0] = 10.0
    assert bar.render(25) == ("campaign [" + "#" * 8 + "." * 22 + "]  25%  25/100 runs  ETA 30 s")


def test_disabled_bar_writes_nothing():
    """Not a tty -> no output at all (logs and pipes stay clean)."""
    out = io.StringIO()
    bar = ProgressBar(10, "sim", stream=out)
    bar.update(5)
    bar.close()
    assert out.getvalue() == ""


def test_enabled_bar_redraws_in_place_and_clears():
    """Enabled: carriage return + clear-line before each draw, cleared again on close."""
    out = io.StringIO()
    t = [0.0]
    bar = ProgressBar(10, "sim", stream=out, enabled=True, width=10, clock=lambda: t[0])
    t[0] = 1.0
    bar.update(10)
    bar.close()
    assert out.getvalue() == "\r\x1b[2Ksim [##########] 100%  10/10\r\x1b[2K"


def test_sim_reexports_the_one_bar():
    """`offboard.evaluation.sim.ProgressBar` (imported by older callers) is the same class."""
    assert sim.ProgressBar is ProgressBar


def test_note_off_a_terminal_is_a_plain_line():
    """Off a terminal the bar is silent but a note is printed as a plain line (a log keeps the
    soak samples and the fault rows)."""
    out = io.StringIO()
    bar = ProgressBar(3, "faults", stream=out)
    bar.update(1)
    bar.note("faults: loss: PASS (1.0 s)")
    bar.close()
    assert out.getvalue() == "faults: loss: PASS (1.0 s)\n"


def test_note_on_a_terminal_goes_above_the_bar():
    """On a terminal: clear the bar's line, print the note, redraw the bar; close clears it."""
    out = io.StringIO()
    t = [0.0]
    bar = ProgressBar(2, "faults", stream=out, enabled=True, width=4, clock=lambda: t[0])
    t[0] = 1.0
    bar.update(1)
    bar.note("row 1 PASS")
    bar.close()
    drawn = "faults [##..]  50%  1.0/2.0  ETA 1 s"
    assert out.getvalue() == "\r\x1b[2K" + drawn + "\r\x1b[2Krow 1 PASS\n" + drawn + "\r\x1b[2K"


def test_lines_off_a_terminal_at_first_then_every_interval_then_at_the_end():
    """Off a terminal with lines_every_s=5: a plain line (no control characters) at the first
    update, none until 5 s later, one then, and the final state at close."""
    out = io.StringIO()
    t = [0.0]
    bar = ProgressBar(100, "update", stream=out, unit="steps", lines_every_s=5.0, clock=lambda: t[0])
    for t[0], done in ((0.0, 0), (2.0, 20), (4.9, 49), (5.0, 50), (7.0, 70)):
        bar.update(done)
    t[0] = 8.0
    bar.update(100)
    bar.close()
    lines = out.getvalue().splitlines()
    assert [ln.split("]")[1].split("steps")[0].strip() for ln in lines] == [
        "0%  0/100",
        "50%  50/100",
        "100%  100/100",
    ]
    assert "\r" not in out.getvalue() and "\x1b" not in out.getvalue()
