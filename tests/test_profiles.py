"""Controller profiles (what each sets, who they apply to, what wins over them) and the tuning
protocol's rules (admissibility and the choice), on data built here."""

from __future__ import annotations

import pandas as pd
import pytest
from cli_helpers import assert_bad_input, study_here

from study.cli.main import build_parser
from study.cli.run import _run_config
from study.common.errors import InputError
from study.experiments.sweep import parse_sweep
from study.experiments.tuning import (
    JOINT,
    LEVERS,
    MAX_PCT_LT_54,
    PAPER_VALUES,
    STAGE_3,
    best,
    run_tuning,
    score,
    tuning_configs,
)
from study.sim.loop import ClosedLoopConfig
from study.sim.profiles import PROFILES, apply_profile, get_profile
from study.sim.results import config_dict, result_key

SWEEP = (
    '[sweep]\npatients = ["adult#001"]\ncontrollers = ["basal-bolus", "gp-mpc"]\nscenarios = ["random"]\n'
    'days = 1\npath = "native"\nsolvers = ["PIQP"]\n'
)


def test_the_paper_profile_sets_the_papers_training_rules_and_nothing_else() -> None:
    cfg = apply_profile(ClosedLoopConfig(controller="gp-mpc"), "paper")
    assert cfg.profile == "paper"
    assert cfg.controller_settings.training.post_meal_holdoff_min == 0.0
    default = ClosedLoopConfig(controller="gp-mpc").controller_settings
    assert cfg.controller_settings.reference_mg_dl is default.reference_mg_dl is None
    assert cfg.controller_settings.gp == default.gp and cfg.controller_settings.cftoc == default.cftoc


def test_clinical_builds_on_paper_and_lists_a_reason_for_each_departure() -> None:
    clinical = get_profile("clinical")
    assert clinical.base == "paper"
    assert set(PROFILES["paper"].settings()) <= set(clinical.settings())
    candidates: dict[str, set[object]] = {path: set(values) for path, values in LEVERS}
    for pair in JOINT:
        for path, value in pair.items():
            candidates.setdefault(path, set()).add(value)
    for setting in clinical.own:
        assert len(setting.reason) > 20, setting
        # every departure is one the tuning protocol examined, at one of its candidate values
        assert setting.path in PAPER_VALUES and setting.value in candidates[setting.path], setting


def test_each_ablation_profile_is_paper_with_one_departure_of_clinical() -> None:
    from study.sim.profiles import ABLATIONS, ablation_name

    clinical = get_profile("clinical")
    assert set(ABLATIONS) == {ablation_name(s) for s in clinical.own}
    paper = PROFILES["paper"].settings()
    for setting in clinical.own:
        assert get_profile(ablation_name(setting)).settings() == paper | {setting.path: setting.value}
    cfg = apply_profile(ClosedLoopConfig(controller="gp-mpc"), ablation_name(clinical.own[-1]))
    assert cfg.profile == ablation_name(clinical.own[-1])  # its own label, so its own key


def test_a_baseline_is_untouched_by_any_profile() -> None:
    base = ClosedLoopConfig(controller="basal-bolus")
    for name in PROFILES:
        out = apply_profile(base, name)
        assert out == base and out.profile == "paper"


def test_a_paper_labelled_configuration_keeps_its_former_key() -> None:
    """The label is left out of the key's dictionary at its first value, as added settings are."""
    cfg = ClosedLoopConfig(controller="gp-mpc")
    assert "profile" not in config_dict(cfg)
    clinical = ClosedLoopConfig(controller="gp-mpc", profile="clinical")
    assert config_dict(clinical)["profile"] == "clinical"
    assert result_key(cfg, code="x") != result_key(clinical, code="x")


def test_an_unknown_profile_is_refused_by_name() -> None:
    with pytest.raises(InputError, match=r"^profile: 'fast': allowed are paper, clinical"):
        get_profile("fast")
    with pytest.raises(InputError, match=r"^profile"):
        ClosedLoopConfig(profile="fast")
    with pytest.raises(InputError, match=r"^sweep\.profile: 'fast': allowed are paper, clinical"):
        parse_sweep(SWEEP + 'profile = "fast"\n')
    assert_bad_input(
        study_here(["run", "--controller", "mpc", "--profile", "fast", "--out", "x"]), "--profile"
    )


def test_the_users_own_settings_win_over_the_profile() -> None:
    args = build_parser().parse_args(
        ["run", "--controller", "gp-mpc", "--profile", "paper", "--reference", "130", "--out", "x",
         "--set", "training.post_meal_holdoff_min=120"]
    )  # fmt: skip
    cfg = _run_config(args)
    assert cfg.profile == "paper"
    assert cfg.controller_settings.reference_mg_dl == 130.0
    assert cfg.controller_settings.training.post_meal_holdoff_min == 120.0
    plain = _run_config(build_parser().parse_args(["run", "--controller", "gp-mpc", "--out", "x"]))
    assert plain.controller_settings.reference_mg_dl is None  # gb: the profiles' set point


def test_study_run_and_a_sweep_without_a_profile_run_clinical() -> None:
    plain = _run_config(build_parser().parse_args(["run", "--controller", "gp-mpc", "--out", "x"]))
    assert plain.profile == "clinical" and plain == apply_profile(plain, "clinical")
    swept = next(c for c in parse_sweep(SWEEP).configs if c.controller == "gp-mpc")
    assert swept.profile == "clinical"
    assert swept.controller_settings.training == apply_profile(swept, "clinical").controller_settings.training


def test_a_sweep_over_both_profiles_runs_each_baseline_once() -> None:
    spec = parse_sweep(SWEEP + 'profile = ["paper", "clinical"]\n')
    labels = sorted((c.controller, c.profile) for c in spec.configs)
    assert labels == [("basal-bolus", "paper"), ("gp-mpc", "clinical"), ("gp-mpc", "paper")]
    clinical = next(c for c in spec.configs if c.profile == "clinical")
    assert (
        clinical.controller_settings.cftoc.solver == "PIQP"
        and clinical.controller_settings.cftoc.path == "native"
    )
    for path, value in get_profile("clinical").settings().items():
        section, _, name = path.rpartition(".")
        if section == "safety":
            assert getattr(clinical.safety, name) == value
        elif section:
            assert getattr(getattr(clinical.controller_settings, section), name) == value
        else:
            assert getattr(clinical.controller_settings, name) == value


def test_a_sweep_files_explicit_settings_apply_after_its_profile() -> None:
    spec = parse_sweep(
        SWEEP + 'profile = "clinical"\nreference = 125\n[training]\npost_meal_holdoff_min = 90\n'
    )
    gp = next(c for c in spec.configs if c.controller == "gp-mpc")
    assert gp.controller_settings.reference_mg_dl == 125.0
    assert gp.controller_settings.training.post_meal_holdoff_min == 90.0


def _summary(rows: list[tuple[str, str, float, float, float]]) -> pd.DataFrame:
    return pd.DataFrame(
        rows, columns=["patient", "scenario", "day_and_night:pct_lt_54", "day_and_night:pct_lt_70",
                       "day_and_night:pct_70_180"]
    ).assign(failure_reason="")  # fmt: skip


def test_a_candidate_is_admissible_only_if_every_patient_scenario_is_within_the_limits() -> None:
    # two seeds of one cell: their mean (0.9 %) is what is judged, not the worse seed (1.2 %)
    ok = _summary(
        [("a", "random", 1.2, 3.0, 80.0), ("a", "random", 0.6, 3.0, 90.0), ("b", "random", 0.0, 0.0, 70.0)]
    )
    figures = score(ok)
    assert figures["admissible"] and figures["pct_70_180"] == pytest.approx(80.0)
    assert figures["max_cell_pct_lt_54"] == pytest.approx(0.9) and 0.9 <= MAX_PCT_LT_54
    bad = score(_summary([("a", "random", 0.0, 4.5, 95.0), ("b", "everyday", 0.0, 0.0, 95.0)]))
    assert not bad["admissible"] and bad["inadmissible_cells"] == ["a random"]


def test_a_failed_tuning_run_is_an_error_not_a_score() -> None:
    with pytest.raises(InputError, match=r"^tuning: a tuning run failed"):
        score(_summary([("a", "random", 0.0, 0.0, 90.0)]).assign(failure_reason="RuntimeError: x"))


def test_the_choice_prefers_admissible_then_time_in_range_then_the_earlier() -> None:
    a = {"value": "a", "inadmissible_cells": [], "pct_70_180": 80.0}
    b = {"value": "b", "inadmissible_cells": ["x random"], "pct_70_180": 95.0}
    c = {"value": "c", "inadmissible_cells": [], "pct_70_180": 85.0}
    d = {"value": "d", "inadmissible_cells": [], "pct_70_180": 85.0}
    assert best([a, b, c, d])["value"] == "c"
    assert best([b, {"value": "e", "inadmissible_cells": ["x", "y"], "pct_70_180": 99.0}])["value"] == "b"


def test_tuning_runs_only_on_tuning_seeds_and_scenarios(tmp_path: object) -> None:
    with pytest.raises(InputError, match=r"^seeds: 101: tuning seeds are 1, 2, 3, 4, 5"):
        run_tuning(tmp_path, [101], jobs=1)  # type: ignore[arg-type]
    configs = tuning_configs({"reference_mg_dl": 110.0}, [1, 2], ["adult#001"])
    assert {c.seed for c in configs} == {1, 2} and {c.scenario for c in configs} == {
        "random",
        "everyday",
        "missed-bolus",
        "late-bolus",
        "fasting",
    }
    assert all(c.controller == "gp-mpc" and c.meal_size == "weight" and c.safety.enabled for c in configs)
    assert all(c.controller_settings.reference_mg_dl == 110.0 for c in configs)
    assert all(c.controller_settings.training.post_meal_holdoff_min == 0.0 for c in configs)  # the paper base


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["mpc", "gp-mpc"])
def test_the_offset_horizon_holds_the_filters_disturbance(controller: str) -> None:
    """What the CFTOC is given as w: zero (MPC) or the GP's mean (GP-MPC) in the paper's form; the
    filter's disturbance estimate at the horizon's start, as the trace records it, with "offset"."""
    from study.experiments.prediction import _StateRecorder
    from study.sim.loop import run_closed_loop
    from study.sim.profiles import with_settings

    seen: dict[str, tuple[list[tuple[object, object, object]], object]] = {}
    for form in ("paper", "offset"):
        store: list[tuple[object, object, object]] = []
        cfg = with_settings(ClosedLoopConfig(controller=controller, days=1, scenario="everyday"),
                            {"horizon_disturbance": form, "cftoc.solver": "PIQP", "cftoc.path": "native"})  # fmt: skip
        res = run_closed_loop(cfg, wrap_cftoc=lambda b, store=store: _StateRecorder(b, store))  # type: ignore[misc]
        seen[form] = (store, res.trace)
    import numpy as np

    for form, (store, trace) in seen.items():
        solved = trace[~trace.solver_status.astype(str).str.startswith("no_cgm")]
        w = np.array([s[1] for s in store[: len(solved)]])
        d = solved.disturbance_est_mg_dl_per_min.to_numpy()[: len(w)]
        gp = solved.gp_mean_mg_dl_per_min.to_numpy()[: len(w)]
        if form == "offset":
            np.testing.assert_allclose(w[:, 0], d, rtol=1e-9, atol=1e-12)
            if controller == "mpc":
                assert np.all(w == w[:, :1])  # held over the horizon
        else:
            np.testing.assert_allclose(w[:, 0], gp if controller == "gp-mpc" else 0.0, atol=1e-12)
        assert np.any(d != 0.0)


def test_the_clinical_profile_holds_the_tuning_records_choice() -> None:
    """Wherever the tuning has been run (make tuning), the committed profile is its choice."""
    from pathlib import Path

    from study.common.tables import load_json
    from study.experiments.tuning import departures

    record = Path(__file__).resolve().parent.parent / "results" / "tuning" / "tuning.json"
    if not record.exists():
        pytest.skip("the tuning has not been run here (make tuning)")
    own = {s.path: s.value for s in get_profile("clinical").own}
    assert own == departures(load_json(record)["choice"])


def test_departures_are_the_levers_moved_from_the_paper() -> None:
    from study.experiments.tuning import departures

    paper = {path: values[0] for path, values in LEVERS}
    assert departures(paper) == {}
    assert departures(paper | {"horizon_disturbance": "offset"}) == {"horizon_disturbance": "offset"}


def test_stage_3_reuses_stages_1_2_only_from_a_record_of_the_same_seeds(tmp_path: object) -> None:
    from pathlib import Path

    from study.common.atomic import write_json

    out = Path(str(tmp_path))
    write_json({"seeds": [1], "patients": "all", "steps": [], "choice": {}}, out / "tuning.json")
    with pytest.raises(InputError, match=r"^tuning: .* was run on other seeds or patients"):
        run_tuning(out, [1, 2], jobs=1, reuse_stages_1_2=True)
    assert all(set(extra) - set(PAPER_VALUES) == set() for extra in STAGE_3)  # departures() knows them
