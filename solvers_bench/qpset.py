"""The closed-loop CFTOC QPs as a qpbenchmark test set, run by qpbenchmark's own harness.

Every CFTOC step of the benchmark's closed-loop runs (recorded with the high-accuracy reference,
see :mod:`solvers_bench.recorded`) is written as one problem in qpbenchmark's format

    min 1/2 x'Px + q'x   s.t.  Gx <= h,  Ax = b,  lb <= x <= ub

(31 variables: the 30 inputs and the epigraph variable of the exact-penalty term; ``G`` its two
rows, ``lb``/``ub`` the input bounds), read out of the cvxpy problem by the native path's
:func:`study.control.native.compile_qp`, into ``build/qpset/gpmpc_closed_loop.parquet`` (qpbenchmark's
``ProblemList`` Parquet format) with ``gpmpc_closed_loop.py``, a ``ParquetTestSet`` subclass that
qpbenchmark's command line loads. The harness then runs each solver with its settings profiles
(``default``, ``low/mid/high_accuracy``) and writes its results CSV and report next to it.

Beside it, the same QPs solved as the loop solves them (``ours``): the native fast path, warm-started
from the previous step, and the same adapter set up afresh for every problem (cold, setup included,
as the harness does); each point also judged by qpbenchmark's absolute-residual tolerances, so the
difference between the two tables splits into warm start, setup and the success criterion.

Usage: ``python -m solvers_bench.qpset [--quick] [--out build/qpset]``; rerun only the harness with
``qpbenchmark build/qpset/gpmpc_closed_loop.py --results-path build/qpset/results/gpmpc_closed_loop.csv
run --author study`` (per solver: ``--solver osqp``).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from solvers_bench.profiles import native_settings
from solvers_bench.recorded import Recording, record
from study.common.atomic import write_csv, write_text
from study.common.errors import InputError
from study.common.provenance import header_lines
from study.common.report import markdown
from study.control.native import ADAPTERS, CompiledQP, NativeCFTOC, NativeResult, compile_qp, residuals

NAME = "gpmpc_closed_loop"
SOLVERS = ("CLARABEL", "PIQP", "PROXQP", "OSQP", "DAQP")
QUICK_RUNS = (("paper", "gp-mpc", 1, 1),)
#: the solver benchmark's soft-terminal closed-loop runs
FULL_RUNS = (
    ("paper", "gp-mpc", 1, 7),
    ("paper", "mpc", 1, 7),
    ("random", "gp-mpc", 2, 7),
    ("random", "gp-mpc", 3, 7),
)
#: qpbenchmark's validation tolerances per settings profile (absolute primal, dual residual, gap)
HARNESS_TOL = {"default": 1.0, "low_accuracy": 1e-3, "mid_accuracy": 1e-6, "high_accuracy": 1e-9}
RES_TOL = 1e-6  # the solver benchmark's scaled residual test

TEST_SET_SOURCE = '''"""The GP-MPC closed loop's CFTOC QPs (written by solvers_bench.qpset)."""

from pathlib import Path

import qpbenchmark
from qpbenchmark.parquet_test_set import ParquetTestSet


class GpmpcClosedLoop(ParquetTestSet):
    """{count} CFTOC QPs of the closed loop, in the order the loop solved them."""

    @property
    def description(self) -> str:
        return ("CFTOC QPs (31 variables, exact-penalty weight 1e5) of the GP-MPC closed loop: "
                "{runs}; one problem per 5-min control step")

    @property
    def title(self) -> str:
        return "GP-MPC closed-loop test set"

    @property
    def sparse_only(self) -> bool:
        return False

    def __init__(self):
        super().__init__(Path(__file__).with_name("{name}.parquet"))
'''


def problems(rec: Recording, qp: CompiledQP | None = None) -> list[dict[str, Any]]:
    """The recorded steps of ``rec`` as qpbenchmark problems (its ``ProblemList`` columns)."""
    qp = compile_qp(rec.problem) if qp is None else qp
    out = []
    for k in range(len(rec)):
        q, b, g = qp.vectors(np.r_[rec.x0[k], rec.w[k]])
        out.append(
            {
                "P": qp.P,
                "q": q,
                "G": qp.F if len(g) else None,
                "h": g if len(g) else None,
                "A": qp.A if len(b) else None,
                "b": b if len(b) else None,
                "lb": qp.lb,
                "ub": qp.ub,
                "name": f"{rec.label.replace('/', '_')}_{k:04d}",
            }
        )
    return out


def export(recs: list[Recording], out: Path) -> int:
    """Write the test set (Parquet + its ``TestSet`` source) into ``out``; the number of problems."""
    from qpbenchmark import Problem
    from qpbenchmark.problem_list import ProblemList

    plist = ProblemList()
    for rec in recs:
        for d in problems(rec):
            plist.append(Problem(**d))
    out.mkdir(parents=True, exist_ok=True)
    plist.to_parquet(str(out / f"{NAME}.parquet"))
    count = len(plist.data["name"])
    runs = ", ".join(r.label for r in recs)
    write_text(TEST_SET_SOURCE.format(count=count, runs=runs, name=NAME), out / f"{NAME}.py")
    return count


def run_harness(out: Path, solvers: tuple[str, ...] = SOLVERS) -> pd.DataFrame:
    """qpbenchmark's own ``run`` on the exported set, all settings profiles, one solver at a time
    into ``out/results/<solver>/`` (its results CSV is rewritten on every update, so one file per
    solver keeps that cost linear); then its ``report`` over all of them in ``out/results/``."""
    frames = []
    for solver in solvers:
        csv = out / "results" / solver.lower() / f"{NAME}.csv"
        csv.parent.mkdir(parents=True, exist_ok=True)
        _qpbenchmark(out, csv, "run", "--solver", solver.lower())
        frames.append(pd.read_csv(csv))
    merged = pd.concat(frames, ignore_index=True)
    write_csv(merged, out / "results" / f"{NAME}.csv")
    _qpbenchmark(out, out / "results" / f"{NAME}.csv", "report")
    return merged


def _qpbenchmark(out: Path, csv: Path, command: str, *extra: str) -> None:
    cmd = [
        sys.executable,
        "-m",
        "qpbenchmark.benchmark",
        str(out / f"{NAME}.py"),
        "--results-path",
        str(csv),
        command,
        *extra,
        "--author",
        "gpmpc-study",
    ]
    proc = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"qpbenchmark {command} failed: {proc.stderr.strip().splitlines()[-1:]}")


def _judge(
    qp: CompiledQP, q: np.ndarray, b: np.ndarray, g: np.ndarray, res: NativeResult
) -> dict[str, float]:
    prim, dual, gap = residuals(qp, q, b, g, res=res)
    obj = abs(float(res.x @ qp.P @ res.x / 2 + q @ res.x))
    return {
        "prim": prim,
        "dual": dual,
        "gap": gap,
        "prim_s": prim / (1 + np.max(np.abs(g), initial=0.0)),
        "dual_s": dual / (1 + np.max(np.abs(q))),
        "gap_s": gap / (1 + obj),
    }


def ours(recs: list[Recording], solvers: tuple[str, ...] = SOLVERS) -> pd.DataFrame:
    """The same QPs through the native fast path: ``warm`` (one backend over the steps in order,
    as in the loop) and ``cold`` (a fresh adapter set up per problem, setup included in the time)."""
    rows = []
    for rec in recs:
        for solver in solvers:
            for profile in ("default", "high"):
                st = dict(native_settings(profile))
                cfg = rec.problem.cfg.__class__(
                    **{
                        **rec.problem.cfg.__dict__,
                        "solver": solver,
                        "solver_options": native_settings(profile),
                    }
                )
                prob = rec.problem.__class__(
                    rec.problem.model, rec.problem.u_basal, cfg, rec.problem.reference_offset
                )
                warm = NativeCFTOC(prob)
                qp = warm.qp
                for k in range(len(rec)):
                    p = np.r_[rec.x0[k], rec.w[k]]
                    q, b, g = qp.vectors(p)
                    sol = warm.solve(rec.x0[k], rec.w[k])
                    assert warm.last is not None
                    rows.append(
                        {
                            "solver": solver,
                            "profile": profile,
                            "mode": "warm",
                            "wall_s": sol.wall_time_s,
                            "ok": sol.applied,
                            **_judge(qp, q, b, g, warm.last),
                        }
                    )
                    t0 = time.perf_counter()
                    ad = ADAPTERS[solver]()
                    ad.setup(qp, st)
                    res = ad.solve(q, b, g, None)
                    wall = time.perf_counter() - t0
                    rows.append(
                        {
                            "solver": solver,
                            "profile": profile,
                            "mode": "cold",
                            "wall_s": wall,
                            "ok": res.ok,
                            **_judge(qp, q, b, g, res),
                        }
                    )
    return pd.DataFrame(rows)


def side_by_side(mine: pd.DataFrame, harness: pd.DataFrame) -> pd.DataFrame:
    """One row per solver and profile: our warm and cold medians and success rates (our scaled
    test and qpbenchmark's absolute one on our points) beside the harness's median runtime and
    success rate for the matching settings profile."""
    out = []
    for (solver, profile), g in mine.groupby(["solver", "profile"], sort=False):
        hs = "default" if profile == "default" else "high_accuracy"
        tol = HARNESS_TOL[hs]
        row: dict[str, Any] = {"solver": solver, "profile": f"{profile} / {hs}"}
        for mode in ("warm", "cold"):
            m = g[g["mode"] == mode]
            scaled = m.ok & (m.prim_s <= RES_TOL) & (m.dual_s <= RES_TOL) & (m.gap_s <= RES_TOL)
            absolute = m.ok & (m.prim < tol) & (m.dual < tol) & (m.gap < tol)
            row |= {
                f"ours_{mode}_median_us": m.wall_s.median() * 1e6,
                f"ours_{mode}_ok_scaled_pct": scaled.mean() * 100,
                f"ours_{mode}_ok_abs_pct": absolute.mean() * 100,
            }
        h = harness[(harness.solver == str(solver).lower()) & (harness.settings == hs)]
        ok = h.found & (h.primal_residual < tol) & (h.dual_residual < tol) & (h.duality_gap < tol)
        row |= {
            "harness_median_us": h.runtime.median() * 1e6,
            "harness_ok_pct": ok.mean() * 100 if len(h) else np.nan,
            "harness_found_pct": h.found.mean() * 100 if len(h) else np.nan,
        }
        out.append(row)
    return pd.DataFrame(out)


EXPLANATION = """\
How to read the two tables (same QPs, same solvers):

- **Warm start** (`ours_warm` vs `ours_cold`): in the loop each solve starts from the previous
  step's solution shifted by one step (OSQP, ProxQP; DAQP from its previous working set) and reuses
  the solver object set up once (factorisations, scaling). The harness never does either: every
  problem is a new solver object, set up and solved cold. `ours_cold` sets our adapter up afresh
  per problem and so isolates what warm start plus reuse buy.
- **Cold start through the harness** (`ours_cold` vs `harness`): both set up per problem; the
  harness adds qpsolvers' conversion of the problem to each solver's API (sparse copies, bounds
  stacked as rows) to the time, and its settings differ from our adapters': its `default` profile
  passes each solver's own defaults (OSQP then does not polish; our OSQP adapter polishes, our
  ProxQP adapter sets eps_abs 1e-8), its `high_accuracy` sets eps_abs 1e-9 with eps_rel 0 (ours:
  eps_abs = eps_rel = 1e-9).
- **Accuracy profile** (`ok_scaled` vs `ok_abs`): our success test scales the residuals by the data
  (`|r| / (1 + |data|) <= 1e-6`), qpbenchmark's compares absolute residuals with its profile's
  tolerance (1 for `default`, 1e-9 for `high_accuracy`). The objective is of order 1e5 here (the
  exact-penalty weight), so a relative stopping test (ours: eps_rel 1e-9) leaves absolute gaps and
  dual residuals far above 1e-9, while `high_accuracy`'s eps_rel 0 makes the solvers iterate to an
  absolute 1e-9 where they can. `ours_*_ok_abs_pct` applies qpbenchmark's test to our own points:
  its difference to `ours_*_ok_scaled_pct` is the criterion (same points, two tests), its
  difference to `harness_ok_pct` the settings and the cold start (same test, two runs).
"""


def report(out: Path, count: int, recs: list[Recording], table: pd.DataFrame, *, quick: bool) -> str:
    """``out/REPORT.md``: the set, how to rerun it, and the side-by-side table."""
    fmt = table.round(1)
    text = "\n".join(
        [
            "# The closed-loop CFTOC QPs as a qpbenchmark test set",
            "",
            *header_lines(),
            f"- {count} problems ({', '.join(f'{r.label}: {len(r)}' for r in recs)}), 31 variables each;"
            f" {'quick set (1 day)' if quick else 'every step of the solver benchmark soft-terminal runs'}",
            f"- files: `{NAME}.parquet` (qpbenchmark `ProblemList`), `{NAME}.py` (its `ParquetTestSet`),"
            f" `results/{NAME}.csv` and `results/{NAME}.md` (qpbenchmark's own results and report; per solver in `results/<solver>/`)",  # noqa: E501
            f"- rerun the harness: `qpbenchmark {out}/{NAME}.py --results-path {out}/results/{NAME}.csv run"
            " --author you` (add `--rerun` to replace the results); regenerate: `make qpset`",
            "- timings: one run on the machine above (medians move 10-30 % between runs, and more if"
            " another job shares the cores); `ours`: native fast path on the same QPs,"
            " `warm` as in the loop, `cold` a fresh adapter per problem (setup included)",
            "",
            "## Side by side (median time per problem in us; success in %)",
            "",
            markdown(fmt),
            "",
            EXPLANATION,
        ]
    )
    write_text(text, out / "REPORT.md")
    return text


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one day of `paper` GP-MPC (288 QPs)")
    ap.add_argument("--out", type=Path, default=Path("build/qpset"))
    ap.add_argument(
        "--days", type=int, default=None, help="days of each full run (default: the benchmark's 7)"
    )
    args = ap.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        runs: tuple[tuple[str, str, int, int], ...] = QUICK_RUNS if args.quick else FULL_RUNS
        if args.days is not None:
            runs = tuple((sc, c, seed, args.days) for sc, c, seed, _ in runs)
        try:
            recs = [record(*run) for run in runs]
        except InputError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        count = export(recs, args.out)
        harness = run_harness(args.out)
        mine = ours(recs)
    write_csv(mine, args.out / "ours_steps.csv")
    table = side_by_side(mine, harness)
    write_csv(table, args.out / "side_by_side.csv")
    report(args.out, count, recs, table, quick=args.quick)
    print(f"{count} QPs -> {args.out}/REPORT.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
