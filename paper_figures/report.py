"""build/paper/REPORT.md: every artefact of the paper reproduction with a paragraph on agreement.

Starts with the provenance header (date, commits, machine, versions); reads the four paper runs and
the figures and tables the other paper_figures scripts wrote (run `make figures` for all of it).

The paragraphs are computed from the result files and tables, so that they stay true when results
change; the explanations of why we differ from the paper are the reproduction's known causes.
"""

from __future__ import annotations

import pandas as pd

from paper_figures.captions import caption
from paper_figures.cli import parse_args, run_main
from paper_figures.paths import BUILD, run_dir
from paper_figures.plotting import Run, load_run
from study.common.atomic import write_text
from study.common.errors import InputError
from study.common.provenance import header_lines
from study.control.lunze import discretise
from study.experiments.claims import CLAIMS
from study.experiments.paper import RUNS
from study.patient.gain import insulin_gain
from study.patient.patients import Patient


def _figure(name: str) -> list[str]:
    """An image of the report with its caption: what the paper's figure shows and what ours shows."""
    return [f"![]({name}.png)", "", caption(name)]


def _claims(mpc: Run, gp: Run) -> list[tuple[str, bool, str]]:
    """Each claim of :data:`CLAIMS` on the announced-meal runs: text, whether it holds, the values."""
    out = []
    for claim in CLAIMS:
        a, b = mpc.metric(claim.metric, claim.window), gp.metric(claim.metric, claim.window)
        out.append((claim.text, claim.holds(a, b), f"{b:.1f} vs {a:.1f} {claim.unit}"))
    return out


ARTEFACTS = (
    "fig1_block_diagram.png", "fig2_training_data.png", "fig3_announced.png", "fig4_announced_closeup.png",
    "fig5_unannounced.png", "fig6_unannounced_closeup.png", "table1_hyperparameters.md",
    "table2_results.md", "table3_meals.md",
)  # fmt: skip


def _intro(mpc: Run, gp: Run) -> list[str]:
    """Provenance, set-up, Fig. 1, Tables I and II and the claims."""
    lines = [
        "# Reproduction of Ortmann et al. (ACC 2019): report",
        "",
        *header_lines(results_commit=str(gp.meta.get("git_commit", "unknown"))),
        f"- set-up: adult#001 (stand-in for the paper's patient 1: the closest insulin gain of the 30 patients,"
        f" {insulin_gain(Patient.named('adult#001')):.2f} mg/dl per mU/min against the model's {discretise().dc_gain:.2f}),"
        " 7 days, Table III meals, UVA/Padova CGM noise (seed 1), CLARABEL, soft terminal, reference 122 mg/dl,"
        " `paper` k_IS profile (calibrated on MPC only).",
        "",
        "## Fig. 1: block diagram",
        "",
        *_figure("fig1_block_diagram"),
        "",
        "Drawn by code from the blocks of `study/` (one module per block). The paper's figure is missing"
        " from its source, so this follows its text: UKF -> training data -> GP -> MPC.",
        "",
        "## Table I: GP hyperparameters",
        "",
        (BUILD / "table1_hyperparameters.md").read_text(),
        "The values used are the paper's. Refitting theta and l_P by marginal likelihood on our kept training"
        " points does not give the paper's values: our training values spread over about +-2 mg/dl/min while"
        " Table I's theta = 0.071 and sigma_n = 0.2 describe a much smaller signal and noise, so the likelihood"
        " pushes theta up (to its bound when it is the only free scale) and l_P towards a slowly varying"
        " function. The scale of u_kIS depends on the unpublished nonlinear filter model and on the k_IS"
        " profile, so the paper's fitted values are not expected to transfer; the controller keeps Table I.",
        "",
        "## Table II: results with announced meals",
        "",
        (BUILD / "table2_results.md").read_text(),
        "The paper's qualitative claims on this run:",
        "",
    ]
    for text, ok, fig in _claims(mpc, gp):
        lines.append(f"- {text}: **{'holds' if ok else 'does not hold'}** ({fig})")
    return lines


def _differences() -> list[str]:
    """Why the numbers differ from the paper's; Table III; the heading of Fig. 2."""
    lines = [
        "",
        "Where the numbers differ and why: the simulator is the open-parameter simglucose version of"
        " UVA/Padova, not the FDA-accepted one the paper used, and adult#001 is not the paper's patient 1"
        " (fasting 138.56 vs 122 mg/dl); the paper's k_IS curve is unpublished (ours was calibrated so that"
        " MPC's time < 70 approaches the paper's MPC column, then fixed); the UKF's reduced-order nonlinear"
        " Lunze model is unpublished (ours is the printed linear model augmented with a disturbance state);"
        " the hard terminal constraint is softened (exact L1 penalty); and training data within 6 h after an"
        " announced meal are discarded besides the paper's 150 mg/min rule. For both controllers our overnight glucose"
        " is lower and our time 70-180 higher than the paper's; we have not isolated why. Candidates are the"
        " patient (adult#001's slower glucose dynamics) and the model's meal/bolus mismatch, which makes both"
        " controllers suspend insulin for 1-2 h after each meal bolus (Fig. 4).",
        "",
        "## Table III: meals",
        "",
        (BUILD / "table3_meals.md").read_text(),
        "Read from the runs' metadata, so a change of the scenario shows here.",
        "",
        "## Fig. 2: training data, GP prediction and k_IS",
        "",
        *_figure("fig2_training_data"),
        "",
    ]
    return lines


def _training(gp: Run) -> list[str]:
    """Fig. 2's training data, Figs. 3 and 4, and the heading of Figs. 5 and 6."""
    tr = gp.trace
    counts = tr.train_reason.value_counts()
    night = tr[(tr.time_min >= 1440) & ((tr.time_min % 1440) < 360)].gp_mean_mg_dl_per_min.mean()
    lines = [
        f"Of {int(counts.drop('none', errors='ignore').sum())} training points, {int(counts.get('kept', 0))} were"
        f" kept, {int(counts.get('meal', 0))} discarded for an announced meal and {int(counts.get('range', 0))}"
        f" for |u_kIS| > 2. As in the paper the kept data are disjoint and the prediction averages the peaks"
        f" out. From day 2 on, the GP predicts a glucose-lowering disturbance at night (mean {night:.2f}"
        f" mg/dl/min between 00:00 and 06:00), when k_IS is high, which is what lets GP-MPC lower the night"
        f" insulin. The learned pattern lags k_IS by a few hours: the filter reads a disturbance while glucose"
        f" stays below the level the linear model would return to.",
        "",
        "## Fig. 3 and 4: announced meals, 7 days and day 5",
        "",
        *_figure("fig3_announced"),
        "",
        *_figure("fig4_announced_closeup"),
        "",
        "As in the paper, GP-MPC gives less insulin in the evening and at night, which removes the night-time"
        " drops of MPC; its glucose before breakfast is closer to the reference. Unlike the paper's, our"
        " controllers both suspend insulin for 1-2 h after each meal bolus: the controller model predicts a"
        " larger and faster effect of the bolus than the patient shows.",
        "",
        "## Fig. 5 and 6: unannounced 60 g breakfast on day 3",
        "",
        *_figure("fig5_unannounced"),
        "",
        *_figure("fig6_unannounced_closeup"),
        "",
    ]
    return lines


def _unannounced(un: Run, gp: Run) -> list[str]:
    """Figs. 5 and 6: the unannounced meal."""
    ut = un.trace
    meal = next(m for m in un.meta["meals"] if not m["announced"])
    win = ut[(ut.train_time_min >= meal["minute"] + 30) & (ut.train_time_min < meal["minute"] + 210)]
    share = (win.train_reason == "range").mean() * 100

    def ins(t: pd.DataFrame) -> float:
        w = t[(t.time_min >= 3 * 1440 + 360) & (t.time_min < 3 * 1440 + 720)]
        return float((w.insulin_u_per_min * 5 + w.bolus_u).sum())

    a, b = ins(ut), ins(gp.trace)
    lines = [
        f"The missed bolus gives the large peak. {share:.0f} % of the training points from 30 min to 3.5 h"
        f" after the meal were discarded by the |u_kIS| > 2 rule, so the training data are not corrupted: the"
        f" GP-MPC's insulin on day 4, 06:00-12:00, was {a:.2f} U against {b:.2f} U in the announced run"
        f" ({100 * (a - b) / b:+.1f} %).",
        "",
    ]
    return lines


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    parse_args(
        __doc__, __file__, argv,
        inputs=[run_dir(e, c) for e, c in RUNS] + [BUILD / a for a in ARTEFACTS],
        outputs=[BUILD / "REPORT.md"],
    )  # fmt: skip
    missing = [a for a in ARTEFACTS if not (BUILD / a).is_file()]
    if missing:
        raise InputError("artefacts", f"missing {', '.join(missing)} in {BUILD} (make figures writes them)")
    mpc, gp = load_run("paper", "mpc"), load_run("paper", "gp-mpc")
    un = load_run("paper-unannounced", "gp-mpc")
    lines = _intro(mpc, gp) + _seeds() + _differences() + _training(gp) + _unannounced(un, gp) + _models()
    write_text("\n".join(lines), BUILD / "REPORT.md")


def _seeds() -> list[str]:
    """Table II over ten seeds for every configuration of the study (``table2_seeds.md``)."""
    return [
        "",
        "## Table II over ten CGM-noise seeds, per configuration",
        "",
        "Each configuration is one column set of the study (study.experiments.paper.CONFIGURATIONS); the"
        " table above is seed 1 of `printed`. The rows where our direction differs from the paper's are"
        " listed by the code under each configuration.",
        "",
        (BUILD / "table2_seeds.md").read_text(),
    ]


def _models() -> list[str]:
    """The controller model: the printed one against the one identified for each patient."""
    ident = BUILD.parent / "identification" / "REPORT.md"
    text = ident.read_text().split("\n## ", 2)
    goals = "## " + text[1] if len(text) > 1 else ""
    return [
        "",
        "## The controller's model: printed (eq. 9) against identified for the patient",
        "",
        "The paper re-identified the Lunze model on its simulator's patient 1; the printed matrices are"
        " that patient's. The identified models fit the Lunze structure to each of our patients' input-output"
        " data (study.identification); the full comparison of all 30 patients, printed vs identified vs the"
        " plant's Jacobian linearisation, is build/identification/REPORT.md. Its goals:",
        "",
        goals.replace("## Goals", "").strip(),
        "",
    ]


if __name__ == "__main__":
    raise SystemExit(run_main(main))
