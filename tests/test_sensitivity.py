from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from study.common.errors import InputError
from study.patient.sensitivity import SensitivityProfile, builtin_profiles, load_profile


def test_builtin_profiles_present() -> None:
    names = set(builtin_profiles())
    assert {"constant", "paper", "design-prototype"} <= names
    assert sum(n.startswith("visentin") for n in names) >= 3


def test_constant_is_one() -> None:
    np.testing.assert_array_equal(load_profile("constant").at_minutes(np.arange(0, 3000, 7)), 1.0)


@pytest.mark.parametrize("name", sorted(builtin_profiles()))
def test_periodic_smooth_and_plateaus(name: str) -> None:
    prof = load_profile(name)
    t = np.arange(0, 1440, 1.0)
    k = prof.at_minutes(t)
    np.testing.assert_allclose(prof.at_minutes(t + 1440 * 3), k, atol=1e-12)
    assert np.max(np.abs(np.diff(np.r_[k, k[0]]))) < 0.02  # no jumps at 1-min resolution
    half = prof.transition_h / 2
    for h, lvl in zip(prof.hours, prof.levels, strict=True):
        assert prof.at_minutes([60 * (h + half + 0.01)])[0] == pytest.approx(lvl)


def test_design_prototype_nodes() -> None:
    prof = load_profile("design-prototype")
    assert prof.at_minutes([120, 7 * 60, 15 * 60, 22 * 60]).tolist() == [1.3, 0.7, 1.0, 1.3]
    # centred transition: halfway at the node
    assert prof.at_minutes([240])[0] == pytest.approx(1.0)


def test_profile_from_file(tmp_path: Path) -> None:
    f = tmp_path / "mine.csv"
    f.write_text("hour,k_is\n6,0.8\n18,1.2\n")
    prof = load_profile(str(f))
    assert prof.at_minutes([12 * 60, 0])[0] == pytest.approx(0.8)


@pytest.mark.parametrize(
    "text",
    ["hour,k_is\n25,1\n", "hour,k_is\n3,-1\n", "hour,k_is\n3,abc\n", "a,b\n1,2\n", "hour,k_is\n1,1\n2,2\n"],
)
def test_bad_files_name_the_field(tmp_path: Path, text: str) -> None:
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(InputError) as err:
        load_profile(str(f))
    assert str(err.value).startswith("sensitivity")


def test_unknown_name() -> None:
    with pytest.raises(InputError, match="neither a profile name"):
        load_profile("nope")


def test_dataclass_validation() -> None:
    with pytest.raises(InputError):
        SensitivityProfile("x", (1.0, 0.5), (1.0, 1.0))
