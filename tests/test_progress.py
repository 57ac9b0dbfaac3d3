"""The progress display: done/total, elapsed and remaining time; a live line on a terminal,
periodic plain lines otherwise."""

from __future__ import annotations

import io
import math

import pytest

from study.common.progress import Progress


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_plain_lines_first_last_and_every_interval(monkeypatch: pytest.MonkeyPatch) -> None:
    clock, out = Clock(), io.StringIO()
    p = Progress(10, "bench", stream=out, every_s=30.0, clock=clock)
    for _ in range(10):
        clock.t += 10.0
        p.update(note="x")
    p.close()
    lines = out.getvalue().splitlines()
    # item 1 (t = 10 s), then at least 30 s after the last line: items 4 (40 s), 7 (70 s), 10 (last)
    assert lines == [
        "[bench] 1/10 done, 0:10 elapsed, 1:30 remaining (x)",
        "[bench] 4/10 done, 0:40 elapsed, 1:00 remaining (x)",
        "[bench] 7/10 done, 1:10 elapsed, 0:30 remaining (x)",
        "[bench] 10/10 done, 1:40 elapsed (x)",
    ]


def test_live_line_on_a_terminal_counts_failures(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("CI", raising=False)
    clock, out = Clock(), Terminal()
    p = Progress(4, "sweep", stream=out, clock=clock)
    clock.t += 3600.0
    p.update(n=2, failed=True)
    assert out.getvalue().endswith("[sweep] 2/4 done, 2 failed, 1:00:00 elapsed, 1:00:00 remaining")
    p.close()
    assert out.getvalue().endswith("\n") and "\r" in out.getvalue()


def test_ci_gets_plain_lines_even_on_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CI", "1")
    out = Terminal()
    p = Progress(1, "x", stream=out, clock=Clock())
    p.update()
    assert out.getvalue() == "[x] 1/1 done, 0:00 elapsed\n"


def test_a_job_of_unlike_kinds_estimates_the_work_left_per_kind() -> None:
    # ten 1-s basal-bolus runs, then ten 10-s oref1 runs, one at a time (105 s in all)
    clock, out = Clock(), io.StringIO()
    p = Progress(20, "sweep", stream=out, clock=clock, kinds={"basal-bolus": 10, "oref1": 10})
    naive = Progress(20, "sweep", stream=io.StringIO(), clock=clock)
    for kind, seconds in [("basal-bolus", 1.0)] * 10 + [("oref1", 10.0)]:
        clock.t += seconds
        p.update(kind=kind, item_s=seconds)
        naive.update()
    # nine oref1 runs are left: 90 s; the mean over all finished items would say 16 s
    assert p.remaining_s(elapsed=20.0) == pytest.approx(90.0)
    assert naive.remaining_s(elapsed=20.0) == pytest.approx(20.0 / 11 * 9)


def test_the_estimate_divides_the_work_left_by_the_workers_or_the_parallelism_seen() -> None:
    # two workers: two 10-s runs of each kind finished after 20 s, so 40 s of work in 20 s
    seen = Progress(8, "sweep", stream=io.StringIO(), clock=Clock(), kinds={"a": 4, "b": 4})
    given = Progress(8, "sweep", stream=io.StringIO(), clock=Clock(), kinds={"a": 4, "b": 4}, workers=2)
    for kind in ("a", "a", "b", "b"):
        seen.update(kind=kind, item_s=10.0)
        given.update(kind=kind, item_s=10.0)
    assert seen.remaining_s(elapsed=20.0) == pytest.approx(4 * 10.0 / 2)
    # early on the measured parallelism misses the runs still going; the workers given do not
    assert given.remaining_s(elapsed=40.0) == pytest.approx(4 * 10.0 / 2)
    assert seen.remaining_s(elapsed=40.0) == pytest.approx(4 * 10.0)


def test_failed_items_count_as_done_but_not_in_their_kinds_time() -> None:
    # two oref1 runs refused at once (0 s) and one of 10 s: the kind still costs 10 s a run;
    # a kind not yet seen is costed at the mean of every finished run
    p = Progress(6, "sweep", stream=io.StringIO(), clock=Clock(), kinds={"oref1": 4, "mpc": 2}, workers=1)
    p.update(failed=True, kind="oref1", item_s=0.0)
    p.update(failed=True, kind="oref1", item_s=0.0)
    p.update(kind="oref1", item_s=10.0)
    assert p.done == 3 and p.failed == 2
    assert p.remaining_s(elapsed=10.0) == pytest.approx(1 * 10.0 + 2 * 10.0)
    assert math.isnan(Progress(3, "x", stream=io.StringIO(), clock=Clock()).remaining_s(elapsed=0.0))
