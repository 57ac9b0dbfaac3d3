"""The scenario library: every scenario follows its rule (statistics over many seeded days for the
random ones), the same seed gives the same days, the three scenarios that existed before the
library give the very meals they gave, bad names, seeds and parameters are one-line errors with
exit status 2 and nothing written, and a closed loop runs on every new scenario.

Statistical tolerances: counts are checked to 4 binomial standard errors and means to 4 standard
errors of the mean, so a correct generator fails one check in about 16 000; every draw is seeded,
so the outcome is fixed and a failure means the rule changed.
"""

from __future__ import annotations

import hashlib
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm, truncnorm

from study.cli.main import main
from study.common.errors import InputError
from study.experiments.sweep import parse_sweep
from study.patient.patients import load_patient
from study.patient.sensitivity import SENSITIVITY_VARIANTS, load_profile
from study.sim import scenarios as library
from study.sim.faults import FaultSpec
from study.sim.loop import ClosedLoopConfig, meal_size_factor, run_closed_loop, seed_streams
from study.sim.scenario import RANDOM_MEAL_RULES, Bolus, Meal, paper_meal_table
from study.sim.scenarios import (
    SIMGLUCOSE_SLOTS,
    CarbErrors,
    Everyday,
    LateBolus,
    MissedBolus,
    Scenario,
    ScenarioEvents,
    get_scenario,
)

SEEDED = ("random", "everyday", "carb-errors", "missed-bolus", "late-bolus", "fasting")
NEW = ("everyday", "carb-errors", "missed-bolus", "late-bolus", "fasting")


def _rng(seed: int) -> np.random.Generator:
    """The meal stream of a run with ``seed``, as the closed loop draws it."""
    return np.random.default_rng(seed_streams(seed)[1])


def _meals(name: str, days: int, seed: int = 1, scale: float = 1.0) -> tuple[Meal, ...]:
    return get_scenario(name).events(days, _rng(seed), grams_scale=scale).meals


def _within(count: int, n: int, p: float) -> bool:
    return abs(count - n * p) <= 4.0 * math.sqrt(n * p * (1.0 - p)) + 1e-9


# ---- the scenarios that existed before the library: the very same meals ----------------------


def _old_scenario_meals(name: str, days: int, rng: np.random.Generator | None = None) -> tuple[Meal, ...]:
    """``study.sim.scenario.scenario_meals`` as it was before the library, verbatim in effect."""
    if name in ("paper", "paper-unannounced"):
        table = [m for m in paper_meal_table() if m.day <= days]
        return tuple(
            Meal(
                m.minute, m.grams, not (name == "paper-unannounced" and m.day == 3 and m.name == "breakfast")
            )
            for m in table
        )
    assert rng is not None
    meals = []
    for d in range(days):
        for _, lo, hi, g_lo, g_hi in RANDOM_MEAL_RULES:
            minute = d * 1440 + 5 * int(rng.integers(lo // 5, hi // 5 + 1))
            meals.append(Meal(minute, float(rng.integers(int(g_lo), int(g_hi) + 1))))
    return tuple(meals)


def _digest(meals: tuple[Meal, ...]) -> str:
    text = repr([(m.minute, m.grams, m.announced, m.announced_grams, m.eaten) for m in meals])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


#: digests of the meals the code before the library produced (computed with it, not with the library)
OLD_DIGESTS = {
    ("paper", 0, 3): "01e2c268341557af", ("paper", 0, 7): "534406f6e865736a",
    ("paper-unannounced", 0, 3): "de96400d06b8be43", ("paper-unannounced", 0, 7): "a3811365c5eb86a6",
    ("random", 0, 7): "79bb72e8cc1c50b4", ("random", 1, 7): "94aba8dbb38156f7",
    ("random", 41, 7): "d7a4b975ed460a23", ("random", 1, 30): "eeb9ba37e6a07181",
}  # fmt: skip


@pytest.mark.parametrize(("name", "seed", "days"), sorted(OLD_DIGESTS))
def test_existing_scenarios_match_the_digests_of_the_old_code(name: str, seed: int, days: int) -> None:
    assert _digest(_meals(name, days, seed)) == OLD_DIGESTS[name, seed, days]


@pytest.mark.parametrize("name", ["paper", "paper-unannounced", "random"])
@pytest.mark.parametrize("patient", ["adult#001", "child#004"])
def test_existing_scenarios_equal_the_old_function(name: str, patient: str) -> None:
    """The same meals, bit for bit, as before, with the body-weight rule applied as it was
    (``grams * factor`` after generation), for many seeds and lengths."""
    factor = meal_size_factor(load_patient(patient))
    for seed in range(12):
        for days in (1, 2, 7):
            old = _old_scenario_meals(name, days, _rng(seed))
            assert _meals(name, days, seed) == old
            assert _meals(name, days, seed, factor) == tuple(
                Meal(m.minute, m.grams * factor, m.announced) for m in old
            )


# ---- the same seed, the same days ------------------------------------------------------------


@pytest.mark.parametrize("name", SEEDED)
def test_same_seed_same_days_other_seed_other_days(name: str) -> None:
    a, b, c = _meals(name, 4, 7), _meals(name, 4, 7), _meals(name, 4, 8)
    assert a == b and a != c
    assert get_scenario(name).events(4, _rng(7)).boluses == ()  # the controller boluses for meals


@pytest.mark.parametrize("name", SEEDED)
def test_seeded_scenarios_need_a_generator(name: str) -> None:
    with pytest.raises(ValueError, match="random generator"):
        get_scenario(name).events(2)


@pytest.mark.parametrize("name", ["carb-errors", "missed-bolus", "late-bolus"])
def test_perturbed_days_are_the_random_days(name: str) -> None:
    """Paired with ``random``: the same meals, starts and grams for the same seed."""
    for seed in range(10):
        base, other = _meals("random", 3, seed), _meals(name, 3, seed)
        assert [(m.minute, m.grams, m.eaten) for m in other] == [(m.minute, m.grams, m.eaten) for m in base]


@pytest.mark.parametrize("name", NEW)
def test_weight_rule_scales_true_and_announced_grams(name: str) -> None:
    """Scaling multiplies what is eaten and what is announced alike; nothing else changes."""
    factor = meal_size_factor(load_patient("child#001"))
    plain, scaled = _meals(name, 3, 5), _meals(name, 3, 5, factor)
    assert len(plain) == len(scaled) > 0
    for p, s in zip(plain, scaled, strict=True):
        assert (s.minute, s.announced, s.eaten, s.announce_delay_min) == (
            p.minute, p.announced, p.eaten, p.announce_delay_min
        )  # fmt: skip
        assert s.grams == pytest.approx(p.grams * factor, rel=1e-12)
        assert s.told_grams == pytest.approx(p.told_grams * factor, rel=1e-12)


# ---- everyday: simglucose's random day -------------------------------------------------------


def test_everyday_slots_are_simglucoses_numbers() -> None:
    """The numbers of simglucose's ``RandomScenario.create_scenario`` (scenario_gen.py)."""
    s = SIMGLUCOSE_SLOTS
    assert [x.probability for x in s] == [0.95, 0.3, 0.95, 0.3, 0.95, 0.3]
    assert [x.earliest_min / 60 for x in s] == [5, 9, 10, 14, 16, 20]
    assert [x.latest_min / 60 for x in s] == [9, 10, 14, 16, 20, 23]
    assert [x.mean_min / 60 for x in s] == [7, 9.5, 12, 15, 18, 21.5]
    assert [x.sd_min for x in s] == [60, 30, 60, 30, 60, 30]
    assert [x.mean_g for x in s] == [45, 10, 70, 10, 80, 10]
    assert [x.sd_g for x in s] == [10, 5, 10, 5, 10, 5]
    assert [x.announced for x in s] == [True, False, True, False, True, False]


def _rounded_normal_above_zero(mean: float, sd: float) -> tuple[float, float, float]:
    """P(round(X) >= 1) and the mean and SD of round(X) given that, X ~ N(mean, sd)."""
    k = np.arange(1, int(mean + 12 * sd))
    p = norm.cdf(k + 0.5, mean, sd) - norm.cdf(k - 0.5, mean, sd)
    m = float((k * p).sum() / p.sum())
    return float(p.sum()), m, float(math.sqrt((k * k * p).sum() / p.sum() - m * m))


def _by_slot(meals: tuple[Meal, ...]) -> dict[str, list[Meal]]:
    """Each meal's slot: announced meals and snacks lie in disjoint windows of the day."""
    out: dict[str, list[Meal]] = {s.name: [] for s in SIMGLUCOSE_SLOTS}
    for m in meals:
        tod = m.minute % 1440
        [slot] = [
            s
            for s in SIMGLUCOSE_SLOTS
            if s.announced == m.announced and s.earliest_min <= tod <= s.latest_min
        ]
        out[slot.name].append(m)
    return out


def test_everyday_follows_simglucoses_distribution() -> None:
    seeds, days = (1, 2, 3, 4), 365
    meals = tuple(m for seed in seeds for m in _meals("everyday", days, seed))
    n_days = len(seeds) * days
    for slot in SIMGLUCOSE_SLOTS:
        got = _by_slot(meals)[slot.name]
        p_eaten, mean_g, sd_g = _rounded_normal_above_zero(slot.mean_g, slot.sd_g)
        assert _within(len(got), n_days, slot.probability * p_eaten), slot.name
        tod = np.array([m.minute % 1440 for m in got])
        assert tod.min() >= slot.earliest_min and tod.max() <= slot.latest_min
        a, b = (
            (slot.earliest_min - slot.mean_min) / slot.sd_min,
            (slot.latest_min - slot.mean_min) / slot.sd_min,
        )
        t_mean, t_sd = (
            truncnorm.mean(a, b, slot.mean_min, slot.sd_min),
            truncnorm.std(a, b, slot.mean_min, slot.sd_min),
        )
        assert abs(tod.mean() - t_mean) <= 4 * t_sd / math.sqrt(len(got)), slot.name
        assert tod.std() == pytest.approx(t_sd, rel=0.1)
        grams = np.array([m.grams for m in got])
        assert np.all(grams == np.round(grams)) and grams.min() >= 1
        assert abs(grams.mean() - mean_g) <= 4 * sd_g / math.sqrt(len(got)), slot.name
        assert grams.std() == pytest.approx(sd_g, rel=0.1)
        assert all(m.announced == slot.announced and m.announced_grams is None and m.eaten for m in got)


def test_everyday_meals_are_in_order_within_their_day() -> None:
    meals = _meals("everyday", 30, 9)
    assert [m.minute for m in meals] == sorted(m.minute for m in meals)
    assert {m.minute // 1440 for m in meals} == set(range(30))


# ---- carb-errors: Deeb et al. 2017 -------------------------------------------------------------


def test_carb_errors_follow_deebs_classes() -> None:
    meals = tuple(m for seed in range(8) for m in _meals("carb-errors", 100, seed))
    factor = np.array([m.told_grams / m.grams for m in meals])
    assert all(m.announced and m.eaten for m in meals)
    n = len(factor)
    accurate, under, over = (0.8 <= factor) & (factor <= 1.2), factor < 0.8, factor > 1.2
    assert _within(int(accurate.sum()), n, 165 / 247)
    assert _within(int(under.sum()), n, 63 / 247)
    assert _within(int(over.sum()), n, 19 / 247)
    assert factor.min() >= 0.5 and factor.max() <= 1.5
    for sel, lo, hi in ((accurate, 0.8, 1.2), (under, 0.5, 0.8), (over, 1.2, 1.5)):
        half = (hi - lo) / math.sqrt(12)  # SD of a uniform
        assert abs(factor[sel].mean() - (lo + hi) / 2) <= 4 * half / math.sqrt(sel.sum())
    expected = (165 * 1.0 + 63 * 0.65 + 19 * 1.35) / 247
    assert abs(factor.mean() - expected) < 0.01


# ---- missed-bolus, late-bolus, fasting ----------------------------------------------------------


def test_missed_bolus_one_meal_a_day_drawn_uniformly() -> None:
    missed = {name: 0 for name, *_ in RANDOM_MEAL_RULES}
    n_days = 0
    for seed in range(6):
        meals = _meals("missed-bolus", 100, seed)
        for d in range(100):
            of_day = [m for m in meals if m.minute // 1440 == d]
            assert len(of_day) == 3 and all(m.eaten for m in of_day)
            [i] = [i for i, m in enumerate(of_day) if not m.announced]
            missed[RANDOM_MEAL_RULES[i][0]] += 1
            assert all(m.told_grams == m.grams for m in of_day if m.announced)
        n_days += 100
    assert all(_within(c, n_days, 1 / 3) for c in missed.values()), missed


def test_late_bolus_delays_on_the_tick_grid_from_15_to_45_min() -> None:
    delays = np.array([m.announce_delay_min for seed in range(6) for m in _meals("late-bolus", 100, seed)])
    values = list(range(15, 50, 5))
    assert set(delays.tolist()) == set(values)
    assert all(_within(int((delays == v).sum()), len(delays), 1 / 7) for v in values)
    meals = _meals("late-bolus", 2, 3)
    assert all(m.announced and m.told_grams == m.grams and m.announced_minute == m.minute + m.announce_delay_min
               for m in meals)  # fmt: skip


def test_fasting_alternates_a_random_day_and_a_day_without_food() -> None:
    for seed in range(5):
        base, fast = _meals("random", 7, seed), _meals("fasting", 7, seed)
        assert fast == tuple(m for m in base if (m.minute // 1440) in (0, 2, 4, 6))
    assert {m.minute // 1440 for m in _meals("fasting", 2, 1)} == {0}


def test_meal_faults_fit_the_scenarios_meals() -> None:
    assert ClosedLoopConfig(scenario="fasting", days=2, faults=FaultSpec.parse("meal_forgot=3")).days == 2
    with pytest.raises(InputError, match="4 meal faults, but 3 meals"):
        ClosedLoopConfig(scenario="fasting", days=2, faults=FaultSpec.parse("meal_forgot=4"))


# ---- bad names, seeds and parameters -------------------------------------------------------------


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: get_scenario("holiday"), "scenario"),
        (lambda: get_scenario("fasting").events(1, _rng(1)), "days"),
        (lambda: get_scenario("paper").events(8), "days"),
        (lambda: get_scenario("random").events(0, _rng(1)), "days"),
        (lambda: get_scenario("random").events(2, _rng(1), grams_scale=0.0), "meal_size"),
        (lambda: LateBolus(earliest_delay_min=17), "scenario.earliest_delay_min"),
        (lambda: LateBolus(earliest_delay_min=45, latest_delay_min=15), "scenario.latest_delay_min"),
        (lambda: CarbErrors(class_shares=(0.5, 0.5, 0.5)), "scenario.class_shares"),
        (lambda: CarbErrors(factor_edges=(0.9, 0.8, 1.2, 1.5)), "scenario.factor_edges"),
        (lambda: MissedBolus(missed_per_day=4), "scenario.missed_per_day"),
        (lambda: Everyday(slots=()), "scenario.slots"),
        (lambda: ClosedLoopConfig(scenario="fasting", days=1), "days"),
        (lambda: ClosedLoopConfig(scenario="late-bolus", seed=-1), "seed"),
        # counted on the run's own meals: 3 on the fed day, none on the fasting day
        (
            lambda: ClosedLoopConfig(scenario="fasting", days=2, faults=FaultSpec.parse("meal_forgot=4")),
            "faults",
        ),
    ],
)
def test_bad_parameters_name_the_field(make: object, field: str) -> None:
    with pytest.raises(InputError) as err:
        make()  # type: ignore[operator]
    assert err.value.field == field


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--scenario", "holiday"], "scenario"),
        (["--scenario", "everyday", "--seed", "-3"], "seed"),
        (["--scenario", "carb-errors", "--seed", "x"], "seed"),
        (["--scenario", "fasting", "--days", "1"], "days"),
        (["--scenario", "paper", "--days", "8"], "days"),
        (["--scenario", "late-bolus", "--days", "400"], "days"),
        (["--scenario", "missed-bolus", "--sensitivity", "strong"], "sensitivity"),
        (["--scenario", "fasting", "--days", "2", "--faults", "meal_size=4"], "faults"),
    ],
)
def test_cli_bad_input_is_one_line_status_2_nothing_written(
    args: list[str], field: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    days = [] if "--days" in args else ["--days", "1"]
    assert main(["run", "--controller", "basal-bolus", *args, *days, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"error: {field}:" in err[0], err
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ('scenarios = ["everyday", "holiday"]\n', "sweep.scenarios"),
        ('scenarios = ["fasting"]\ndays = 1\n', "sweep.days"),
        ('scenarios = ["random", "paper"]\ndays = 9\n', "sweep.days"),
        ('scenarios = ["late-bolus"]\nseeds = [-2]\n', "sweep.seeds"),
        ('scenarios = ["late-bolus"]\nsensitivity = ["strong"]\n', "sensitivity"),
    ],
)
def test_bad_sweep_is_status_2_nothing_written(
    text: str, field: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "s.toml"
    cfg.write_text('[sweep]\npatients = ["adult#001"]\ncontrollers = ["basal-bolus"]\n' + text)
    out = tmp_path / "out"
    assert main(["sweep", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"error: {field}" in err[0], err
    assert not out.exists()


def test_sweep_crosses_every_scenario_with_the_sensitivity_variants() -> None:
    names = ", ".join(f'"{n}"' for n in library.SCENARIOS if n not in ("paper", "paper-unannounced"))
    variants = ", ".join(f'"{v}"' for v in SENSITIVITY_VARIANTS)
    spec = parse_sweep(f'[sweep]\npatients = ["adult#001"]\ncontrollers = ["basal-bolus"]\n'
                       f"scenarios = [{names}]\nsensitivity = [{variants}]\ndays = 14\n")  # fmt: skip
    pairs = {(c.scenario, c.sensitivity) for c in spec.configs}
    assert len(spec.configs) == len(pairs) == 6 * 3 and all(c.days == 14 for c in spec.configs)


def test_study_scenarios_lists_every_scenario_and_variant(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for name, scenario in library.LIBRARY.items():
        assert f"  {name}" in "\n".join(lines) and any(scenario.description in line for line in lines)
        assert scenario.description and "\n" not in scenario.description
        assert scenario.__doc__ and len(scenario.__doc__) > 80  # the rule written where it is made
    for name in SENSITIVITY_VARIANTS:
        load_profile(name)
        assert any(line.strip().startswith(name) for line in lines)


# ---- sensitivity variants ---------------------------------------------------------------------------


def test_sensitivity_variants_default_and_strong_rule() -> None:
    assert ClosedLoopConfig().sensitivity == "paper"
    t = np.arange(0, 1440, 1.0)
    paper, strong = load_profile("paper").at_minutes(t), load_profile("paper-strong").at_minutes(t)
    np.testing.assert_allclose(strong, 1 + 2 * (paper - 1), atol=1e-12)  # the swing about 1 doubled
    np.testing.assert_array_equal(load_profile("constant").at_minutes(t), 1.0)


# ---- the closed loop on every new scenario ------------------------------------------------------------


@pytest.fixture(scope="module")
def smoke_runs() -> dict[str, object]:
    return {
        name: run_closed_loop(ClosedLoopConfig(controller="basal-bolus", scenario=name, days=2 if name == "fasting" else 1,
                                               seed=4, meal_size="weight", patient="adolescent#003"))
        for name in NEW
    }  # fmt: skip


@pytest.mark.parametrize("name", NEW)
def test_closed_loop_runs_on_every_new_scenario(name: str, smoke_runs: dict[str, object]) -> None:
    res = smoke_runs[name]
    m = res.metrics  # type: ignore[attr-defined]
    # the 07:00 mean has no value in the overnight window (00:00-06:00) in any scenario
    undefined = (m.window == "overnight") & (m.metric == "mean_at_0700")
    assert np.isfinite(m.value[~undefined].to_numpy(dtype=float)).all()
    trace = res.trace  # type: ignore[attr-defined]
    assert len(trace) == (2 if name == "fasting" else 1) * 288
    meals = res.meals  # type: ignore[attr-defined]
    told = {(-(-m.announced_minute // 5)) * 5: m.told_grams for m in meals if m.told_grams > 0}
    got = trace.set_index("time_min").announced_g
    assert got[got > 0].to_dict() == pytest.approx(told)
    assert trace.cho_g.sum() == pytest.approx(sum(m.grams for m in meals if m.eaten))
    boluses = trace.set_index("time_min").bolus_u
    assert all(boluses[t] > 0 for t in told)  # the meal bolus comes with the announcement, late or not


def test_late_announcement_reaches_the_controller_late(smoke_runs: dict[str, object]) -> None:
    res = smoke_runs["late-bolus"]
    trace = res.trace.set_index("time_min")  # type: ignore[attr-defined]
    for m in res.meals:  # type: ignore[attr-defined]
        start = -(-m.minute // 5) * 5
        assert trace.announced_g[start] == 0.0 and trace.bolus_u[start] == 0.0  # nothing at the start
        assert trace.announced_g[start + m.announce_delay_min] == pytest.approx(m.grams)


def test_fasting_day_has_no_food_and_no_bolus(smoke_runs: dict[str, object]) -> None:
    trace = smoke_runs["fasting"].trace  # type: ignore[attr-defined]
    day2 = trace[trace.time_min >= 1440]
    assert day2.cho_g.sum() == 0.0 and day2.announced_g.sum() == 0.0
    assert trace[trace.time_min < 1440].cho_g.sum() > 0


def test_a_scenarios_own_bolus_is_given_and_told(monkeypatch: pytest.MonkeyPatch) -> None:
    """A scenario's bolus (the person's own) goes to the pump at its tick and to the controller."""

    class OneBolus(Scenario):
        name = "one-bolus"
        description = "no meal, 1 U at 06:02"

        def _generate(self, days: int, rng: np.random.Generator | None, grams_scale: float) -> ScenarioEvents:
            return ScenarioEvents((), (Bolus(6 * 60 + 2, 1.0),))

    monkeypatch.setattr(library, "LIBRARY", {**library.LIBRARY, "one-bolus": OneBolus()})
    res = run_closed_loop(
        ClosedLoopConfig(controller="basal-bolus", scenario="one-bolus", days=1, cgm_noise=False)
    )
    bolus = res.trace.set_index("time_min").bolus_u
    assert bolus[6 * 60 + 5] == pytest.approx(1.0) and bolus.drop(6 * 60 + 5).sum() == 0.0


def test_run_help_names_every_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    """The option's help is written by hand (the CLI imports no simulation code to build its parser)."""
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--help"])
    assert exit_.value.code == 0
    text = re.sub(r"-\s+", "-", capsys.readouterr().out)  # argparse wraps lines after a hyphen
    assert all(name in text for name in library.SCENARIOS)
    assert all(name in text for name in SENSITIVITY_VARIANTS)
