"""The one progress display of every long command (`offboard sim`, `campaign`, `tune`,
`bench --suite`, `bench`, `faults`, `faults soak`): a one-line bar on a terminal, redrawn in
place (``label [#####.....]  45%  45/100 runs  ETA 12 s``), and `note` lines for what a log
must keep (a row's verdict, a soak sample), which print the same on a terminal and on a pipe.
Off a terminal (a pipe, a log file, a captured stream) the bar itself writes nothing, so logs and
machine-read outputs stay clean, unless the command asks for `lines_every_s`: then the bar's text
goes out as a plain line (no control characters) at the first update, at most every
`lines_every_s` after it, and at the end (`offboard bench`, whose cases run for tens of seconds
with nothing else to show). Own module rather than tqdm: the bar's text is a pinned output
of these commands, and it needs no dependency."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO


class ProgressBar:
    """`update(done)` redraws ``label [#####.....]  45%  45/100  ETA 12 s``; `close()` ends it."""

    def __init__(
        self,
        total: float,
        label: str = "",
        *,
        stream: TextIO | None = None,
        enabled: bool | None = None,
        width: int = 30,
        unit: str = "",
        min_interval_s: float = 0.1,
        lines_every_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.total = float(total) if total > 0 else 1.0
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled
        #: off a terminal: plain progress lines this often (None: none)
        self.lines_every_s = None if enabled else lines_every_s
        self._last_line_s: float | None = None
        self._line_done: float | None = None
        self.width = width
        self.unit = unit
        self.min_interval_s = min_interval_s
        self._clock = clock
        self._t0 = clock()
        self._last_draw = -float("inf")
        self._done = 0.0
        self._drawn = False

    def render(self, done: float) -> str:
        """The bar's text for `done` units (no terminal control characters)."""
        frac = min(max(done / self.total, 0.0), 1.0)
        filled = int(round(frac * self.width))
        elapsed = self._clock() - self._t0
        eta = ""
        if 0.0 < frac < 1.0 and elapsed > 0:
            eta = f"  ETA {elapsed * (1.0 - frac) / frac:.0f} s"
        unit = f" {self.unit}" if self.unit else ""
        fmt = (lambda v: f"{v:.0f}") if self.total >= 10 else (lambda v: f"{v:.1f}")
        head = f"{self.label} " if self.label else ""
        return (
            f"{head}[{'#' * filled}{'.' * (self.width - filled)}] {frac * 100:3.0f}%  "
            f"{fmt(done)}/{fmt(self.total)}{unit}{eta}"
        )

    def update(self, done: float) -> None:
        self._done = done
        if not self.enabled:
            if self.lines_every_s is not None:
                now = self._clock()
                if self._last_line_s is None or now - self._last_line_s >= self.lines_every_s:
                    self._line(now)
            return
        now = self._clock()
        if now - self._last_draw < self.min_interval_s and done < self.total:
            return
        self._last_draw = now
        self.stream.write("\r\x1b[2K" + self.render(done))
        self.stream.flush()
        self._drawn = True

    def note(self, line: str) -> None:
        """Print `line` on its own line (on a terminal above the bar, which is redrawn; off a
        terminal as a plain line: the bar is off there, the note is not)."""
        if self.enabled and self._drawn:
            self.stream.write("\r\x1b[2K" + line + "\n" + self.render(self._done))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def _line(self, now: float) -> None:
        self._last_line_s, self._line_done = now, self._done
        self.stream.write(self.render(self._done) + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.lines_every_s is not None and self._line_done != self._done:
            self._line(self._clock())
        if self.enabled and self._drawn:
            self.stream.write("\r\x1b[2K")
            self.stream.flush()
            self._drawn = False
