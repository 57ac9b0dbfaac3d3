"""Whether two identified records of one patient are the same model: they predict the same glucose.

Two fits of the same data on two machines end at different parameters when the cost is flat along
some directions (another BLAS kernel or summation order moves the least-squares path), so entries of
``A`` are the wrong thing to compare. What a user of the model sees is its prediction: here both
records' models (the linear model and its nonlinear variant) are simulated on the record's own
validation experiment and on the fixed test, and compared by the RMSE between the two predictions
(mg/dl) and the difference of their fits (percentage points).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from study.control.lunze_nonlinear import LINEAR_GUT, GutEmptying
from study.identification.evaluate import nrmse_fit, rmse
from study.identification.experiment import DesignConfig, designed_experiment, fixed_test
from study.identification.fit import LunzeModel, TickInputs, simulate, tick_inputs
from study.identification.fit_nonlinear import NonlinearFitConfig, simulate_nonlinear
from study.patient.patients import Patient

#: A model is "the same" when its prediction differs by at most this much RMSE (mg/dl) on the
#: validation and fixed tests: a tenth of the CGM's resolution of 1 mg/dl.
SAME_RMSE_MG_DL = 0.1
#: ... and its fits by at most this many percentage points.
SAME_FIT_PTS = 0.2


@dataclass(frozen=True)
class Difference:
    """One model kind on one test: RMSE between the two predictions (mg/dl), the two fits (%)."""

    patient: str
    model: str
    test: str
    rmse_mg_dl: float
    fit_a_pct: float
    fit_b_pct: float

    @property
    def fit_diff_pts(self) -> float:
        """Absolute difference of the two fits (percentage points)."""
        return abs(self.fit_a_pct - self.fit_b_pct)

    @property
    def same(self) -> bool:
        """Within both tolerances (``SAME_RMSE_MG_DL``, ``SAME_FIT_PTS``)."""
        return self.rmse_mg_dl <= SAME_RMSE_MG_DL and self.fit_diff_pts <= SAME_FIT_PTS


def _linear(block: dict[str, Any]) -> LunzeModel:
    return LunzeModel(np.array(block["a"], float), np.array(block["b"], float), float(block["meal_scale"]))


def _gut(block: dict[str, Any] | None) -> GutEmptying:
    if block is None or block["form"] == "linear":
        return LINEAR_GUT
    return GutEmptying(
        str(block["form"]), float(block["q_ref"]), float(block["r"]), float(block["b"]), float(block["d"])
    )


def _nonlinear_config(block: dict[str, Any]) -> NonlinearFitConfig:
    fields = {f.name for f in dataclasses.fields(NonlinearFitConfig)}
    raw = {k: v for k, v in block["fit"]["config"].items() if k in fields}
    if raw.get("gut_tau0_min") is not None:
        raw["gut_tau0_min"] = tuple(raw["gut_tau0_min"])
    return NonlinearFitConfig(**raw)


def predictions(record: dict[str, Any], inp: TickInputs) -> dict[str, np.ndarray]:
    """BG (mg/dl) per tick of ``inp`` predicted by the record's models: ``identified`` (linear) and,
    where stored, ``nonlinear``."""
    out = {"identified": simulate(_linear(record), inp)}
    nl = record.get("nonlinear")
    if isinstance(nl, dict):
        cfg = _nonlinear_config(nl)
        m = _linear(nl)
        out["nonlinear"] = simulate_nonlinear(
            m, float(nl["gamma"]), inp, cfg, rho=float(nl["rho"]), gut=_gut(nl["gut"])
        )
    return out


def _tests(record: dict[str, Any], patient: Patient) -> dict[str, TickInputs]:
    fields = {f.name for f in dataclasses.fields(DesignConfig)}
    raw: dict[str, Any] = {
        k: tuple(x) if isinstance(x, list) else x
        for k, x in record["experiment"]["validation"].items()
        if k in fields
    }
    validation = tick_inputs(designed_experiment(patient, DesignConfig(**raw)))
    return {"validation": validation, "fixed": tick_inputs(fixed_test(patient))}


def compare(a: dict[str, Any], b: dict[str, Any], patient: Patient) -> list[Difference]:
    """Every model kind of both records of ``patient`` (whose plant runs the tests) on the
    validation and fixed tests (``a``'s designs)."""
    if not a["patient"] == b["patient"] == patient.name:
        raise ValueError(f"records of {a['patient']!r} and {b['patient']!r}, patient {patient.name!r}")
    out = []
    for test, inp in _tests(a, patient).items():
        pa, pb = predictions(a, inp), predictions(b, inp)
        for kind in pa.keys() & pb.keys():
            out.append(
                Difference(
                    str(a["patient"]),
                    kind,
                    test,
                    rmse(pa[kind], pb[kind]),
                    nrmse_fit(pa[kind], inp.bg),
                    nrmse_fit(pb[kind], inp.bg),
                )
            )
    return sorted(out, key=lambda d: (d.model, d.test))
