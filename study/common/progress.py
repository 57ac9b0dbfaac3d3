"""Progress of a long job (sweep, benchmark, paper runs): done/total, failures, elapsed, remaining.

On a terminal (and not in CI) one line is rewritten in place; otherwise (a log file, a pipe, CI)
a plain line is written at most every ``every_s`` seconds and at the end, so that logs show the
job is alive without one line per item. The estimate of the time remaining is the mean time per
finished item times the items left when the items are alike. When they are not (a sweep's oref1
run takes several times a basal-bolus run), the job names each item's kind and reports how long
each finished item took: the estimate is then the work left, each kind's items left times that
kind's mean (the mean of all finished items for a kind not yet seen), divided by the number of
workers when the job gives it (else by the parallelism measured so far: item time finished per
elapsed time, at least 1, which counts no item still running). An item that failed counts as
done but not in its kind's time (a run refused at once would make the kind look free).

Usage::

    progress = Progress(total=len(jobs), label="bench")
    for job in jobs:
        ...
        progress.update(failed=not ok, note=str(job))
    progress.close()
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable, Mapping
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
    kinds
        How many items of each kind the job has (module docstring); then every :meth:`update`
        names its ``kind`` and ``item_s``. None: the items are alike.
    workers
        How many items run at once (the estimate's divisor with ``kinds``); None: measured.
    """

    def __init__(
        self,
        total: int,
        label: str,
        stream: TextIO | None = None,
        every_s: float = 30.0,
        *,
        clock: Callable[[], float] = time.perf_counter,
        kinds: Mapping[str, int] | None = None,
        workers: int | None = None,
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
        self._left = dict(kinds) if kinds is not None else None
        self._item_s: dict[str, list[float]] = {}
        self.workers = workers

    def line(self, note: str = "") -> str:
        """The status text: ``[label] 3/10 done, 1 failed, 0:42 elapsed, 1:38 remaining``."""
        elapsed = self.clock() - self.t0
        text = f"[{self.label}] {self.done}/{self.total} done"
        if self.failed:
            text += f", {self.failed} failed"
        text += f", {_clock(elapsed)} elapsed"
        if 0 < self.done < self.total:
            text += f", {_clock(self.remaining_s(elapsed))} remaining"
        return text + (f" ({note})" if note else "")

    def remaining_s(self, elapsed: float) -> float:
        """The estimate of the time left (s) after ``elapsed`` s (module docstring); NaN before
        the first item."""
        timed = [t for ts in self._item_s.values() for t in ts]
        if self._left is None or not timed:
            return elapsed / self.done * (self.total - self.done) if self.done else math.nan
        overall = sum(timed) / len(timed)
        work = sum(
            left * (sum(self._item_s[k]) / len(self._item_s[k]) if k in self._item_s else overall)
            for k, left in self._left.items()
        )
        if self.workers is not None:
            parallel = float(max(self.workers, 1))
        else:
            parallel = max(sum(timed) / elapsed, 1.0) if elapsed > 0 else 1.0
        return work / parallel

    def update(
        self, n: int = 1, failed: bool = False, note: str = "", *, kind: str | None = None,
        item_s: float | None = None,
    ) -> None:  # fmt: skip
        """Count ``n`` more items done (``failed``: they failed) and report; ``kind`` and
        ``item_s`` (s, the time one of them took) feed the estimate of a job of several kinds (a
        failed item's time does not)."""
        self.done += n
        self.failed += n if failed else 0
        if self._left is not None and kind is not None:
            self._left[kind] = max(self._left.get(kind, 0) - n, 0)
            if item_s is not None and not failed:
                self._item_s.setdefault(kind, []).extend([item_s] * n)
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
