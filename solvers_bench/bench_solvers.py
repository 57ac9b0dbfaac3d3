"""QP solvers inside the full UKF + GP closed loop: every solver x path (cvxpy, native) x setting
profile (default, high, tuned; see solvers_bench.profiles), on the ``paper`` scenario (GP-MPC and MPC) and ``random`` seeds.

Per step it records the wall time of the whole solve call, the solver's own reported time,
iterations, status, the primal/dual residuals and duality gap of the returned point (native path;
computed from the QP data), and |u - u_ref| against a high-accuracy reference solve (native Clarabel,
eps 1e-9) of the same step. Per run it records the clinical metrics. The report
(``build/bench/REPORT.md`` + ``steps.csv`` + ``runs.csv`` + ``ecdf.png``) gives per solver, path
and profile the median / p95 / max per-step time, the overhead share (wall minus solver time), the
success rate, iterations, failures by kind, the shifted geometric mean relative to the best, whether
the solver changed any clinical metric, and the hard-terminal robustness table.

Usage: ``python -m solvers_bench.bench_solvers [--quick] [--jobs N] [--out build/bench]``. Progress
(runs done/total, elapsed, remaining) goes to stderr. Timings mean something only on a quiet
machine with ``--jobs 1`` (``make bench``).
"""

from __future__ import annotations

import argparse
import math
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.lines import Line2D

from solvers_bench.profiles import PROFILES, cvxpy_options, native_settings, same_as_default
from study.common.atomic import write_csv, write_text
from study.common.plotstyle import save_figure, use_style
from study.common.progress import Progress
from study.common.provenance import header_lines
from study.common.report import markdown
from study.common.workers import default_jobs
from study.control.cftoc import CFTOC, CFTOCConfig
from study.control.mpc import ControllerConfig
from study.control.native import NativeCFTOC, available, residuals
from study.safety.layer import SafetyConfig
from study.sim.loop import ClosedLoopConfig, run_closed_loop

SOLVERS = ("CLARABEL", "PIQP", "PROXQP", "OSQP", "DAQP")
#: a point succeeds if the status is optimal and (native path) its residuals, scaled by the data,
#: are within this, or (cvxpy path, which gives no duals in one convention) |u - u_ref| <= U_TOL
RES_TOL = 1e-6
U_TOL = 1e-2  # mU/min, against inputs spanning 100 mU/min


@dataclass
class StepRecorder:
    """Wraps the loop's CFTOC and records every solve; :meth:`rows` then checks each one against a
    high-accuracy reference and computes its residuals, after the run: doing that between two
    solves (a reference Clarabel solve and the residual algebra each step) put other work into the
    caches the next measured solve found, and is not what the controller does."""

    inner: Any
    ref: NativeCFTOC
    records: list[tuple[Any, ...]] = field(default_factory=list)

    @property
    def cfg(self) -> Any:
        """The wrapped problem's settings."""
        return self.inner.cfg

    def solve_raw(self, x0: np.ndarray, w: np.ndarray) -> Any:
        """The wrapped backend's answer."""
        return self.inner.solve_raw(x0, w)

    def solve(self, x0: np.ndarray, w: np.ndarray) -> Any:
        """Solve, recording the step."""
        sol = self.inner.solve(x0, w)
        last = vectors = None
        if isinstance(self.inner, NativeCFTOC) and self.inner.last is not None and self.inner.last_vectors:
            last = self.inner.last
            vectors = tuple(v.copy() for v in self.inner.last_vectors)  # views into a reused buffer
        self.records.append((np.array(x0), np.array(w), sol, last, vectors))
        return sol

    def rows(self) -> list[dict[str, Any]]:
        """One row per recorded step, checked against the reference."""
        out = []
        for x0, w, sol, last, vectors in self.records:
            ref = self.ref.solve(x0, w)
            row: dict[str, Any] = {
                "wall_s": sol.wall_time_s, "solver_s": sol.solver_time_s, "iterations": sol.iterations,
                "status": sol.status, "applied": sol.applied,
                "du": float(np.max(np.abs(sol.u - ref.u))) if sol.applied and ref.applied else math.nan,
                "prim": math.nan, "dual": math.nan, "gap": math.nan,
            }  # fmt: skip
            if last is not None and vectors is not None:
                q, b, g = vectors
                qp = self.inner.qp
                prim, dual, gap = residuals(qp, q, b, g, res=last)
                obj = abs(float(last.x @ qp.P @ last.x / 2 + q @ last.x))
                row |= {"prim": prim / (1 + np.max(np.abs(g))), "dual": dual / (1 + np.max(np.abs(q))),
                        "gap": gap / (1 + obj)}  # fmt: skip
            out.append(row)
        return out


#: one closed-loop run: solver, path, profile, scenario, controller, seed, days, terminal
Job = tuple[str, str, str, str, str, int, int, str]


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keep the docstring's line breaks and show every option's default."""


def _job(job: Job) -> tuple[pd.DataFrame, dict[str, Any]]:
    solver, path, profile, scenario, controller, seed, days, terminal = job
    options = native_settings(profile) if path == "native" else cvxpy_options(solver, profile)
    cftoc_cfg = CFTOCConfig(solver=solver, path=path, terminal=terminal, solver_options=options)  # type: ignore[arg-type]
    cfg = ClosedLoopConfig(
        controller=controller, scenario=scenario, seed=seed, days=days,  # type: ignore[arg-type]
        # the paper study's printed configuration (its model and set point), as before
        controller_settings=ControllerConfig(cftoc=cftoc_cfg, model="paper", reference_mg_dl=122.0),
        safety=SafetyConfig(enabled=False),  # the paper's controller
    )  # fmt: skip
    holder: list[StepRecorder] = []

    def wrap(cftoc: Any) -> StepRecorder:
        # called for the primary problem, then (hard terminal) for the softened one: record both,
        # measure the primary
        base = cftoc.cftoc if isinstance(cftoc, NativeCFTOC) else cftoc
        high = replace(base.cfg, solver="CLARABEL", path="native", solver_options=native_settings("high"))
        ref_cftoc = CFTOC(base.model, base.u_basal, high, base.reference_offset)
        holder.append(StepRecorder(cftoc, NativeCFTOC(ref_cftoc)))
        return holder[-1]

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        res = run_closed_loop(cfg, wrap_cftoc=wrap)
        wall = time.perf_counter() - t0
    steps = pd.DataFrame(holder[0].rows())
    keys: dict[str, Any] = {"solver": solver, "path": path, "profile": profile, "scenario": scenario,
                            "controller": controller, "seed": seed, "terminal": terminal}  # fmt: skip
    steps = steps.assign(**keys, step=np.arange(len(steps)))
    run = dict(keys)
    for r in res.metrics.itertuples(index=False):
        run[f"{r.window}:{r.metric}"] = float(str(r.value))
    run["loop_wall_s"] = wall
    run |= {f"source:{k}": int(v) for k, v in res.trace.command_source.value_counts().items()}
    run["insulin"] = res.trace.insulin_u_per_min.to_numpy()
    return steps, run


def shifted_geomean(x: np.ndarray, shift: float = 1e-5) -> float:
    """Shifted geometric mean (qpbenchmark's aggregate), shift 10 us."""
    return float(np.exp(np.mean(np.log(np.asarray(x) + shift))) - shift)


def build_jobs(quick: bool, solvers: list[str]) -> list[Job]:
    """The benchmark's runs."""
    runs = [("random", "gp-mpc", 1, 1)] if quick else [
        ("paper", "gp-mpc", 1, 7), ("paper", "mpc", 1, 7), ("random", "gp-mpc", 2, 7), ("random", "gp-mpc", 3, 7)]  # fmt: skip
    jobs = [(s, p, prof, sc, c, seed, d, "soft") for s in solvers for p in ("cvxpy", "native") for prof in PROFILES
            for sc, c, seed, d in runs]  # fmt: skip
    hard_days = 1 if quick else 7
    jobs += [(s, "cvxpy", "default", "paper", "mpc", 1, hard_days, "hard") for s in solvers]
    return jobs


PATH_COLORS = {"native": "tab:blue", "cvxpy": "tab:orange"}
PROFILE_STYLES = {"default": "-", "high": "--", "tuned": ":"}


def ecdf_plot(soft: pd.DataFrame, out: Path) -> None:
    """Write :func:`ecdf_figure` as ``ecdf.png``."""
    save_figure(ecdf_figure(soft), "ecdf", out, formats=("png",))


def ecdf_figure(soft: pd.DataFrame) -> Any:
    """ECDF of the per-step wall time as small multiples: one panel per solver (shared log time
    axis), the QP path by colour and the setting profile by line style, so that every curve has
    its own look and a panel holds at most six."""
    use_style()
    import matplotlib.pyplot as plt

    solvers = sorted(soft.solver.unique())
    ncol = min(3, len(solvers))
    nrow = -(-len(solvers) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(7.0, 2.1 * nrow + 0.6), sharex=True, sharey=True,
                             squeeze=False)  # fmt: skip
    for ax, solver in zip(axes.flat, solvers, strict=False):
        for (path, profile), grp in soft[soft.solver == solver].groupby(["path", "profile"]):
            x = np.sort(grp.wall_s.to_numpy() * 1e6)
            ax.step(x, np.arange(1, len(x) + 1) / len(x), where="post", color=PATH_COLORS.get(str(path), "0.3"),
                    ls=PROFILE_STYLES.get(str(profile), "-."), lw=1.1)  # fmt: skip
        ax.set_title(solver, fontsize=8)
        ax.set_xscale("log")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("fraction of steps")
    for ax in axes.flat[len(solvers) - ncol : len(solvers)]:
        ax.set_xlabel("wall time per step [us]")
        ax.xaxis.set_tick_params(labelbottom=True)
    handles = [Line2D([], [], color=c, lw=1.4, label=f"{p} path") for p, c in PATH_COLORS.items()]
    handles += [
        Line2D([], [], color="0.3", ls=ls, lw=1.1, label=f"{p} settings") for p, ls in PROFILE_STYLES.items()
    ]
    spare = list(axes.flat[len(solvers) :])
    for ax in spare:
        ax.set_visible(False)
    fig.suptitle("ECDF of the per-step solve-call wall time, per solver", fontsize=9)
    fig.tight_layout()
    if spare:  # the legend in the first empty panel's place
        box = spare[0].get_position()
        fig.legend(handles=handles, loc="center", bbox_to_anchor=(box.x0 + box.width / 2, box.y0 + box.height / 2),
                   frameon=False, title="curve")  # fmt: skip
    else:
        fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=5, frameon=False)
    return fig


def per_step_table(steps: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The soft-terminal steps with ``success`` and ``overhead_s``, and their per solver, path and
    profile summary (the columns of ``summary.csv``)."""
    soft = steps[steps.terminal == "soft"].copy()
    native = soft.path == "native"
    ok_native = (soft.prim <= RES_TOL) & (soft.dual <= RES_TOL) & (soft.gap <= RES_TOL)
    ok_cvxpy = soft.du <= U_TOL
    soft["success"] = soft.applied & np.where(native, ok_native, ok_cvxpy)
    soft["overhead_s"] = soft.wall_s - soft.solver_s
    g = soft.groupby(["solver", "path", "profile"])
    table = pd.DataFrame({
        "median_us": g.wall_s.median() * 1e6, "p95_us": g.wall_s.quantile(0.95) * 1e6, "max_us": g.wall_s.max() * 1e6,
        "solver_median_us": g.solver_s.median() * 1e6,
        "overhead_share": (g.overhead_s.sum() / g.wall_s.sum()).where(g.solver_s.count() > 0),
        "success_pct": g.success.mean() * 100, "iter_median": g.iterations.median(),
        "du_max": g.du.max(), "sgm_s": g.wall_s.apply(lambda x: shifted_geomean(x.to_numpy())),
    })  # fmt: skip
    table["sgm_rel"] = table.sgm_s / table.sgm_s.min()
    table["wall_over_solver"] = table.median_us / table.solver_median_us
    return soft, table


def clinical_table(runs: pd.DataFrame, soft: pd.DataFrame) -> pd.DataFrame:
    """Per soft-terminal run, the largest metric difference from the same run with CLARABEL, cvxpy,
    high accuracy, and the first step whose insulin differs."""
    # clinical metrics against CLARABEL, cvxpy, high accuracy, same run
    keycols = ["scenario", "controller", "seed"]
    mcols = [c for c in runs.columns if c.startswith(("day_and_night:", "overnight:"))]
    base = runs[
        (runs.solver == "CLARABEL")
        & (runs.path == "cvxpy")
        & (runs.profile == "high")
        & (runs.terminal == "soft")
    ]
    clin = []
    for _, r in runs[runs.terminal == "soft"].iterrows():
        b = base[(base[keycols] == r[keycols]).all(axis=1)]
        if b.empty:
            continue
        b0 = b.iloc[0]
        diff = max(abs(float(r[c]) - float(b0[c])) for c in mcols if not (pd.isna(r[c]) and pd.isna(b0[c])))
        ins_a, ins_b = np.asarray(r["insulin"]), np.asarray(b0["insulin"])
        div = np.flatnonzero(np.abs(ins_a - ins_b) > 1e-6)
        st = soft[(soft.solver == r.solver) & (soft.path == r.path) & (soft.profile == r.profile) & (soft.scenario == r.scenario)
                  & (soft.controller == r.controller) & (soft.seed == r.seed)]  # fmt: skip
        first = int(div[0]) if len(div) else -1
        why = ""
        if first >= 0:
            s = st[st.step == first]
            why = f"status {s.status.iloc[0]}, |u-u_ref| {s.du.iloc[0]:.2g} mU/min" if len(s) else ""
        clin.append({"solver": r.solver, "path": r.path, "profile": r.profile, "run": f"{r.scenario}/{r.controller}/s{r.seed}",
                     "max_metric_diff": diff, "first_divergent_step": first, "why": why})  # fmt: skip
    return pd.DataFrame(clin)


def hard_table(runs: pd.DataFrame, steps: pd.DataFrame) -> list[dict[str, Any]]:
    """Per solver, the hard-terminal run's statuses, command sources and outcome."""
    hard = runs[runs.terminal == "hard"]
    hsteps = steps[steps.terminal == "hard"]
    hard_rows = []
    for _, r in hard.iterrows():
        st = hsteps[hsteps.solver == r.solver]
        statuses = ", ".join(f"{k} {v}" for k, v in st.status.value_counts().items())
        fb = ", ".join(
            f"{c.split(':', 1)[1]} {int(r[c])}"
            for c in runs.columns
            if c.startswith("source:") and not pd.isna(r[c])
        )
        hard_rows.append({"solver": r.solver, "statuses": statuses, "commands": fb,
                          "<70 %": round(r["day_and_night:pct_lt_70"], 1), "70-180 %": round(r["day_and_night:pct_70_180"], 1),
                          "mean": round(r["day_and_night:mean"], 1)})  # fmt: skip
    return hard_rows


def shared_note(steps: pd.DataFrame) -> str:
    """The report's line naming the (solver, profile) pairs whose rows are the default run's."""
    runs = steps[["solver", "profile"]].drop_duplicates()  # a few dozen pairs, not every step
    pairs = sorted(
        (str(s), str(p)) for s, p in runs.itertuples(index=False) if same_as_default(str(s), str(p))
    )
    if not pairs:
        return "every solver and profile ran its own closed loops"
    named = ", ".join(f"{p} {s}" for s, p in pairs)
    return (f"same settings as `default` (solvers_bench/profiles.py), so the default run's rows under"
            f" the profile's name, not a second measurement: {named}")  # fmt: skip


def report(steps: pd.DataFrame, runs: pd.DataFrame, out: Path, quick: bool) -> str:
    """Write ``REPORT.md``, ``summary.csv`` and ``ecdf.png`` into ``out``; returns the report text."""
    soft, table = per_step_table(steps)
    fails = (
        soft[~soft.applied]
        .groupby(["solver", "path", "profile", "status"])
        .size()
        .rename("steps")
        .reset_index()
    )
    clin_df = clinical_table(runs, soft)
    hard_rows = hard_table(runs, steps)
    ecdf_plot(soft, out)
    fmt = table.reset_index().round({"median_us": 0, "p95_us": 0, "max_us": 0, "solver_median_us": 1, "overhead_share": 2,
                                     "success_pct": 1, "du_max": 6, "sgm_rel": 2, "wall_over_solver": 2})  # fmt: skip
    lines = [
        "# QP solvers inside the GP-MPC closed loop", "", *header_lines(),
        f"- mode: {'quick (1 day, random seed 1)' if quick else 'full (paper GP-MPC + MPC, random seeds 2, 3; 7 days each)'}",
        f"- {shared_note(steps)}",
        f"- success: status optimal and, natively, scaled primal/dual residual and gap <= {RES_TOL:g}; through cvxpy"
        f" (no duals in one convention) |u - u_ref| <= {U_TOL:g} mU/min against a high-accuracy Clarabel solve",
        "- times: wall time of the whole solve call (cvxpy: `Problem.solve`; native: parameter map + update + solve);"
        " solver time as the solver reports it (ProxQP and PIQP with their timings switched on)", "",
        "## Per-step time and accuracy", "", markdown(fmt), "",
        "![](ecdf.png)", "",
        "*Ours:* the ECDF of the per-step wall time of the solve call inside the closed loop, one panel per"
        " QP solver, the cvxpy and native paths by colour and the setting profiles by line style.", "",
        "## Failures by kind", "",
        markdown(fails) if len(fails) else "none", "",
        "## Did the solver change the clinical outcome? (against CLARABEL, cvxpy, high accuracy)", "",
        markdown(clin_df.round(4)) if len(clin_df) else "n/a", "",
        "## Hard terminal constraint y_N = 0 (the paper's formulation), MPC on `paper`, cvxpy path", "",
        markdown(pd.DataFrame(hard_rows)) if hard_rows else "n/a", "",
    ]  # fmt: skip
    text = "\n".join(lines)
    write_text(text, out / "REPORT.md")
    write_csv(table.reset_index(), out / "summary.csv")
    return text


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: a whole number >= 1")
    return value


def parser() -> argparse.ArgumentParser:
    """The command line; ``--help`` describes every option and runs nothing."""
    ap = argparse.ArgumentParser(
        prog="python -m solvers_bench.bench_solvers", description=__doc__,
        formatter_class=HelpFormatter,
    )  # fmt: skip
    ap.add_argument(
        "--quick",
        action="store_true",
        help="1 day, random scenario seed 1 (and a 1-day hard-terminal run) instead of the full "
        "7-day paper GP-MPC + MPC and random seeds 2, 3: the CI form, a few minutes",
    )
    ap.add_argument(
        "--jobs",
        type=_positive_int,
        default=default_jobs(),
        metavar="N",
        help="closed-loop runs in parallel processes (1 for timings: no second loop on the other core)",
    )
    ap.add_argument("--out", type=Path, default=Path("build/bench"), metavar="FOLDER",
                    help="where to write REPORT.md, summary.csv, steps.csv, runs.csv and ecdf.png")  # fmt: skip
    return ap


def shared_runs(jobs: list[Job]) -> dict[int, int]:
    """``{i: j}``: job ``i`` is not run, its rows are job ``j``'s, a ``default``-profile job of the
    list with the same solver, path and run whose settings are job ``i``'s
    (:func:`~solvers_bench.profiles.same_as_default`)."""
    index = {job: i for i, job in enumerate(jobs)}
    out = {}
    for i, (solver, path, profile, scenario, controller, seed, days, terminal) in enumerate(jobs):
        twin = (solver, path, "default", scenario, controller, seed, days, terminal)
        if same_as_default(solver, profile) and twin in index:
            out[i] = index[twin]
    return out


def run_jobs(jobs: list[Job], n_jobs: int) -> list[tuple[pd.DataFrame, dict[str, Any]]]:
    """Run every job (in ``n_jobs`` processes), reporting progress to stderr; results in job order.

    A job of :func:`shared_runs` is not run: its rows are its twin's, under its own profile's name
    (the same closed loop, to the last digit; its timings are the twin's measurement, not a
    second one)."""
    shared = shared_runs(jobs)
    todo = [i for i in range(len(jobs)) if i not in shared]
    progress = Progress(len(todo), "bench")
    done: dict[int, tuple[pd.DataFrame, dict[str, Any]]] = {}
    with ProcessPoolExecutor(n_jobs) as pool:
        futures = {pool.submit(_job, jobs[i]): i for i in todo}
        for f in as_completed(futures):
            i = futures[f]
            done[i] = f.result()
            solver, path, profile, scenario, controller, seed, _, terminal = jobs[i]
            progress.update(note=f"{solver} {path} {profile} {scenario}/{controller}/s{seed} {terminal}")
    progress.close()
    return [done[i] if i in done else relabel(done[shared[i]], jobs[i][2]) for i in range(len(jobs))]


def relabel(result: tuple[pd.DataFrame, dict[str, Any]], profile: str) -> tuple[pd.DataFrame, dict[str, Any]]:
    """A job's rows (its steps and its run) under another setting profile's name."""
    steps, run = result
    return steps.assign(profile=profile), {**run, "profile": profile}


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    args = parser().parse_args(argv)
    solvers = [s for s in SOLVERS if s in available()]
    jobs = build_jobs(args.quick, solvers)
    t0 = time.perf_counter()
    results = run_jobs(jobs, args.jobs)
    steps = pd.concat([r[0] for r in results], ignore_index=True)
    runs = pd.DataFrame([r[1] for r in results])
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(steps, args.out / "steps.csv")
    write_csv(runs.drop(columns=["insulin"]), args.out / "runs.csv")
    report(steps, runs, args.out, args.quick)
    shared = len(shared_runs(jobs))
    print(
        f"{len(jobs) - shared} closed-loop runs ({shared} more profiles with the default's settings share "
        f"their default run) in {time.perf_counter() - t0:.0f} s -> {args.out}/REPORT.md"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
