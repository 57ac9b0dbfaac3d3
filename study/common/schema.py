"""The output schema: every column the suite writes, with its unit and meaning.

One table per output file (closed-loop trace, open-loop CSV, metrics, sweep summary, benchmark
tables). ``docs/columns.md`` (shown on the site by ``docs/outputs.md``) is rendered from here by
``python -m paper_figures.columns``, and the tests fail if a written column has no entry.

A column name may hold placeholders in angle brackets, ``<window>:<metric>`` for example; each
placeholder stands for one of the names listed in :data:`PLACEHOLDERS`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True)
class Column:
    """One column: ``name`` (may hold ``<placeholder>``s), ``unit`` (``1`` for a pure number,
    ``text`` for labels, ``bool`` for flags) and ``meaning``; for the trace, ``controller`` marks
    a column the controller fills (its :class:`~study.control.interface.Command`'s
    ``diagnostics``) and ``default`` the value a controller that does not report it gets
    (None: by unit, see :meth:`empty`); ``forecast`` one the loop takes from the controller's
    :class:`~study.control.interface.Forecast` (NaN for a controller without one)."""

    name: str
    unit: str
    meaning: str
    controller: bool = False
    default: float | int | str | bool | None = None
    forecast: bool = False

    def empty(self) -> float | int | str | bool:
        """The value of a column nobody filled: ``default``, else ``""`` for text, False for a
        flag, NaN for a number."""
        if self.default is not None:
            return self.default
        if self.unit == "text":
            return ""
        return False if self.unit == "bool" else math.nan


@dataclass(frozen=True)
class Table:
    """One output file or report table: ``name`` (how the docs call it), ``written_by`` and its
    columns in the order written."""

    name: str
    written_by: str
    about: str
    columns: tuple[Column, ...]


#: Glycaemic metrics (rows of metrics.csv, and the ``<metric>`` of ``<window>:<metric>`` columns).
METRICS: tuple[Column, ...] = (
    Column("pct_lt_54", "%", "share of samples with BG < 54 mg/dl (level-2 hypoglycaemia)"),
    Column("pct_lt_60", "%", "share of samples with BG < 60 mg/dl"),
    Column("pct_lt_70", "%", "share of samples with BG < 70 mg/dl (hypoglycaemia)"),
    Column("pct_70_140", "%", "share of samples with 70 <= BG <= 140 mg/dl"),
    Column("pct_70_180", "%", "share of samples with 70 <= BG <= 180 mg/dl (time in range)"),
    Column("pct_gt_180", "%", "share of samples with BG > 180 mg/dl (hyperglycaemia)"),
    Column("pct_gt_250", "%", "share of samples with BG > 250 mg/dl"),
    Column("pct_gt_300", "%", "share of samples with BG > 300 mg/dl"),
    Column("mean", "mg/dl", "mean BG"),
    Column("median", "mg/dl", "median BG"),
    Column("sd", "mg/dl", "standard deviation of BG (population, ddof = 0)"),
    Column("cv", "1", "coefficient of variation, SD / mean"),
    Column("mean_at_0700", "mg/dl", "mean BG of the samples at exactly 07:00 (day and night only)"),
    Column("lbgi", "1", "low blood glucose index (Kovatchev 1997): mean of 10 f^2 over samples with f < 0, "
           "f = 1.509 (ln(BG)^1.084 - 5.381); above 5 is a high risk of hypoglycaemia"),
    Column("hbgi", "1", "high blood glucose index: the same mean over samples with f > 0; above 9 is a "
           "high risk of hyperglycaemia"),
    Column("gmi", "%", "glucose management indicator (Bergenstal 2018), 3.31 + 0.02392 mean: the HbA1c "
           "the mean BG corresponds to"),
)  # fmt: skip

#: Metric windows (the ``window`` of metrics.csv).
WINDOWS: tuple[Column, ...] = (
    Column("day_and_night", "text", "every 5-min sample of the run"),
    Column("overnight", "text", "samples with 00:00 <= time of day < 06:00"),
)

#: Command sources (``command_source`` of the trace; the ``<source>`` of ``source:<source>``).
SOURCES: tuple[Column, ...] = (
    Column("cftoc", "text", "the CFTOC's first input, solved to optimality"),
    Column("fallback_soft", "text", "the hard terminal problem failed; its soft-terminal version was used"),
    Column("fallback_shifted_plan", "text", "the solve failed; the previous plan shifted by one step"),
    Column("fallback_basal", "text", "the solve failed with no plan left, glucose above the "
           "reference: basal"),
    Column("fallback_suspend", "text", "the solve failed with no plan left, glucose below the reference "
           "or unknown: insulin suspended"),
    Column("basal", "text", "the basal-bolus baseline: the patient's basal rate"),
    Column("correction", "text", "the basal-bolus baseline: basal with a correction bolus at a meal"),
    Column("oref", "text", "oref0 / oref1: the temp basal it runs (or the scheduled basal when none runs or "
           "it expired), with oref1's super micro-bolus"),
    Column("oref_fault", "text", "oref0 / oref1: the Node process crashed, hung or answered malformed "
           "(solver_status says which): basal, the temp cancelled"),
    Column("oref_no_cgm", "text", "oref0 / oref1: no CGM reading accepted yet, oref0 not asked: basal"),
)  # fmt: skip

PLACEHOLDERS: dict[str, tuple[str, ...]] = {
    "window": tuple(c.name for c in WINDOWS),
    "metric": tuple(c.name for c in METRICS),
    "source": tuple(c.name for c in SOURCES),
}

_C = Column

TRACE = Table("trace.csv", "study run, study sweep (runs/<key>/), paper_figures.run_experiments",
              "one row per 5-min control tick of a closed-loop run", (
    _C("time_min", "min", "time since 00:00 of day 1 at the tick"),
    _C("bg_mg_dl", "mg/dl", "plasma glucose of the virtual patient at the tick (the truth, not measured)"),
    _C("cgm_mg_dl", "mg/dl", "CGM reading the controller received (NaN: no reading; faults applied)"),
    _C("insulin_u_per_min", "U/min", "basal-channel insulin delivered, mean over the 5 min from the tick"),
    _C("bolus_u", "U", "bolus insulin delivered at the tick"),
    _C("cho_g", "g", "carbohydrate eaten in the 5 min from the tick"),
    _C("announced_g", "g", "carbohydrate announced to the controller at the tick"),
    _C("unannounced_g", "g", "carbohydrate of a meal starting at the tick that was not announced"),
    _C("k_is", "1", "insulin-sensitivity multiplier k_IS(t) of the patient (scales Vmx and kp3)"),
    _C("gp_mean_mg_dl_per_min", "mg/dl/min", "GP's predicted disturbance u_kIS for the tick's first "
       "horizon step (0 for MPC)", controller=True),
    _C("gp_std_mg_dl_per_min", "mg/dl/min", "GP's predictive standard deviation there", controller=True),
    _C("gp_mean_end_mg_dl_per_min", "mg/dl/min", "GP's predicted u_kIS for the horizon's last step, "
       "time_min + Ts (N - 1) (0 for MPC): what the held-out report scores against the point formed "
       "then", controller=True),
    _C("train_time_min", "min", "time of the training point formed at this tick (eq. 4; NaN: none)",
       controller=True),
    _C("train_value_mg_dl_per_min", "mg/dl/min", "its value u_kIS", controller=True),
    _C("train_kept", "bool", "whether the point was added to the GP's training data", controller=True),
    _C("train_reason", "text", "kept, or why discarded: meal (after an announced meal), range "
       "(|u_kIS| > 2), sensor (no accepted CGM reading), none (no point formed)", controller=True,
       default="none"),
    _C("solver_status", "text", "status of the CFTOC solve (optimal, infeasible, exception: ..., "
       "'->soft' appended when the soft-terminal problem replaced the hard one)", controller=True),
    _C("command_source", "text", "where the command came from: cftoc or a fallback (see command sources)"),
    _C("solve_time_s", "s", "wall time of the whole solve call (machine-dependent)", controller=True),
    _C("solver_time_s", "s", "the solver's own reported time (machine-dependent; NaN if not reported)",
       controller=True),
    _C("iterations", "1", "solver iterations (-1: not reported or no solve)", controller=True, default=-1),
    _C("disturbance_est_mg_dl_per_min", "mg/dl/min", "the filter's estimate of the disturbance state",
       controller=True),
    _C("glucose_est_mg_dl", "mg/dl", "the filter's estimate of glucose", controller=True),
    _C("glucose_pred_mg_dl", "mg/dl", "glucose the controller model predicts prediction_min (30 min) ahead "
       "under the command (the safety layer's low-glucose suspend; NaN: no model)", forecast=True),
    _C("glucose_forecast_low_mg_dl", "mg/dl", "lowest glucose of the controller model's forecast over "
       "forecast_min (360 min) with basal continuing, from the reading (the safety layer's forecast "
       "suspend; NaN: none)", forecast=True),
    _C("sensor", "text", "CGM guard's verdict on the reading: ok, missing, range, jump, stuck"),
    _C("safety", "text", "what the safety layer or bolus gate changed ('' nothing): nonfinite, clipped, "
       "low_glucose_suspend, forecast_low_suspend, hourly_limit, no_cgm_basal, iob_limit, meal_unconfirmed, "
       "bolus_withheld_..."),
    _C("fault", "text", "fault injected at the tick ('' none), e.g. cgm_gap, solver_status; a meal's "
       "fault (meal_forgot, meal_phantom, meal_size) at the tick of the meal's start"),
    _C("controller_reason", "text", "the controller's own explanation of its command (oref0's reason text; "
       "'' for the others)", controller=True),
    _C("eventual_bg_mg_dl", "mg/dl", "the controller's eventual glucose (oref0's eventualBG; NaN for the "
       "others)", controller=True),
    _C("iob_u", "U", "insulin on board as the controller counts it (oref0's IOB; NaN for the others)",
       controller=True),
    _C("cob_g", "g", "carbohydrate on board as the controller counts it (oref0's COB; NaN for the others)",
       controller=True),
    _C("bolus_asked_u", "U", "extra bolus the controller asked for at the tick (oref1's SMB, the "
       "baseline's correction), before the safety layer and the pump"),
))  # fmt: skip

OPEN_LOOP = Table("open-loop CSV", "study simulate, paper_figures.open_loop_demo",
                  "one row per minute of an open-loop run", (
    _C("time_min", "min", "time since 00:00 of day 1"),
    _C("bg_mg_dl", "mg/dl", "plasma glucose"),
    _C("cgm_mg_dl", "mg/dl", "the last CGM reading (the sensor samples every few minutes)"),
    _C("insulin_u_per_min", "U/min", "insulin delivered in the minute (basal plus bolus)"),
    _C("cho_g_per_min", "g/min", "carbohydrate eaten in the minute"),
    _C("k_is", "1", "insulin-sensitivity multiplier k_IS(t)"),
))  # fmt: skip

METRICS_CSV = Table("metrics.csv", "study run, study sweep, paper_figures.run_experiments",
                    "long table of the glycaemic metrics of one run (see metrics and windows)", (
    _C("window", "text", "day_and_night or overnight"),
    _C("metric", "text", "metric name (see metrics)"),
    _C("value", "see metric", "its value; empty when the window has no sample for it"),
))  # fmt: skip

SWEEP_SUMMARY = Table("summary.csv (sweep)", "study sweep", "one row per configuration of a sweep", (
    _C("key", "text", "result key: hash of the configuration, code version and the identified model read "
                      "(the run's folder runs/<key>)"),
    _C("patient", "text", "virtual patient, e.g. adult#001"),
    _C("controller", "text", "mpc, gp-mpc, basal-bolus, oref0, oref1 or a registered one"),
    _C("scenario", "text", "meal scenario: a name of study scenarios (paper, random, everyday, ...)"),
    _C("seed", "1", "seed of the CGM noise and the random scenario"),
    _C("solver", "text", "QP solver of the CFTOC"),
    _C("sensitivity", "text", "k_IS(t) profile name or file"),
    _C("days", "d", "length of the run"),
    _C("faults", "text", "injected faults as kind=count,... ('none' without)"),
    _C("failure_reason", "text", "why the run failed ('' if it did not; its metrics are then empty)"),
    _C("model", "text", "controller model: identified, paper or per-patient"),
    _C("meal_size", "text", "meal sizes: paper (as the scenario has them) or weight (scaled by body weight)"),
    _C("profile", "text", "controller profile of an MPC: paper or clinical (paper for every baseline)"),
    _C("<window>:<metric>", "see metric", "the run's metric over the window"),
    _C("commands:<source>", "%", "share of the run's ticks whose command came from that source"),
))  # fmt: skip

BENCH_SUMMARY = Table("summary.csv (benchmark)", "solvers_bench.bench_solvers",
                      "per solver, path and profile, over every soft-terminal step of every run", (
    _C("solver", "text", "QP solver"),
    _C("path", "text", "cvxpy (Problem.solve) or native (QP matrices built once, solver called directly)"),
    _C("profile", "text", "setting profile: default, high (eps 1e-9), tuned (where its settings are "
       "default's, the default run's rows again)"),
    _C("median_us", "us", "median wall time of the solve call per step"),
    _C("p95_us", "us", "95th percentile of it"),
    _C("max_us", "us", "largest"),
    _C("solver_median_us", "us", "median of the solver's own reported time"),
    _C("overhead_share", "1", "(wall - solver time) / wall time, summed over steps: the share spent outside "
       "the solver. Negative when the solver reports more time than the whole call took, as Clarabel's "
       "solve_time does on the native path: then only wall_s measures the step"),
    _C("success_pct", "%", "steps whose status is optimal and whose point is accurate: natively scaled "
       "residuals and gap <= 1e-6, through cvxpy |u - u_ref| <= 1e-2 mU/min"),
    _C("iter_median", "1", "median iterations"),
    _C("du_max", "mU/min", "largest |u - u_ref| against a high-accuracy native "
       "Clarabel solve of the same step"),
    _C("sgm_s", "s", "shifted geometric mean of the per-step wall time, shift "
       "10 us (qpbenchmark's aggregate)"),
    _C("sgm_rel", "1", "sgm_s relative to the fastest row (1 = fastest)"),
    _C("wall_over_solver", "1", "median_us / solver_median_us: how much the call costs beyond the solver"),
))  # fmt: skip

_RUN_KEYS = (
    _C("solver", "text", "QP solver"),
    _C("path", "text", "cvxpy or native"),
    _C("profile", "text", "setting profile"),
    _C("scenario", "text", "meal scenario"),
    _C("controller", "text", "mpc or gp-mpc"),
    _C("seed", "1", "seed of CGM noise and scenario"),
    _C("terminal", "text", "soft (exact L1 penalty) or hard (y_N = 0) terminal constraint"),
)

BENCH_STEPS = Table("steps.csv (benchmark)", "solvers_bench.bench_solvers", "one row per control step of "
                    "every benchmark run", (
    _C("wall_s", "s", "wall time of the solve call"),
    _C("solver_s", "s", "the solver's own reported time"),
    _C("iterations", "1", "solver iterations"),
    _C("status", "text", "solve status"),
    _C("applied", "bool", "whether the solution was usable (optimal)"),
    _C("du", "mU/min", "max |u - u_ref| over the plan against the high-accuracy "
       "reference (NaN if either failed)"),
    _C("prim", "1", "primal residual scaled by 1 + max|g| (native path; NaN through cvxpy)"),
    _C("dual", "1", "dual residual scaled by 1 + max|q| (native path)"),
    _C("gap", "1", "duality gap scaled by 1 + |objective| (native path)"),
    *_RUN_KEYS,
    _C("step", "1", "control step index from 0"),
))  # fmt: skip

BENCH_RUNS = Table("runs.csv (benchmark)", "solvers_bench.bench_solvers", "one row per benchmark run", (
    *_RUN_KEYS,
    _C("<window>:<metric>", "see metric", "the run's metric over the window"),
    _C("loop_wall_s", "s", "wall time of the whole closed loop"),
    _C("source:<source>", "1", "control steps whose command came from this source"),
))  # fmt: skip

BENCH_CLINICAL = Table("clinical-outcome table (benchmark REPORT.md)", "solvers_bench.bench_solvers",
                       "per run, against the same run with CLARABEL, cvxpy, high accuracy", (
    _C("solver", "text", "QP solver"),
    _C("path", "text", "cvxpy or native"),
    _C("profile", "text", "setting profile"),
    _C("run", "text", "scenario/controller/seed"),
    _C("max_metric_diff", "see metric", "largest absolute difference of any metric (pp for % metrics)"),
    _C("first_divergent_step", "1", "first step whose insulin differs by more than 1e-6 U/min (-1 = none)"),
    _C("why", "text", "status and |u - u_ref| at that step"),
))  # fmt: skip

BENCH_HARD = Table("hard-terminal table (benchmark REPORT.md)", "solvers_bench.bench_solvers",
                   "MPC on paper with the paper's hard terminal constraint, cvxpy path", (
    _C("solver", "text", "QP solver"),
    _C("statuses", "text", "solve statuses with their step counts"),
    _C("commands", "text", "command sources with their step counts"),
    _C("<70 %", "%", "time < 70 mg/dl, day and night"),
    _C("70-180 %", "%", "time 70-180 mg/dl, day and night"),
    _C("mean", "mg/dl", "mean BG"),
))  # fmt: skip

BENCH_FAILURES = Table("failures table (benchmark REPORT.md)", "solvers_bench.bench_solvers",
                       "soft-terminal steps whose solution was not applied", (
    _C("solver", "text", "QP solver"),
    _C("path", "text", "cvxpy or native"),
    _C("profile", "text", "setting profile"),
    _C("status", "text", "solve status"),
    _C("steps", "1", "number of steps"),
))  # fmt: skip

TABLES: tuple[Table, ...] = (TRACE, OPEN_LOOP, METRICS_CSV, SWEEP_SUMMARY, BENCH_SUMMARY, BENCH_STEPS,
                             BENCH_RUNS, BENCH_CLINICAL, BENCH_HARD, BENCH_FAILURES)  # fmt: skip


def _pattern(name: str) -> re.Pattern[str]:
    parts = re.split(r"<(\w+)>", name)
    regex = "".join(
        re.escape(p) if i % 2 == 0 else "(" + "|".join(map(re.escape, PLACEHOLDERS[p])) + ")"
        for i, p in enumerate(parts)
    )
    return re.compile(regex + r"\Z")


def entry(table: Table, column: str) -> Column | None:
    """The schema entry of ``column`` in ``table`` (exact name first, then placeholders), or None."""
    for c in table.columns:
        if c.name == column:
            return c
    for c in table.columns:
        if "<" in c.name and _pattern(c.name).match(column):
            return c
    return None


def undocumented(table: Table, columns: Iterable[object]) -> list[str]:
    """The columns of ``columns`` that have no entry in ``table``."""
    return [str(c) for c in columns if entry(table, str(c)) is None]


def _rows(columns: tuple[Column, ...]) -> list[str]:
    if not any(c.controller or c.forecast for c in columns):
        out = ["| column | unit | meaning |", "|---|---|---|"]
        return out + [f"| `{c.name}` | {c.unit} | {c.meaning.replace('|', '/')} |" for c in columns]
    # the trace: say which columns a controller fills (Command.diagnostics) and what it gets if not
    out = ["| column | unit | meaning | filled by |", "|---|---|---|---|"]
    for c in columns:
        empty = c.empty()
        nan = isinstance(empty, float) and math.isnan(empty)
        shown = "''" if empty == "" else "NaN" if nan else str(empty)
        by = (
            f"controller (else {shown})"
            if c.controller
            else "controller's forecast()"
            if c.forecast
            else "loop"
        )
        out.append(f"| `{c.name}` | {c.unit} | {c.meaning.replace('|', '/')} | {by} |")
    return out


def render_markdown() -> str:
    """The Markdown section documenting every output column (``docs/columns.md``)."""
    lines = [
        "## Output columns",
        "",
        "Generated from `study/common/schema.py` by `python -m paper_figures.columns`; do not edit by"
        " hand. `<window>`, `<metric>` and `<source>` in a column name stand for each name in the"
        " lists at the end.",
        "",
    ]
    for t in TABLES:
        lines += [f"### {t.name}", "", f"{t.about[0].upper()}{t.about[1:]}; written by {t.written_by}.", ""]
        lines += [*_rows(t.columns), ""]
    for title, cols in (("Metrics (`<metric>`)", METRICS), ("Windows (`<window>`)", WINDOWS),
                        ("Command sources (`<source>`)", SOURCES)):  # fmt: skip
        lines += [f"### {title}", "", *_rows(cols), ""]
    return "\n".join(lines)
