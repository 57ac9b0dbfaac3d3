"""The one run-folder writer (``study.sim.results.write_run``) and the atomic file writer: complete
folders only, no accidental replacement, and the permissions of the user's umask."""

from __future__ import annotations

import json
import os
import stat
import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest

from study.common.atomic import write_csv, write_text
from study.common.errors import InputError
from study.sim.loop import ClosedLoopConfig, ClosedLoopResult, run_closed_loop
from study.sim.results import RUN_FILES, claim, result_key, stored_key, write_run


@pytest.fixture(scope="module")
def one_day() -> tuple[ClosedLoopResult, ClosedLoopConfig]:
    cfg = ClosedLoopConfig(controller="mpc", days=1, cgm_noise=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return run_closed_loop(cfg), cfg


@pytest.fixture
def umask_002() -> Iterator[None]:
    old = os.umask(0o002)
    try:
        yield
    finally:
        os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_atomic_files_get_the_umask_permissions(tmp_path: Path, mask: int) -> None:
    old = os.umask(mask)
    try:
        write_text("x", tmp_path / "a.txt")
        with open(tmp_path / "plain.txt", "w") as fh:  # what any other file gets
            fh.write("x")
    finally:
        os.umask(old)
    assert _mode(tmp_path / "a.txt") == _mode(tmp_path / "plain.txt") == 0o666 & ~mask


def test_run_folder_and_files_get_the_umask_permissions(tmp_path: Path, one_day, umask_002) -> None:  # type: ignore[no-untyped-def]
    folder = write_run(*one_day, tmp_path / "a" / "run")
    assert _mode(folder) == _mode(folder.parent) == 0o775
    assert {_mode(folder / f) for f in RUN_FILES} == {0o664}


def test_write_run_stores_the_key_and_refuses_to_replace(tmp_path: Path, one_day) -> None:  # type: ignore[no-untyped-def]
    result, cfg = one_day
    folder = write_run(result, cfg, tmp_path / "run")
    assert stored_key(folder) == result_key(cfg) == json.loads((folder / "run.json").read_text())["key"]
    before = {f: (folder / f).read_bytes() for f in RUN_FILES}
    with pytest.raises(InputError, match="already holds a run"):
        write_run(result, cfg, folder)
    assert {f: (folder / f).read_bytes() for f in RUN_FILES} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary folder left behind
    write_run(result, cfg, folder, replace=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_write_run_never_replaces_a_folder_of_other_files(tmp_path: Path, one_day) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    with pytest.raises(InputError, match="not a run's"):
        write_run(*one_day, tmp_path / "mine", replace=True)
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"


def test_an_incomplete_run_is_not_a_stored_one(tmp_path: Path, one_day) -> None:  # type: ignore[no-untyped-def]
    folder = write_run(*one_day, tmp_path / "run")
    (folder / "trace.csv").unlink()
    assert stored_key(folder) is None


def test_claim_is_exclusive(tmp_path: Path) -> None:
    with claim(tmp_path / "x"):
        with pytest.raises(InputError, match="another run is writing"):
            with claim(tmp_path / "x"):
                pass
    with claim(tmp_path / "x"):
        pass


def test_write_csv_creates_parents(tmp_path: Path) -> None:
    import pandas as pd

    write_csv(pd.DataFrame({"a": [1]}), tmp_path / "p" / "q" / "f.csv")
    assert (tmp_path / "p" / "q" / "f.csv").read_text() == "a\n1\n"


def test_no_replace_write_refuses_an_existing_file(tmp_path: Path) -> None:
    import pandas as pd

    target = tmp_path / "f.csv"
    write_text("first", target)
    with pytest.raises(FileExistsError):
        write_csv(pd.DataFrame({"a": [2]}), target, replace=False)
    assert target.read_text() == "first" and [p.name for p in tmp_path.iterdir()] == ["f.csv"]
    write_csv(pd.DataFrame({"a": [2]}), tmp_path / "new.csv", replace=False)
    assert (tmp_path / "new.csv").read_text() == "a\n2\n"
