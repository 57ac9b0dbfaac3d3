"""Digests of closed-loop traces, to show that a speed change changed no result.

Runs every controller on a few short days (by default 2 days of ``everyday`` and ``missed-bolus``
for child#003 and adult#001, seed 2, PIQP on the native path, safety layer on: 20 runs, about a
minute) and prints one line per run, ``name,md5``, the MD5 of its trace as CSV with the timing
columns (``solve_time_s``, ``solver_time_s``: the machine's clock, not a result) left out. Run it
before a change with ``--out before.csv`` and after it with ``--compare before.csv``: the exit status
is 1 and the differing runs are named if any trace differs in any other column, to the last digit.

Usage: ``python -m solvers_bench.trace_digests [--out FILE] [--compare FILE] [--days 2]
[--patients child#003,adult#001] [--controllers ...] [--scenarios ...]``.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

import study
from solvers_bench.bench_solvers import HelpFormatter
from study.common.atomic import write_text
from study.common.errors import InputError

#: trace columns that hold the machine's clock rather than a result
TIMING_COLUMNS = ("solve_time_s", "solver_time_s")


def digests(patients: list[str], controllers: list[str], scenarios: list[str], days: int) -> dict[str, str]:
    """``name -> md5`` of each run's trace (module docstring), in the order of the product."""
    native = study.ControllerConfig(cftoc=study.CFTOCConfig(solver="PIQP", path="native"))
    out = {}
    for patient in patients:
        for ctrl in controllers:
            for scenario in scenarios:
                cfg = study.ClosedLoopConfig(patient=patient, controller=ctrl, scenario=scenario, days=days,
                                             seed=2, controller_settings=native)  # fmt: skip
                trace = study.run_closed_loop(cfg).trace
                text = trace.drop(columns=[c for c in TIMING_COLUMNS if c in trace.columns]).to_csv(
                    index=False
                )
                out[f"{patient}/{ctrl}/{scenario}/{days}d"] = hashlib.md5(text.encode()).hexdigest()
    return out


def read_digests(path: Path) -> dict[str, str]:
    """A file this script wrote, as ``name -> md5``; :class:`InputError` if it is not one."""
    try:
        lines = path.read_text().split()
    except OSError as exc:
        raise InputError("compare", f"{path}: cannot read ({exc.strerror or exc})") from None
    pairs = [line.split(",") for line in lines]
    if not pairs or any(len(p) != 2 for p in pairs):
        raise InputError("compare", f"{path}: not lines of name,md5")
    return dict((name, md5) for name, md5 in pairs)


def differences(before: dict[str, str], after: dict[str, str]) -> list[str]:
    """The runs whose digests differ, or that only one side has."""
    return sorted(n for n in before.keys() | after.keys() if before.get(n) != after.get(n))


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    ap = argparse.ArgumentParser(prog="python -m solvers_bench.trace_digests", description=__doc__,
                                 formatter_class=HelpFormatter)  # fmt: skip
    ap.add_argument("--out", type=Path, default=None, help="also write the digests here (default: none)")
    ap.add_argument(
        "--compare",
        type=Path,
        default=None,
        help="a file written before: exit 1 if any differs (default: no comparison)",
    )
    ap.add_argument("--days", type=int, default=2, help="days of each run")
    ap.add_argument("--patients", default="child#003,adult#001", help="comma-separated patient names")
    ap.add_argument("--controllers", default="basal-bolus,mpc,gp-mpc,oref0,oref1", help="comma-separated")
    ap.add_argument("--scenarios", default="everyday,missed-bolus", help="comma-separated scenario names")
    args = ap.parse_args(argv)
    try:
        before = read_digests(args.compare) if args.compare is not None else None
        after = digests(args.patients.split(","), args.controllers.split(","), args.scenarios.split(","),
                        args.days)  # fmt: skip
    except InputError as exc:
        print(f"trace_digests: error: {exc}", file=sys.stderr)
        return 2
    text = "".join(f"{name},{md5}\n" for name, md5 in after.items())
    sys.stdout.write(text)
    if args.out is not None:
        write_text(text, args.out)
    if before is not None:
        changed = differences(before, after)
        for name in changed:
            print(f"differs: {name}", file=sys.stderr)
        print(f"{len(after) - len(changed)} of {len(after)} traces identical", file=sys.stderr)
        return 1 if changed else 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
