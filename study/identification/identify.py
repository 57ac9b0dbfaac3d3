"""Identify one patient's controller model and evaluate it, as a JSON-ready record.

Steps: run the seeded training experiment on the plant (noise-free BG, or the CGM reading if a
CGM seed is given), fit the Lunze structure (``fit.fit``), and evaluate the printed model, the
identified model and the plant's Jacobian linearisation on the validation experiment (its own
seed, noise-free BG) and on the fixed ``paper``-scenario test. Then the nonlinear variant
(``study.control.lunze_nonlinear``, fitted by ``fit_nonlinear`` from the identified linear fit) is
fitted and evaluated the same way, as a ``nonlinear`` block beside the linear model (whose fields
are unchanged). Every choice of the design and the fit is made on the validation fit; the fixed test
is only reported.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from study.common.errors import InputError
from study.control.lunze_nonlinear import GutEmptying, production_floor
from study.identification.compare import SAME_FIT_PTS
from study.identification.evaluate import model_response, nrmse_fit, plant_response, residual_table, rmse
from study.identification.experiment import DesignConfig, Experiment, designed_experiment, fixed_test
from study.identification.fit import (
    FitConfig,
    FitResult,
    LunzeModel,
    TickInputs,
    fir_responses,
    fit,
    printed_model,
    simulate,
    simulate_fir,
    tick_inputs,
)
from study.identification.fit_nonlinear import NonlinearFitConfig, fit_nonlinear, simulate_nonlinear
from study.identification.jacobian import Linearisation, linearise, simulate_linearisation
from study.patient.gain import insulin_gain
from study.patient.patients import Patient

#: Single-event checks: a 75 g meal without bolus, a 7.5 U bolus without food.
MEAL_CHECK_G = 75.0
BOLUS_CHECK_U = 7.5
FIXED_TEST = "paper scenario, 7 days, basal + grams/CR bolus at each meal start, k_IS = 1, noise-free BG"


@dataclass(frozen=True)
class IdentifyConfig:
    """Training and validation designs (separate seeds), fit settings, optional CGM noise seed."""

    train: DesignConfig = field(default_factory=lambda: DesignConfig(days=10, seed=1))
    validation: DesignConfig = field(default_factory=lambda: DesignConfig(days=3, seed=2))
    fit: FitConfig = field(default_factory=FitConfig)
    cgm_seed: int | None = None
    nonlinear: NonlinearFitConfig | None = field(default_factory=NonlinearFitConfig)

    def __post_init__(self) -> None:
        if self.train.seed == self.validation.seed:
            raise InputError("validation.seed", f"{self.validation.seed}: must differ from the training seed")
        if self.cgm_seed is not None and not (0 <= self.cgm_seed < 2**32):
            raise InputError("cgm_seed", f"{self.cgm_seed}: must be an integer in [0, 2**32) or None")


def code_version() -> str:
    """Hash of the code the models depend on (identification, plant, Lunze model)."""
    root = Path(__file__).resolve().parent.parent
    own = sorted((root / "identification").glob("*.py"))
    files = [
        *own,
        root / "patient" / "plant.py",
        root / "control" / "lunze.py",
        root / "control" / "lunze_nonlinear.py",
    ]
    digest = hashlib.sha256()
    for f in files:
        digest.update(f.name.encode())
        digest.update(f.read_bytes())
    return digest.hexdigest()[:16]


def _scores(
    exp: Experiment, models: dict[str, LunzeModel], lin: Linearisation
) -> dict[str, dict[str, float]]:
    inp = tick_inputs(exp)
    out = {}
    sims = {k: simulate(m, inp) for k, m in models.items()}
    sims["jacobian"] = simulate_linearisation(lin, exp)
    for key, y_hat in sims.items():
        out[key] = {"fit_pct": nrmse_fit(y_hat, inp.bg), "rmse_mg_dl": rmse(y_hat, inp.bg)}
    return out


def _responses(patient: Patient, models: dict[str, LunzeModel]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for label, meal, bolus in (("meal_peak", MEAL_CHECK_G, 0.0), ("bolus_nadir", 0.0, BOLUS_CHECK_U)):
        plant = plant_response(patient, meal, bolus)
        row = {"plant": plant.value, "plant_minute": plant.minute}
        for key, m in models.items():
            r = model_response(m, meal, bolus)
            row[key], row[f"{key}_minute"] = r.value, r.minute
        out[label] = row
    return out


def _matrix(x: np.ndarray) -> list[Any]:
    return [float(v) for v in x] if x.ndim == 1 else [[float(v) for v in row] for row in x]


def _gut_block(gut: GutEmptying, meal_scale: float) -> dict[str, Any]:
    """The gastric emptying as stored: its form, reference content (in ``x12`` units and in g of
    carbohydrate; None when off) and the tanh profile's ``r, b, d``."""
    on = gut.form != "linear"
    return {
        "form": gut.form,
        "q_ref": gut.q_ref if on else None,
        "q_ref_g": gut.q_ref / meal_scale if on else None,
        "r": gut.r,
        "b": gut.b,
        "d": gut.d,
    }


def _nonlinear_block(
    s: np.ndarray,
    *,
    train: TickInputs,
    validation: Experiment,
    fixed: Experiment,
    p: Any,
    target: float,
    cfg: NonlinearFitConfig | None,
) -> dict[str, Any]:
    """``{"nonlinear": ...}``: the nonlinear variant fitted from the linear fit's log-multipliers
    ``s`` and evaluated; ``{}`` if ``cfg`` is None."""
    if cfg is None:
        return {}
    t0 = time.perf_counter()
    nl = fit_nonlinear(s, [train], p.Vg, p.BW, dc_target=target, cfg=cfg)
    seconds = time.perf_counter() - t0
    m = nl.model
    floor = cfg.floor_on
    scores: dict[str, dict[str, dict[str, float]]] = {}
    residuals = {}
    for name, exp in (("validation", validation), ("fixed", fixed)):
        inp = tick_inputs(exp)
        y_nl = simulate_nonlinear(m, nl.gamma, inp, cfg, rho=nl.rho, gut=nl.gut)
        y_lin = simulate(m, inp)
        scores[name] = {
            "nonlinear": {"fit_pct": nrmse_fit(y_nl, inp.bg), "rmse_mg_dl": rmse(y_nl, inp.bg)},
            "jacobian_linear": {"fit_pct": nrmse_fit(y_lin, inp.bg), "rmse_mg_dl": rmse(y_lin, inp.bg)},
        }
        residuals[name] = residual_table(exp, y_nl)
    block = {
        "structure": "lunze-eq9 + row-4 insulin uptake x a factor of a glucose state"
        + (" (Michaelis-Menten)" if cfg.saturating else " (linear in glucose)")
        + ("" if nl.gut.form == "linear" else f" + gastric emptying ({nl.gut.form})")
        + (" + production floor" if floor else ""),
        "glucose_state": "x1" if cfg.state == 0 else "x4",
        "gamma": nl.gamma,
        "rho": nl.rho,
        "g_ref_mg_dl": p.Gb / nl.gamma if nl.gamma > 0 else None,  # gamma 0: no term
        "gut": _gut_block(nl.gut, m.meal_scale),
        # the bound the loader recomputes from a and Gb (``production_floor``); None: off
        "production_floor_mg_dl_min": production_floor(m.a, p.Gb) if floor else None,
        "what_linear": "a, b, meal_scale here: the nonlinear model's linear part = its Jacobian at basal",
        "a": _matrix(m.a),
        "b": _matrix(m.b),
        "meal_scale": m.meal_scale,
        "log_multipliers": _matrix(nl.theta),
        "stable": m.max_real_eig < 0.0,
        "dc_gain": m.dc_gain,
        "fit": {"cost": nl.cost, "nfev": nl.nfev, "seconds": seconds, "config": dataclasses.asdict(cfg)},
        "scores": scores,
        "residuals": residuals,
    }
    return {"nonlinear": block}


#: Validation fits (points) this close count as a tie between the two starts' fits: the tolerance
#: within which two models are the same fit (``study.identification.compare.SAME_FIT_PTS``).
START_TIE_PTS = SAME_FIT_PTS


def choose_start(candidates: list[FitResult], val_fit: dict[str, float]) -> FitResult:
    """Among the converged candidates (all of them if none converged), the one with the best
    validation fit, unless another is within :data:`START_TIE_PTS` of it: then, among those, the one
    of lowest training cost.

    Why converged first: a fit stopped by its evaluation cap ends where the machine's rounding put
    its path, so a choice that could fall on it would make the stored model the machine's. The cap
    (:data:`~study.identification.fit.NFEV_TIME_CAP`) is set so that every stored patient's fits
    converge, both starts: at a cap of 2000 this rule passed over the better capped fits of
    child#007 (21.1 against 1.7 % validation fit; 20.9 % once converged) and adult#009 (49.8
    against 46.2 %). Whether a fit
    ends just under the cap is itself the machine's, and the record keeps the convergence of the
    chosen fit only. Why the
    tie rule: converged fits from the two starts can end within a few hundredths of a point of each
    other on validation (adult#001: 74.22 and 74.27 %), where which one validates better is the
    machine's rounding (the printed start's fit moved by 0.03 points between two CPU variants and
    the choice flipped); the training costs were the same to 1e-6 on both, so the tie rule makes the
    choice, and the nonlinear fit's start, the same on every machine."""
    pool = [c for c in candidates if c.converged] or candidates
    best = max(val_fit[c.start] for c in pool)
    tied = [c for c in pool if val_fit[c.start] >= best - START_TIE_PTS]
    return min(tied, key=lambda c: c.cost)


def _experiment_block(cfg: IdentifyConfig) -> dict[str, Any]:
    """The record's ``experiment`` entry: the designs of the training and validation experiments."""
    return {
        "train": dataclasses.asdict(cfg.train),
        "validation": dataclasses.asdict(cfg.validation),
        "cgm_seed": cfg.cgm_seed,
        "fixed": FIXED_TEST,
    }


def identify(patient: Patient, cfg: IdentifyConfig = IdentifyConfig()) -> dict[str, Any]:
    """Identify ``patient`` and return the record that ``store.write_model`` stores (under the
    patient's name)."""
    p = patient
    target = insulin_gain(patient)
    train = tick_inputs(designed_experiment(patient, cfg.train, cfg.cgm_seed))
    validation = designed_experiment(patient, cfg.validation)
    val_inp = tick_inputs(validation)
    candidates = fit([train], p.Vg, p.BW, target, cfg=cfg.fit)
    val_fit = {c.start: nrmse_fit(simulate(c.model, val_inp), val_inp.bg) for c in candidates}
    result = choose_start(candidates, val_fit)
    models = {"printed": printed_model(p.Vg, p.BW), "identified": result.model}
    lin = linearise(patient)
    fixed = fixed_test(patient)
    fir, fixed_inp = fir_responses(train, cfg.fit.lags), tick_inputs(fixed)
    m = result.model
    return {
        "patient": patient.name,
        "structure": "lunze-eq9",
        "vg_dl_per_kg": p.Vg,
        "bw_kg": p.BW,
        "gb_mg_dl": p.Gb,
        "a": _matrix(m.a),
        "b": _matrix(m.b),
        "meal_scale": m.meal_scale,
        "log_multipliers": _matrix(result.s),
        "stable": m.max_real_eig < 0.0,
        "max_real_eig_per_min": m.max_real_eig,
        "dc_gain": {
            "identified": m.dc_gain,
            "plant": target,
            "printed": models["printed"].dc_gain,
            "jacobian": lin.dc_gain,
        },
        "fit": {
            "cost": result.cost,
            "nfev": result.nfev,
            "converged": result.converged,
            "start": result.start,
            "validation_fit_by_start": val_fit,
            "config": dataclasses.asdict(cfg.fit),
        },
        "linear_reference": {
            "what": f"FIR responses ({cfg.fit.lags} ticks) fitted on the training data",
            "validation_fit_pct": nrmse_fit(simulate_fir(fir, val_inp), val_inp.bg),
            "fixed_fit_pct": nrmse_fit(simulate_fir(fir, fixed_inp), fixed_inp.bg),
        },
        "experiment": _experiment_block(cfg),
        "scores": {"validation": _scores(validation, models, lin), "fixed": _scores(fixed, models, lin)},
        "responses": _responses(patient, models),
        "residuals": {
            "validation": residual_table(validation, simulate(m, val_inp)),
            "fixed": residual_table(fixed, simulate(m, fixed_inp)),
        },
        **_nonlinear_block(
            result.s, train=train, validation=validation, fixed=fixed, p=p, target=target, cfg=cfg.nonlinear
        ),
        "code_version": code_version(),
    }
