"""The gymnasium environment (study.envs): gymnasium's own checker, a basal-only week against
``study simulate``, seeding, the pump's clipping, termination, the reward, and bad input."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium", reason="gymnasium (the extra 'gym') is not installed")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from study.cli.main import main as study_main  # noqa: E402
from study.common.atomic import write_csv  # noqa: E402
from study.common.errors import InputError  # noqa: E402
from study.devices.pump import Pump, load_pump  # noqa: E402
from study.envs import ENV_ID, GlucoseEnv  # noqa: E402
from study.envs.glucose import risk_index  # noqa: E402
from study.patient.patients import load_patient  # noqa: E402
from study.sim.metrics import risk  # noqa: E402
from study.sim.open_loop import OpenLoopConfig, simulate_open_loop  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def test_registered_id_builds_the_environment() -> None:
    assert gymnasium.spec(ENV_ID).entry_point == "study.envs.glucose:GlucoseEnv"
    env = gymnasium.make(ENV_ID, patient="child#003", days=1)
    assert isinstance(env.unwrapped, GlucoseEnv) and env.unwrapped.patient == "child#003"
    # gymnasium's "module:id" form imports the registering package itself
    assert isinstance(gymnasium.make(f"study.envs:{ENV_ID}", days=1).unwrapped, GlucoseEnv)


def test_gymnasium_env_checker_passes() -> None:
    """check_env on the raw environment; its one warning is about the action's unit (U/h, as asked
    for, not a normalised [-1, 1]), every other warning fails the test."""
    env = gymnasium.make(ENV_ID, days=1, seed=5)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    other = [str(w.message) for w in caught if "symmetric and normalized" not in str(w.message)]
    assert not other, other


@pytest.mark.slow
def test_basal_only_week_is_study_simulate(tmp_path: Path) -> None:
    """A week at the patient's basal every step gives the glucose of ``study simulate`` with that
    basal, the episode's meals and its CGM seed: the same CSV, byte for byte (the CSV holds 10
    significant digits), and the same float64 arrays exactly (same plant, CGM and pump objects,
    same operations in the same order: no tolerance is needed)."""
    patient, days, sensitivity = "adult#001", 7, "paper"
    env = GlucoseEnv(patient=patient, scenario="random", seed=11, days=days, sensitivity=sensitivity)
    _, info = env.reset()
    basal_u_per_h = load_patient(patient).basal_u_per_min * 60.0
    steps, done = 0, False
    while not done:
        _, _, terminated, truncated, _ = env.step(np.array([basal_u_per_h]))
        assert not terminated
        steps, done = steps + 1, truncated
    assert steps == days * 288
    trace = env.trace()
    rate_u_per_min = basal_u_per_h / 60.0  # the environment's own U/h -> U/min
    meals = tuple(m for m in env.meals if m.eaten)
    assert len(meals) >= 3 * days
    argv = ["simulate", "--patient", patient, "--days", str(days), "--sensitivity", sensitivity,
            "--basal", repr(rate_u_per_min), "--cgm-noise", str(info["cgm_seed"]),
            *(a for m in meals for a in ("--meal", f"{m.minute}={m.grams!r}")),
            "--out", str(tmp_path / "simulate.csv")]  # fmt: skip
    assert study_main(argv) == 0
    write_csv(trace, tmp_path / "env.csv")
    assert (tmp_path / "env.csv").read_bytes() == (tmp_path / "simulate.csv").read_bytes()
    frame = simulate_open_loop(OpenLoopConfig(
        patient=patient, days=days, meals=meals, basal_u_per_min=rate_u_per_min, sensitivity=sensitivity,
        cgm_seed=info["cgm_seed"],
    ))  # fmt: skip
    for column in ("bg_mg_dl", "cgm_mg_dl", "insulin_u_per_min", "cho_g_per_min"):
        assert np.array_equal(trace[column].to_numpy(), frame[column].to_numpy()), column


def _episode(env: GlucoseEnv, seed: int | None, n_steps: int) -> list[tuple[float, ...]]:
    obs, info = env.reset(seed=seed)
    env.action_space.seed(0)
    out = [(*obs, info["meal_seed"], info["cgm_seed"])]
    for _ in range(n_steps):
        obs, reward, _, _, info = env.step(env.action_space.sample() * 0.1)
        out.append((*obs, float(reward), info["bg_mg_dl"]))
    return out


def test_the_same_seed_gives_the_same_episode() -> None:
    a = GlucoseEnv(scenario="random", days=1)
    b = GlucoseEnv(scenario="random", days=1)
    first = _episode(a, 4, 288)
    assert _episode(b, 4, 288) == first
    assert _episode(a, 4, 288) == first  # a seeded reset replays, whatever came before
    assert _episode(a, None, 288) != first  # an unseeded one continues the stream
    assert _episode(a, 5, 288) != first
    # the constructor's seed is the first reset's
    assert _episode(GlucoseEnv(scenario="random", days=1, seed=4), None, 288) == first
    assert any(row[1] > 0 for row in first)  # the scenario's meals are announced


@pytest.mark.parametrize("rate_u_per_h", [-5.0, 0.0, 12.5, 30.0, 100.0, math.inf, math.nan])
def test_an_action_is_clipped_as_the_pump_clips(rate_u_per_h: float) -> None:
    """The pump's limits (0 to 30 U/h for Insulet), its rule for a non-finite request (0), on
    the insulin that reaches the plant in each of the period's minutes."""
    env = GlucoseEnv(scenario="paper", days=1)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([rate_u_per_h]))
    expected = Pump(load_pump("Insulet")).deliver(rate_u_per_h / 60.0)
    assert expected == (min(max(rate_u_per_h, 0.0), 30.0) / 60.0 if math.isfinite(rate_u_per_h) else 0.0)
    assert env.trace().insulin_u_per_min.tolist() == [expected] * 5
    assert info["insulin_u_per_h"] == pytest.approx(expected * 60.0, rel=1e-12)  # a sum of five
    assert env.action_space.high[0] == 30.0


def test_the_episode_ends_below_40_mg_dl() -> None:
    env = GlucoseEnv(patient="adult#001", scenario="paper", days=1)
    env.reset(seed=0)
    terminated, bg, steps = False, math.nan, 0
    while not terminated:
        _, _, terminated, truncated, info = env.step(np.array([30.0]))
        assert not truncated, "30 U/h for a day must bring glucose below 40 mg/dl"
        if not terminated:
            assert info["bg_mg_dl"] >= 40.0
        bg, steps = info["bg_mg_dl"], steps + 1
    assert bg < 40.0 and steps < 288


def test_reward_is_the_negative_change_of_kovatchevs_risk() -> None:
    """The risk of one value is the suite's LBGI + HBGI of that one sample (study.sim.metrics); it is
    0 near 112.5 mg/dl and capped at 100 at and beyond the fit range, as simglucose caps it."""
    for g in (39.0, 54.0, 70.0, 112.5, 180.0, 250.0, 400.0, 599.0):
        assert risk_index(g) == pytest.approx(sum(risk(np.array([g]))), rel=1e-12)
    assert risk_index(112.5) < 1e-3 and risk_index(20.0) == risk_index(600.0) == 100.0
    env = GlucoseEnv(scenario="paper", days=1)
    obs0, _ = env.reset(seed=2)
    obs1, reward, _, _, _ = env.step(np.array([0.0]))
    assert reward == risk_index(obs0[0]) - risk_index(obs1[0])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"patient": "adult#011"}, "patient"), ({"days": 0}, "days"), ({"days": 1.5}, "days"),
     ({"scenario": "paper", "days": 8}, "days"), ({"scenario": "nope"}, "scenario"),
     ({"sensitivity": "nope"}, "sensitivity"), ({"seed": -1}, "seed")],
)  # fmt: skip
def test_bad_input_names_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(InputError) as err:
        GlucoseEnv(**kwargs)  # type: ignore[arg-type]
    assert err.value.field == field


def test_bad_input_through_gymnasium_make() -> None:
    with pytest.raises(InputError, match=r"^patient: "):
        gymnasium.make(ENV_ID, patient="adult#011")


def test_keyword_only_constructor() -> None:
    with pytest.raises(TypeError):
        GlucoseEnv("adult#001")  # type: ignore[misc]


def test_import_study_does_not_import_gymnasium() -> None:
    code = "import sys, study; sys.exit('gymnasium' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT, timeout=120).returncode == 0
