"""The terminal progress bar of `offboard sim` / `campaign` (clock injected)."""

from __future__ import annotations

import io

from offboard.evaluation.sim import ProgressBar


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
