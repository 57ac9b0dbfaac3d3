"""Which controller model the MPC uses: the printed eq. 9 or a per-patient identified one.

Identified models are data (``study/data/models/<patient>.json``, written by
``study.identification``); this module only reads them, so the controller layer does not depend
on the identification code or the plant.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from study.common.errors import InputError
from study.control.lunze import DiscreteLunze, discretise, discretise_matrices
from study.control.lunze_nonlinear import LINEAR_GUT, PRODUCTION_SHARE, GutEmptying, discretise_nonlinear

KINDS = ("paper", "identified", "identified-nonlinear")
#: the kinds read from a stored file (``study/data/models/<patient>.json``)
STORED_KINDS = ("identified", "identified-nonlinear")


def model_path(patient: str, models_dir: str | Path | None = None) -> Path:
    """Path of the stored identified model of ``patient`` (default folder: ``study/data/models``)."""
    base = (
        Path(str(resources.files("study.data").joinpath("models")))
        if models_dir is None
        else Path(models_dir)
    )
    return base / f"{patient}.json"


def controller_model(
    kind: Literal["paper", "identified", "identified-nonlinear"],
    patient: str,
    vg_dl_per_kg: float,
    bw_kg: float,
    *,
    ts_min: float = 5.0,
    models_dir: str | Path | None = None,
) -> DiscreteLunze:
    """The discretised controller model of ``patient``.

    ``paper``: eq. 9 as printed, meal scaling from ``Vg`` (dl/kg) and ``BW`` (kg).
    ``identified``: the stored per-patient model; ``Vg`` and ``BW`` must be the ones it was
    identified with (a guard against loading another patient's file).
    ``identified-nonlinear``: the stored reduced nonlinear variant (the paper's arrangement: the
    nonlinear model in the filter, its linearisation at basal, returned as ``A_d, B_d``, in the
    CFTOC and for the training data).

    Raises
    ------
    InputError
        Unknown ``kind``, no stored model for ``patient``, or mismatching ``Vg``/``BW``.
    """
    if not (math.isfinite(ts_min) and 0.0 < ts_min <= 60.0):
        raise InputError("ts_min", f"{ts_min}: must be in (0, 60] min")
    if kind == "paper":
        return discretise(ts_min, vg_dl_per_kg, bw_kg)
    if kind not in KINDS:
        raise InputError("model", f"{kind!r}: allowed are {', '.join(KINDS)}")
    path = model_path(patient, models_dir)
    if not path.is_file():
        raise InputError(
            "model",
            f"no identified model for {patient!r} at {path}: `make models` writes the table's; for a "
            "patient of one's own, the paper or per-patient model (--model, ControllerConfig(model=...)), "
            "or the name of the table patient whose model it takes",
        )
    data = stored_fields(kind, json.loads(path.read_text()))
    for key, given in (("vg_dl_per_kg", vg_dl_per_kg), ("bw_kg", bw_kg)):
        if not math.isclose(float(data[key]), given, rel_tol=1e-9):
            raise InputError(key, f"{given}: the model of {patient!r} was identified with {data[key]}")
    if kind == "identified":
        return discretise_matrices(
            np.array(data["a"], dtype=float),
            np.array(data["b"], dtype=float),
            ts_min,
            float(data["meal_scale"]),
            vg_dl_per_kg=vg_dl_per_kg,
            bw_kg=bw_kg,
        )
    return _with_nonlinear_variant(data, patient, path, ts_min, vg_dl_per_kg, bw_kg)


#: the fields of a stored record that each kind reads (the nonlinear variant's inside ``nonlinear``)
_READ = {"identified": ("vg_dl_per_kg", "bw_kg", "a", "b", "meal_scale"),
         "identified-nonlinear": ("vg_dl_per_kg", "bw_kg", "gb_mg_dl")}  # fmt: skip
_READ_NONLINEAR = ("a", "b", "meal_scale", "gamma", "rho", "gut", "stable", "production_floor_mg_dl_min")


def stored_fields(kind: str, record: dict[str, Any]) -> dict[str, Any]:
    """The part of a stored model record that :func:`controller_model` reads for ``kind``
    (``identified`` or ``identified-nonlinear``), with the record's own nesting; the loader reads
    nothing else of the record, so this is also what a run's key holds of it
    (``study.sim.results.model_digest``). Why not the whole file: ``make models`` rewrites every
    record's provenance, timings and scores, also where the model is the same to the digit, and a
    run keyed on those would be rerun for nothing."""
    out = {k: record[k] for k in _READ[kind] if k in record}
    nl = record.get("nonlinear")
    if kind == "identified-nonlinear" and isinstance(nl, dict):
        block = {k: nl[k] for k in _READ_NONLINEAR if k in nl}
        fit = nl.get("fit")
        if isinstance(fit, dict) and "config" in fit:
            block["fit"] = {"config": fit["config"]}
        out["nonlinear"] = block
    elif kind == "identified-nonlinear" and "nonlinear" in record:
        out["nonlinear"] = nl
    return out


def _gut(block: Any) -> GutEmptying:
    """The stored gastric emptying; a record without a ``gut`` block (written before the gut term
    existed) is the variant's previous form, the linear emptying."""
    if block is None or block["form"] == "linear":
        return LINEAR_GUT
    return GutEmptying(
        str(block["form"]), float(block["q_ref"]), float(block["r"]), float(block["b"]), float(block["d"])
    )


def _with_nonlinear_variant(
    data: dict[str, Any], patient: str, path: Path, ts_min: float, vg_dl_per_kg: float, bw_kg: float
) -> DiscreteLunze:
    """The stored nonlinear variant of ``data``: its linear part discretised, the variant attached."""
    nl = data.get("nonlinear")
    if not isinstance(nl, dict):
        raise InputError("model", f"no nonlinear variant stored for {patient!r} at {path} (make models)")
    try:
        a, b = np.array(nl["a"], dtype=float), np.array(nl["b"], dtype=float)
        fit = nl["fit"]["config"]
        linear = discretise_matrices(
            a, b, ts_min, float(nl["meal_scale"]), vg_dl_per_kg=vg_dl_per_kg, bw_kg=bw_kg
        )
        # a record written before the production floor existed is the variant's previous form
        production = bool(fit.get("production", False))
        share = float(fit.get("production_share", PRODUCTION_SHARE))
        model = discretise_nonlinear(
            a, b, gamma=float(nl["gamma"]), gb=float(data["gb_mg_dl"]), rho=float(nl["rho"]), ts_min=ts_min,
            state=int(fit["state"]), substeps=int(fit["substeps"]), saturate=bool(fit["saturate"]),
            gut=_gut(nl.get("gut")), production=production, share=share,
        )  # fmt: skip
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(
            "model", f"the nonlinear variant stored for {patient!r} is malformed ({exc})"
        ) from exc
    if nl.get("stable") is False:
        raise InputError("model", f"the nonlinear variant stored for {patient!r} is unstable")
    _check_floor(nl.get("production_floor_mg_dl_min"), model.lo, patient)
    return replace(linear, nonlinear=model)


def _check_floor(stored: Any, rebuilt: float, patient: str) -> None:
    """The production floor is rebuilt from the stored ``A`` and ``Gb`` by the code's constants; a
    record whose stored floor differs (the constants or the formula changed since it was fitted)
    would run with a floor it was not fitted with, so it is refused (``make models``)."""
    if stored is None and rebuilt == -math.inf:
        return
    if stored is None or not math.isclose(float(stored), rebuilt, rel_tol=1e-9):
        raise InputError(
            "model", f"the production floor stored for {patient!r} ({stored}) is not the one the code "
            f"builds ({rebuilt:.6g}): the models are out of date (make models)",
        )  # fmt: skip
