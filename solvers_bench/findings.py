"""Two open findings of the solver benchmark, measured on recorded closed-loop steps.

1. DAQP through cvxpy at eps 1e-9 ends some steps with ``user_limit``. cvxpy maps DAQP's exit flag
   -4 (iteration limit) to ``user_limit`` and -2 (cycling) to ``solver_error``. It also passes the
   bounds as general rows and, because the CFTOC's Hessian is only semidefinite (the epigraph
   variable of the exact-penalty term ``rho |y_N|`` has no curvature; its Cholesky factorisation
   fails), switches on DAQP's proximal-point iterations with ``eps_prox = 1e-5``. The variants
   below separate the candidate causes: a larger iteration limit (a budget problem would shrink),
   the tolerances one at a time, and the proximal weight.
2. Clarabel's ``solve_time`` is read from its timer tree's total, which includes the ``setup``
   timer (equilibration, KKT initialisation) of the solver's construction; ``update`` + ``solve``
   on a persistent solver resets only the ``solve`` timer. So every re-solve of the native path
   reports the one-off setup time on top of its own, and can exceed the wall time of the call. The
   right per-step figure is the ``solve`` timer (plus ``post-process``), read from
   ``print_timers``; :func:`clarabel_timers` parses it.

Usage: ``python -m solvers_bench.findings [--days 1] [--out build/bench]`` writes ``findings.md``.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import cvxpy as cp
import numpy as np
import pandas as pd

from solvers_bench.profiles import cvxpy_options
from solvers_bench.recorded import Recording, record
from study.common.atomic import append_section, write_csv, write_text
from study.common.errors import InputError
from study.common.report import markdown
from study.control.cftoc import CFTOC, CFTOCConfig
from study.control.native import NativeCFTOC

HIGH = dict(cvxpy_options("DAQP", "high"))
#: DAQP through cvxpy: the benchmark's high profile and the variants that isolate the cause
DAQP_VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "high (primal_tol = dual_tol = 1e-9)": HIGH,
    "high, iter_limit x10 (1e5)": {**HIGH, "iter_limit": 100_000},
    "primal_tol 1e-9 only": {"primal_tol": 1e-9},
    "dual_tol 1e-9 only": {"dual_tol": 1e-9},
    "high, eps_prox 1e-3": {**HIGH, "eps_prox": 1e-3},
    "high, eps_prox 0 (cvxpy's bound rows)": {**HIGH, "eps_prox": 0.0},
}


def _daqp_problem(rec: Recording) -> CFTOC:
    p = rec.problem
    return CFTOC(p.model, p.u_basal, CFTOCConfig(solver="DAQP"), p.reference_offset)


def _daqp_defaults() -> dict[str, Any]:
    """DAQP's own default settings (a fresh model's)."""
    import daqp

    return dict(daqp.Model().settings)


def daqp_variants(rec: Recording) -> tuple[pd.DataFrame, dict[str, set[int]]]:
    """Per variant: status counts, median / max iterations; and the set of failing steps."""
    prob = _daqp_problem(rec)
    rows, failing = [], {}
    for name, opts in DAQP_VARIANTS.items():
        counts: collections.Counter[str] = collections.Counter()
        iters, bad = [], set()
        for k in range(len(rec)):
            prob.x0.value, prob.w.value = rec.x0[k], rec.w[k]
            try:
                prob.problem.solve(solver="DAQP", **opts)
                status = str(prob.problem.status)
                extra = prob.problem.solver_stats.extra_stats or {}
                iters.append(int(extra["iterations"]))
            except cp.error.SolverError:
                status = "solver_error"
            counts[status] += 1
            if status != cp.OPTIMAL:
                bad.add(k)
        failing[name] = bad
        rows.append(
            {
                "variant": name,
                "statuses": ", ".join(f"{s} {n}" for s, n in sorted(counts.items())),
                "iter_median": float(np.median(iters)) if iters else np.nan,
                "iter_max": max(iters) if iters else -1,
            }
        )
    return pd.DataFrame(rows), failing


_TIMER = re.compile(r"^(\S[^:]*?)\s*:\s*([0-9.]+)\s*(\S*)s\s*$")
#: unit prefixes of Rust's Duration formatting (micro as U+00B5 or U+03BC)
_UNIT = {"n": 1e-9, "\u00b5": 1e-6, "\u03bc": 1e-6, "u": 1e-6, "m": 1e-3, "": 1.0}


def clarabel_timers(solver: Any) -> dict[str, float]:
    """The top-level entries of a Clarabel solver's timer tree (s): ``setup``, ``solve``,
    ``post-process``, parsed from ``print_timers``. That prints from Rust to the process's file
    descriptor 1 (the solver's print buffer stays empty), so fd 1 is redirected to a temporary file
    around the call."""
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 1)
        try:
            solver.print_timers()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        tmp.seek(0)
        text = tmp.read().decode("utf-8", "replace")
    out = {}
    for line in text.splitlines():
        m = _TIMER.match(line)
        if m and m.group(3) in _UNIT:
            out[m.group(1).strip()] = float(m.group(2)) * _UNIT[m.group(3)]
    return out


def clarabel_timing(rec: Recording) -> pd.DataFrame:
    """Per step of the native Clarabel path: wall time of ``solve_raw``, the reported
    ``solve_time``, and the timer tree's ``setup`` and ``solve`` (+ ``post-process``)."""
    p = rec.problem
    backend = NativeCFTOC(
        CFTOC(p.model, p.u_basal, CFTOCConfig(solver="CLARABEL", path="native"), p.reference_offset)
    )
    solver = backend.adapter.s  # type: ignore[attr-defined]
    rows = []
    for k in range(len(rec)):
        raw = backend.solve_raw(rec.x0[k], rec.w[k])
        t = clarabel_timers(solver)
        rows.append(
            {
                "step": k,
                "wall_s": raw.wall_time_s,
                "reported_s": backend.adapter.reported_solve_time_s,  # type: ignore[attr-defined]
                "setup_s": t.get("setup", np.nan),
                "solve_s": t.get("solve", np.nan),
                "post_s": t.get("post-process", np.nan),
            }
        )
    return pd.DataFrame(rows)


def section(rec: Recording, daqp: pd.DataFrame, failing: dict[str, set[int]], clar: pd.DataFrame) -> str:
    """The report's Markdown section on both findings."""
    high = failing["high (primal_tol = dual_tol = 1e-9)"]
    same = failing["high, iter_limit x10 (1e5)"] == high
    over = float((clar.reported_s > clar.wall_s).mean() * 100)
    med = clar[["wall_s", "reported_s", "setup_s", "solve_s", "post_s"]].median() * 1e6
    resid = float(np.max(np.abs(clar.reported_s - clar.setup_s - clar.solve_s - clar.post_s)))
    post0, post1 = clar.post_s.iloc[0] * 1e6, clar.post_s.iloc[-1] * 1e6
    above = float((clar.solve_s > clar.wall_s).mean() * 100)
    dflt = _daqp_defaults()

    def n(variant: str) -> int:
        return len(failing[variant])

    return "\n".join(
        [
            "## Open findings",
            "",
            f"Measured on the {len(rec)} recorded steps of {rec.label}.",
            "",
            "### DAQP through cvxpy at eps 1e-9: `user_limit`",
            "",
            markdown(daqp),
            "",
            f"- the failing steps with the limit raised 10x are {'the same' if same else 'not the same'}"
            f" {len(high)} steps, and they run to whatever limit is set: not an iteration budget;"
            " no cycling flag (-2, cvxpy's `solver_error`) either",
            f"- cause: settings. DAQP's own defaults are dual_tol {dflt['dual_tol']:g}, iter_limit"
            f" {dflt['iter_limit']}: the high profile's dual_tol 1e-9 *loosens* the dual test (primal_tol 1e-9"  # noqa: E501
            f" alone: {n('primal_tol 1e-9 only')} failing steps; dual_tol 1e-9 alone: {n('dual_tol 1e-9 only')})."  # noqa: E501
            " cvxpy passes the bounds as general rows and, the Hessian being singular (the epigraph variable of"  # noqa: E501
            " `rho |y_N|` has no curvature, so cvxpy's Cholesky test fails), turns on DAQP's proximal-point"
            f" iterations with eps_prox 1e-5 (eps_prox 0 with that layout: {n('high, eps_prox 0 (cvxpy' + chr(39) + 's bound rows)')}"  # noqa: E501
            " failing steps). With that proximal term and the looser dual tolerance the outer proximal loop stops"  # noqa: E501
            " making progress on these steps and runs to the limit; a larger proximal weight (eps_prox 1e-3) with"  # noqa: E501
            f" the same tolerances: {n('high, eps_prox 1e-3')} failing steps",
            "- fix for the benchmark's DAQP high profile: set primal_tol 1e-9 only (DAQP's dual_tol default is"  # noqa: E501
            " already tighter); the native path (simple bounds, no proximal term) is not affected",
            "",
            "### Clarabel's `solve_time`",
            "",
            f"- medians over the steps (us): wall of the call {med.wall_s:.0f}, reported `solve_time` {med.reported_s:.0f},"  # noqa: E501
            f" timers `setup` {med.setup_s:.0f}, `solve` {med.solve_s:.0f}, `post-process` {med.post_s:.0f};"
            f" reported > wall on {over:.0f} % of steps, the `solve` timer > wall on {above:.0f} %",
            f"- reported = setup + solve + post-process to within {resid * 1e6:.1f} us on every step: it is the"  # noqa: E501
            " timer tree's total. A re-solve of the persistent solver (`update` + `solve`) resets only the"
            " `solve` timer: `setup` is the one-off construction (equilibration, KKT initialisation), and"
            f" `post-process` accumulates over the solves ({post0:.1f} us after the first, {post1:.1f} us after"  # noqa: E501
            f" the last). The right per-step solver time is the `solve` timer (`clarabel_timers`)",
            "",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("build/bench"))
    ap.add_argument("--append", type=Path, default=None, help="append the section to this report")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            rec = record("paper", "gp-mpc", 1, args.days)
        except InputError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        daqp, failing = daqp_variants(rec)
        clar = clarabel_timing(rec)
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(daqp, args.out / "finding_daqp.csv")
    write_csv(clar, args.out / "finding_clarabel.csv")
    text = section(rec, daqp, failing, clar)
    write_text(text, args.out / "findings.md")
    append_section(text, args.append)
    print(f"findings -> {args.out}/findings.md ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
