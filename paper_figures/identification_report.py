"""build/identification/REPORT.md: the identified controller models of all 30 patients.

A pure function of the stored models (``study/data/models/<patient>.json``, written by
``make models``): printed eq. 9 vs identified vs the plant's Jacobian linearisation on the
validation experiment and on the fixed ``paper``-scenario test (NRMSE fit, RMSE), the
steady-state insulin gain against the plant's measured one, adult#001's single-event responses,
the goals, and the residuals binned by meal size, glucose level and time since bolus.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from study.common.atomic import write_text
from study.common.report import markdown
from study.control.lunze_nonlinear import LINEAR_GUT, PRODUCTION_SHARE, GutEmptying
from study.identification.evaluate import RESPONSE_MIN
from study.identification.experiment import TICK_MIN
from study.identification.fit import LunzeModel, TickInputs
from study.identification.fit_nonlinear import NonlinearFitConfig, simulate_nonlinear
from study.identification.identify import BOLUS_CHECK_U, MEAL_CHECK_G
from study.identification.store import read_model
from study.patient.patients import patient_names

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "build" / "identification" / "REPORT.md"
KINDS = ("printed", "identified", "jacobian")


def _row(rec: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"patient": rec["patient"]}
    for test in ("validation", "fixed"):
        for k in KINDS:
            row[f"{test} fit {k} %"] = rec["scores"][test][k]["fit_pct"]
        for k in KINDS:
            row[f"{test} RMSE {k}"] = rec["scores"][test][k]["rmse_mg_dl"]
    row["validation fit FIR %"] = rec["linear_reference"]["validation_fit_pct"]
    row["fixed fit FIR %"] = rec["linear_reference"]["fixed_fit_pct"]
    row["start"] = rec["fit"]["start"]
    row["evaluations"] = rec["fit"]["nfev"]
    dc = rec["dc_gain"]
    row["DC plant"] = dc["plant"]
    for k in KINDS:
        row[f"DC {k}"] = dc[k]
    row["DC identified / plant"] = dc["identified"] / dc["plant"]
    return row


def _fmt(frame: pd.DataFrame, digits: int = 1) -> pd.DataFrame:
    out = frame.copy()
    for c in out.columns:
        if out[c].dtype.kind == "f":
            out[c] = out[c].map(lambda v: f"{v:.{digits}f}")
    return out


def _goals(table: pd.DataFrame, adult: dict[str, Any]) -> list[str]:
    fixed = table["fixed fit identified %"]
    ratio = table["DC identified / plant"]
    resp = adult["responses"]
    meal = resp["meal_peak"]["identified"] / resp["meal_peak"]["plant"] - 1.0
    nadir = resp["bolus_nadir"]["identified"] / resp["bolus_nadir"]["plant"] - 1.0
    a1 = float(fixed[table["patient"] == "adult#001"].iloc[0])
    worst = table["patient"].iloc[int(np.argmin(fixed.to_numpy()))]
    beats = int((table["validation fit identified %"] > table["validation fit jacobian %"]).sum())

    def mark(ok: bool) -> str:
        return "met" if ok else "NOT met"

    return [
        f"- fixed test, adult#001 >= 85 %: {a1:.1f} % ({mark(a1 >= 85)})",
        f"- fixed test, median >= 75 %: {fixed.median():.1f} % ({mark(fixed.median() >= 75)})",
        f"- fixed test, every patient >= 50 %: lowest {fixed.min():.1f} % "
        f"({worst}; {int((fixed >= 50).sum())} of {len(fixed)} reach it; "
        f"{mark(bool((fixed >= 50).all()))})",
        f"- steady-state insulin gain within 10 % of the plant's: identified/plant in "
        f"[{ratio.min():.3f}, {ratio.max():.3f}] ({mark(bool(((ratio - 1).abs() <= 0.10).all()))})",
        f"- adult#001 75 g meal peak within 15 %: {resp['meal_peak']['identified']:.1f} vs plant "
        f"{resp['meal_peak']['plant']:.1f} mg/dl ({meal:+.1%}; {mark(abs(meal) <= 0.15)})",
        f"- adult#001 7.5 U bolus nadir within 15 %: {resp['bolus_nadir']['identified']:.1f} vs plant "
        f"{resp['bolus_nadir']['plant']:.1f} mg/dl ({nadir:+.1%}; {mark(abs(nadir) <= 0.15)})",
        f"- identified beats the Jacobian linearisation on validation: {beats} of {len(table)} patients",
    ]


def variant_response(rec: dict[str, Any], meal_g: float, bolus_u: float) -> tuple[float, float]:
    """The stored nonlinear variant's single-event response from basal (12 h, nothing else): the
    peak rise after a meal or the deepest drop after a bolus (mg/dl) and its time (min), stepped as
    the filter steps it (the record's own gut term, uptake factor and floor)."""
    nl = rec["nonlinear"]
    model = LunzeModel(np.array(nl["a"]), np.array(nl["b"]), float(nl["meal_scale"]))
    cfg = NonlinearFitConfig(**nl["fit"]["config"])
    g = nl.get("gut") or {"form": "linear"}
    gut = LINEAR_GUT if g["form"] == "linear" else GutEmptying(g["form"], g["q_ref"], g["r"], g["b"], g["d"])
    n = RESPONSE_MIN // TICK_MIN
    meal, bolus = np.zeros(n), np.zeros(n)
    meal[0], bolus[0] = meal_g, bolus_u
    gb = float(rec["gb_mg_dl"])
    inp = TickInputs(np.zeros(n), meal, bolus, np.zeros(n), gb)
    dev = simulate_nonlinear(model, float(nl["gamma"]), inp, cfg, rho=float(nl["rho"]), gut=gut) - gb
    k = int(np.argmax(dev) if meal_g > 0 else np.argmin(dev))
    return float(dev[k]), float(k * TICK_MIN)


def _responses(rec: dict[str, Any]) -> pd.DataFrame:
    rows = []
    for label, r in rec["responses"].items():
        row = {"test": label}
        for k in ("plant", *KINDS[:2]):
            row[k] = f"{r[k]:.1f} mg/dl at {r[f'{k}_minute'] / 60:.1f} h"
        if "nonlinear" in rec:
            args = (MEAL_CHECK_G, 0.0) if label == "meal_peak" else (0.0, BOLUS_CHECK_U)
            value, minute = variant_response(rec, *args)
            row["nonlinear variant"] = f"{value:.1f} mg/dl at {minute / 60:.1f} h"
        rows.append(row)
    return pd.DataFrame(rows)


def _residuals(records: list[dict[str, Any]], test: str, variant: bool = False) -> pd.DataFrame:
    """Bias and RMSE per bin, pooled over patients (median of the per-patient values); of the
    nonlinear variant if ``variant``."""
    rows: dict[tuple[str, str], dict[str, list[float]]] = {}
    for rec in records:
        for r in (rec["nonlinear"] if variant else rec)["residuals"][test]:
            d = rows.setdefault((r["group"], r["bin"]), {"n": [], "bias": [], "rmse": []})
            d["n"].append(r["n"])
            if r["n"]:
                d["bias"].append(r["bias"])
                d["rmse"].append(r["rmse"])
    out = []
    for (group, label), d in rows.items():
        out.append(
            {
                "group": group,
                "bin": label,
                "samples (all patients)": int(sum(d["n"])),
                "median bias mg/dl": float(np.median(d["bias"])) if d["bias"] else float("nan"),
                "median RMSE mg/dl": float(np.median(d["rmse"])) if d["rmse"] else float("nan"),
            }
        )
    return pd.DataFrame(out)


def _bin(rec: dict[str, Any], test: str, group: str, label: str) -> dict[str, Any]:
    return next(r for r in rec["residuals"][test] if r["group"] == group and r["bin"] == label)


def _misses(records: list[dict[str, Any]], threshold: float = 50.0, variant: bool = False) -> pd.DataFrame:
    """Patients under ``threshold`` % on the fixed test: the linear ceiling (FIR), the share of
    time the plant spends below 70 mg/dl, and the model's bias there, at 70-140 mg/dl and within 4 h
    of a meal of 80 g or more; of the nonlinear variant (its own fit and residuals) if ``variant``,
    of the identified linear model otherwise."""
    rows = []
    key = "nonlinear" if variant else "identified"
    label = f"fixed fit {key} %"
    for rec in records:
        src = rec["nonlinear"] if variant else rec
        fixed = src["scores"]["fixed"][key]["fit_pct"]
        if fixed >= threshold:
            continue
        low, mid = _bin(src, "fixed", "glucose mg/dl", "< 70"), _bin(src, "fixed", "glucose mg/dl", "70-140")
        total = sum(r["n"] for r in src["residuals"]["fixed"] if r["group"] == "glucose mg/dl")
        rows.append(
            {
                "patient": rec["patient"],
                label: fixed,
                "fixed fit FIR %": rec["linear_reference"]["fixed_fit_pct"],
                "plant time < 70 mg/dl %": 100.0 * low["n"] / total,
                "bias < 70": low["bias"],
                "bias 70-140": mid["bias"],
                "bias after >= 80 g meal": _bin(src, "fixed", "last meal", ">= 80 g")["bias"],
            }
        )
    return pd.DataFrame(rows)


def _variant_misses(records: list[dict[str, Any]]) -> list[str]:
    """The variant's patients under 50 % on the fixed test, with the evidence (or that there are none)."""
    if not all("nonlinear" in r for r in records):
        return []
    frame = _misses(records, variant=True)
    head = "The nonlinear variant (its own residuals on the fixed test):\n"
    if frame.empty:
        return [head, "none: every patient reaches 50 % with the variant.\n"]
    return [head, markdown(_fmt(frame))]


def _variant_structure(records: list[dict[str, Any]]) -> str:
    """The paragraph that describes the stored variants' structure (from the first record; the
    production floor's share from all of them, which must agree)."""
    s0 = records[0]["nonlinear"]
    shares = {r["nonlinear"]["fit"]["config"].get("production_share", PRODUCTION_SHARE) for r in records}
    if len(shares) != 1:
        raise ValueError(f"the stored variants have different production shares {sorted(shares)}")
    share = float(shares.pop())
    return (
        f"Structure: {s0['structure']}; glucose state of the uptake factor {s0['glucose_state']}; "
        "the insulin-dependent uptake of row 4 made multiplicative in glucose, so insulin lowers "
        "glucose less at low glucose, as in the plant (`study/control/lunze_nonlinear.py`). Fitted "
        "from the linear fit (its parameters refined with gamma) on the same training data; its "
        "Jacobian at basal is "
        "its own linear part, which the `identified-nonlinear` controller uses in the CFTOC. The "
        f"gut term ({(s0.get('gut') or {}).get('form', 'linear')}; `gut r`, `gut b`, `gut d`): for "
        "`clock`, the outflow of the liquid stomach x11 runs at r times its linear rate while the "
        "solid fraction x12 / (x12 + x11 + 1 g) is between d and b, at the linear rate outside: "
        "the plant's size-dependent emptying as a profile in time after each meal. The production "
        "floor (`production floor` in the structure; `floor mg/dl/min`): the row-4 insulin rate "
        f"(share {share:g} of it) is bounded below by the basal production carried to row 4, as the "
        "plant's max(EGP, 0), so after a large bolus insulin stops lowering glucose through the "
        "liver; the glucose factor multiplies the floored rate, so the bound is `floor` at basal "
        "glucose, larger above it and smaller below it.\n"
    )


def _nonlinear(records: list[dict[str, Any]], table: pd.DataFrame) -> list[str]:
    """The reduced nonlinear variant beside the linear model: fits, gamma, gain, and the goals."""
    if not all("nonlinear" in r for r in records):
        return ["The stored models carry no nonlinear variant (`make models` adds it).\n"]
    rows = []
    for rec in records:
        nl = rec["nonlinear"]
        rows.append(
            {
                "patient": rec["patient"],
                "validation fit linear %": rec["scores"]["validation"]["identified"]["fit_pct"],
                "validation fit nonlinear %": nl["scores"]["validation"]["nonlinear"]["fit_pct"],
                "fixed fit linear %": rec["scores"]["fixed"]["identified"]["fit_pct"],
                "fixed fit nonlinear %": nl["scores"]["fixed"]["nonlinear"]["fit_pct"],
                "fixed fit FIR %": rec["linear_reference"]["fixed_fit_pct"],
                "fixed fit nonlinear's linear part %": nl["scores"]["fixed"]["jacobian_linear"]["fit_pct"],
                "gamma": nl["gamma"],
                "gut r": (nl.get("gut") or {}).get("r", 1.0),
                "gut b": (nl.get("gut") or {}).get("b", float("nan")),
                "gut d": (nl.get("gut") or {}).get("d", float("nan")),
                "floor mg/dl/min": nl.get("production_floor_mg_dl_min") or float("nan"),
                "DC / plant": nl["dc_gain"] / rec["dc_gain"]["plant"],
                "fit s": nl["fit"]["seconds"],
            }
        )
    frame = pd.DataFrame(rows)
    fixed = frame["fixed fit nonlinear %"]
    a1 = float(fixed[frame["patient"] == "adult#001"].iloc[0])
    ratio = frame["DC / plant"]
    better = int((frame["validation fit nonlinear %"] > frame["validation fit linear %"]).sum())

    def mark(ok: bool) -> str:
        return "met" if ok else "NOT met"

    med = pd.DataFrame([{"patient": "median", **frame.drop(columns=["patient"]).median().to_dict()}])
    return [
        _variant_structure(records),
        f"- fixed test, adult#001 >= 85 %: {a1:.1f} % ({mark(a1 >= 85)})",
        f"- fixed test, median >= 75 %: {fixed.median():.1f} % ({mark(fixed.median() >= 75)})",
        f"- fixed test, every patient >= 50 %: lowest {fixed.min():.1f} % "
        f"({frame.patient.iloc[int(np.argmin(fixed.to_numpy()))]}; {int((fixed >= 50).sum())} of "
        f"{len(fixed)} reach it; {mark(bool((fixed >= 50).all()))})",
        f"- steady-state insulin gain within 10 % of the plant's: [{ratio.min():.3f}, {ratio.max():.3f}] "
        f"({mark(bool(((ratio - 1).abs() <= 0.10).all()))})",
        f"- nonlinear beats linear on validation: {better} of {len(frame)} patients\n",
        markdown(_fmt(pd.concat([frame, med], ignore_index=True), 2)),
    ]


def build_report(models_dir: Path | None = None) -> str:
    """The report's Markdown text."""
    records = [read_model(n, models_dir) for n in patient_names()]
    table = pd.DataFrame([_row(r) for r in records])
    adult = next(r for r in records if r["patient"] == "adult#001")
    cols_fit = ["patient"] + [f"{t} fit {k} %" for t in ("validation", "fixed") for k in (*KINDS, "FIR")]
    cols_rmse = ["patient"] + [f"{t} RMSE {k}" for t in ("validation", "fixed") for k in KINDS]
    cols_dc = ["patient", "DC plant", *[f"DC {k}" for k in KINDS], "DC identified / plant"]
    med = table.drop(columns=["patient", "start"]).median()
    med_row = pd.DataFrame([{"patient": "median", "start": "", **med.to_dict()}])
    full = pd.concat([table, med_row], ignore_index=True)
    rec0 = records[0]
    parts = [
        "# Identified controller models (Lunze structure, eq. 9) for the 30 virtual patients\n",
        f"Code version {rec0['code_version']}, git {rec0['provenance']['git_commit']}. Training design "
        f"{rec0['experiment']['train']}; validation design {rec0['experiment']['validation']}; fit "
        f"{rec0['fit']['config']}. Fixed test: {rec0['experiment']['fixed']}. NRMSE fit of the simulated "
        "BG at the 5-min ticks (100 % perfect, 0 % = the mean). DC gains in mg/dl per mU/min.\n",
        "## Goals\n",
        "\n".join(_goals(table, adult)) + "\n",
        "## Fit (%)\n",
        "FIR: the best linear model with 24 h of memory (finite impulse responses fitted by linear "
        "least squares on the training data): not a controller model, the ceiling of any linear "
        "time-invariant model on these data. `start`: which start of the fit won on the validation "
        "experiment; `evaluations`: its function evaluations (response and time-domain stages). "
        f"Time-domain fits converged: {sum(bool(r['fit'].get('converged')) for r in records)} of "
        f"{len(records)}.\n",
        markdown(_fmt(full[[*cols_fit, "start", "evaluations"]])),
        "## RMSE (mg/dl)\n",
        markdown(_fmt(full[cols_rmse])),
        "## Steady-state insulin gain\n",
        markdown(_fmt(full[cols_dc], 3)),
        "## adult#001: single events from basal (no other input, 12 h)\n",
        markdown(_responses(adult)),
        "## The reduced nonlinear variant (for the UKF, as in the paper)\n",
        *_nonlinear(records, table),
        "## Residuals of the nonlinear variant (model - plant), fixed test\n",
        markdown(_fmt(_residuals(records, "fixed", variant=True))),
        "## Where the fixed-test goal (50 %) is missed\n",
        "Bias = model - plant (mg/dl). A fit the FIR (the best linear model) does not reach either "
        "is a limit of linearity, not of the Lunze structure.\n",
        "The identified linear model:\n",
        markdown(_fmt(_misses(records))),
        *_variant_misses(records),
        "## Residuals of the identified models (model - plant), fixed test\n",
        markdown(_fmt(_residuals(records, "fixed"))),
        "## Residuals of the identified models (model - plant), validation experiment\n",
        markdown(_fmt(_residuals(records, "validation"))),
    ]
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    """Write the report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=None, help="models folder (default study/data/models)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    write_text(build_report(args.models), args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
