"""Progress of a long job (sweep, benchmark, paper runs): done/total, failures, elapsed, remaining.

On a terminal (and not in CI) one line is rewritten in place; otherwise (a log file, a pipe, CI)
a plain line is written at most every ``every_s`` seconds and at the end, so that logs show the
job is alive without one line per item. The estimate of the time remaining is the mean time per
finished item times the items left: items of one job are alike (same days, same controller).

Usage::

    progress = Progress(total=len(jobs), label="bench")
    for job in jobs:
        ...
        progress.update(failed=not ok, note=str(job))
    progress.close()
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from typing import TextIO


def is_interactive(stream: TextIO) -> bool:
    """Whether ``stream`` is a terminal and ``CI`` is not set."""
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty()) and not os.environ.get("CI")


def _clock(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Progress:
    """Report ``done/total`` with elapsed and remaining time to ``stream`` (stderr by default).

    Parameters
    ----------
    total
        Number of items (>= 0).
    label
        Prefix of every line, e.g. ``"sweep"``.
    stream
        Where to write; a terminal gets a live line, anything else periodic plain lines.
    every_s
        Least time between two plain lines (s); the first and the last item always write one.
    clock
        Time source in seconds (``time.perf_counter``; replaceable in tests).
    """

    def __init__(
        self,
        total: int,
        label: str,
        stream: TextIO | None = None,
        every_s: float = 30.0,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        if total < 0:
            raise ValueError(f"Progress.total must be >= 0, got {total}")
        self.total, self.label = total, label
        self.done = self.failed = 0
        self.stream = stream if stream is not None else sys.stderr
        self.live = is_interactive(self.stream)
        self.every_s = every_s
        self.clock = clock
        self.t0 = clock()
        self._last_line = -float("inf")

    def line(self, note: str = "") -> str:
        """The status text: ``[label] 3/10 done, 1 failed, 0:42 elapsed, 1:38 remaining``."""
        elapsed = self.clock() - self.t0
        text = f"[{self.label}] {self.done}/{self.total} done"
        if self.failed:
            text += f", {self.failed} failed"
        text += f", {_clock(elapsed)} elapsed"
        if 0 < self.done < self.total:
            text += f", {_clock(elapsed / self.done * (self.total - self.done))} remaining"
        return text + (f" ({note})" if note else "")

    def update(self, n: int = 1, failed: bool = False, note: str = "") -> None:
        """Count ``n`` more items done (``failed``: they failed) and report."""
        self.done += n
        self.failed += n if failed else 0
        now = self.clock()
        if self.live:
            self.stream.write("\r\x1b[K" + self.line(note))
        elif self.done in (1, self.total) or now - self._last_line >= self.every_s:
            self.stream.write(self.line(note) + "\n")
            self._last_line = now
        else:
            return
        self.stream.flush()

    def close(self) -> None:
        """End the live line (on a terminal)."""
        if self.live:
            self.stream.write("\n")
            self.stream.flush()
