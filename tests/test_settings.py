"""``study.common.settings``: dotted settings applied to nested frozen dataclasses, coerced by the
field's annotation and validated by the configuration itself."""

from __future__ import annotations

import dataclasses

import pytest

from study.common.errors import InputError
from study.common.settings import apply_settings, coerce, describe_settings, flatten, parse_assignments
from study.control.mpc import ControllerConfig
from study.safety.config import SafetyConfig


def test_strings_are_coerced_by_annotation() -> None:
    cfg = apply_settings(
        ControllerConfig(),
        parse_assignments(["cftoc.N=12", "cftoc.R=50", "cftoc.terminal=hard", "gp.theta=0.08",
                           "filter.r_mg_dl=9", "training.max_abs=3",
                           "reference_mg_dl=none", "model=per-patient"]),
    )  # fmt: skip
    assert (cfg.cftoc.N, cfg.cftoc.R, cfg.cftoc.terminal) == (12, 50.0, "hard")
    assert isinstance(cfg.cftoc.N, int) and isinstance(cfg.cftoc.R, float)
    assert (cfg.gp.theta, cfg.filter.r_mg_dl, cfg.training.max_abs) == (0.08, 9.0, 3.0)
    assert cfg.reference_mg_dl is None and cfg.model == "per-patient"
    # everything else untouched
    assert cfg.gp.l_p == ControllerConfig().gp.l_p and cfg.cftoc.Q == ControllerConfig().cftoc.Q


def test_typed_values_from_toml_are_checked_not_parsed() -> None:
    cfg = apply_settings(
        ControllerConfig(), flatten({"cftoc": {"N": 20, "R": 20}, "training": {"max_abs": 3}})
    )
    assert cfg.cftoc.R == 20.0 and isinstance(cfg.cftoc.R, float) and cfg.training.max_abs == 3.0
    with pytest.raises(InputError, match=r"^cftoc\.R: '20x': must be a number"):
        apply_settings(ControllerConfig(), {"cftoc.R": "20x"})
    with pytest.raises(InputError, match=r"^cftoc\.R: \[20\]: must be a number"):
        apply_settings(ControllerConfig(), {"cftoc.R": [20]})
    with pytest.raises(InputError, match=r"^cftoc\.N: 1\.5"):
        apply_settings(ControllerConfig(), {"cftoc.N": 1.5})
    with pytest.raises(InputError, match=r"^safety\.enabled"):
        apply_settings(SafetyConfig(), {"enabled": 1.0}, "safety.")


def test_solver_options_are_a_mapping() -> None:
    cfg = apply_settings(
        ControllerConfig(), parse_assignments(["cftoc.solver_options.max_iter=200", "cftoc.solver_options.verbose=false",
                                               "cftoc.solver_options.tol_feas=1e-6"])
    )  # fmt: skip
    assert cfg.cftoc.solver_options == (("max_iter", 200), ("tol_feas", 1e-6), ("verbose", False))
    with pytest.raises(InputError, match=r"^cftoc\.solver_options: 'eps_abs' is not an option of CLARABEL"):
        apply_settings(ControllerConfig(), {"cftoc.solver_options.eps_abs": "1e-6"})


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        ("cftoc.Nn", "3", "cftoc.Nn: unknown field of CFTOCConfig; allowed: N, Q, R, u_max_mU_per_min, terminal, "
                          "soft_weight, form, solver, path, solver_options"),
        ("gpp", "3", "gpp: unknown field of ControllerConfig; allowed: reference_mg_dl, model, cftoc"),
        ("cftoc", "3", "cftoc: is a section: set its fields (N, Q, R"),
        ("cftoc.N.x", "3", "cftoc.N: is a whole number, not a section"),
        ("cftoc.N", "0", "cftoc.N: 0: must be a whole number in [1, 500]"),  # the configuration's own check
        ("cftoc.terminal", "mid", "cftoc.terminal: 'mid': allowed are soft, hard"),
        ("gp.theta", "-1", "gp.theta: -1.0: must be a finite number > 0"),
        ("gp.theta", "nan", "gp.theta: 'nan': must be a number"),
        ("training.max_abs", "0", "training.max_abs: 0.0: must be a finite number > 0"),
        ("reference_mg_dl", "high", "reference_mg_dl: 'high': must be number or none"),
    ],
)  # fmt: skip
def test_errors_name_the_field_and_what_is_allowed(path: str, value: str, message: str) -> None:
    with pytest.raises(InputError) as err:
        apply_settings(ControllerConfig(), {path: value})
    assert str(err.value).startswith(message), str(err.value)


@pytest.mark.parametrize("item", ["N12", "=3", "cftoc..N=3", ".N=1"])
def test_malformed_assignment(item: str) -> None:
    with pytest.raises(InputError, match=r"^set: .*SECTION\.FIELD=VALUE"):
        parse_assignments([item])


def test_later_assignment_wins_and_values_keep_inner_equals() -> None:
    assert parse_assignments(["a.b=1", "a.b=2", "c.d=x=y"]) == {"a.b": "2", "c.d": "x=y"}


def test_coerce_literal_and_optional() -> None:
    from typing import Literal

    assert coerce("hard", Literal["soft", "hard"], "t") == "hard"
    assert coerce("none", float | None, "r") is None and coerce("12", float | None, "r") == 12.0
    with pytest.raises(InputError, match=r"^t: 'x': allowed are soft, hard"):
        coerce("x", Literal["soft", "hard"], "t")


def test_describe_lists_every_leaf_field() -> None:
    lines = describe_settings(ControllerConfig())
    safety = describe_settings(SafetyConfig(), "safety.")
    assert "cftoc.N = 30  (whole number)" in lines and "safety.max_u_per_hour = 4.0  (number)" in safety
    # reference, model, cftoc, gp, filter, training, basal_bolus, oref, plan_hold_max_min,
    # prediction_min, forecast_min, estimator, horizon_disturbance
    assert len(lines) == 1 + 1 + 12 + 5 + 7 + 3 + 2 + 9 + 1 + 1 + 1 + 1 + 1
    assert "estimator = 'ukf'  (one of 'ukf', 'true-state')" in lines
    assert "horizon_disturbance = 'paper'  (one of 'paper', 'offset')" in lines
    assert len(safety) == len(dataclasses.fields(SafetyConfig))
