"""Compiled QPs on disk (study.control.qp_cache): read back bit for bit, keyed by what the QP is a
function of, a damaged or unwritable cache never an error, and a native run that finds its QP
there never imports cvxpy."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from study.control import native, qp_cache
from study.control.cftoc import CFTOC, CFTOCConfig
from study.control.lunze import discretise

MODEL = discretise()
FIELDS = native._ARRAY_FIELDS


def _problem(**cfg: object) -> CFTOC:
    return CFTOC(MODEL, 21.12, CFTOCConfig(**cfg), -16.56, basal_glucose_mg_dl=138.56)  # type: ignore[arg-type]


def _assert_same(a: native.CompiledQP, b: native.CompiledQP) -> None:
    assert a.n_params == b.n_params
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert getattr(a, name).dtype == getattr(b, name).dtype


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty cache folder of this test's own, and no compilations remembered in this process."""
    monkeypatch.setenv(qp_cache.CACHE_ENV, str(tmp_path))
    monkeypatch.setattr(native, "_COMPILED", {})
    return tmp_path


def test_a_stored_qp_is_read_back_without_building_the_cvxpy_problem(cache: Path) -> None:
    first = native.compile_qp(_problem())
    assert len(list((cache / "qp").glob("*.npz"))) == 1
    native._COMPILED.clear()
    again = _problem()
    second = native.compile_qp(again)
    assert "_cvx" not in vars(again)  # the cvxpy problem was never built
    _assert_same(first, second)


def test_canonicalisation_is_a_function_of_the_definition(monkeypatch: pytest.MonkeyPatch) -> None:
    """What makes a key of the definition sound: the same definition compiled afresh after other
    cvxpy problems were built (other variable ids) gives the same arrays to the last digit, in
    both forms and with the low-glucose slacks."""
    monkeypatch.setenv(qp_cache.CACHE_ENV, "")
    monkeypatch.setattr(native, "_COMPILED", {})
    for cfg in ({}, {"form": "state-space"}, {"Q_low": 10.0, "low_mg_dl": 100.0}):
        first = native.compile_qp(_problem(**cfg))
        for other in ({"N": 12}, {"form": "state-space", "terminal": "hard"}):
            native.compile_qp(_problem(**other))
        native._COMPILED.clear()
        _assert_same(first, native.compile_qp(_problem(**cfg)))


def test_the_key_follows_the_definition_and_the_floating_point(monkeypatch: pytest.MonkeyPatch) -> None:
    base = _problem().definition_digest()
    assert _problem().definition_digest() == base
    assert _problem(solver="PIQP").definition_digest() == base  # the solver does not change the QP
    for changed in (_problem(Q=2.0), _problem(N=20), _problem(Q_low=1.0),
                    CFTOC(MODEL, 21.13, CFTOCConfig(), -16.56), CFTOC(MODEL, 21.12, CFTOCConfig(), 0.0)):  # fmt: skip
        assert changed.definition_digest() != base
    key = qp_cache.key(base, 0, compiler=native.SOURCE_DIGEST)
    assert qp_cache.key(base, 1, compiler=native.SOURCE_DIGEST) != key
    assert qp_cache.key(base, 0, compiler="another compiler") != key
    monkeypatch.setenv("OPENBLAS_CORETYPE", "Sandybridge")
    assert qp_cache.key(base, 0, compiler=native.SOURCE_DIGEST) != key


def test_a_damaged_file_is_a_miss_and_an_unwritable_folder_no_error(cache: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    first = native.compile_qp(_problem())
    (stored,) = (cache / "qp").glob("*.npz")
    stored.write_bytes(b"not a zip file")
    native._COMPILED.clear()
    _assert_same(first, native.compile_qp(_problem()))
    assert qp_cache.load(stored.stem) is not None  # written anew
    monkeypatch.setenv(qp_cache.CACHE_ENV, "/proc/no-such-folder")
    native._COMPILED.clear()
    _assert_same(first, native.compile_qp(_problem()))


def test_a_native_run_that_finds_its_qp_never_imports_cvxpy(tmp_path: Path) -> None:
    """Two processes, one day of GP-MPC on PIQP's native path: the first compiles the QP and
    stores it, the second reads it and ends with no cvxpy module loaded, the same trace."""
    script = textwrap.dedent("""
        import hashlib, sys
        import study
        cfg = study.ClosedLoopConfig(days=1, controller_settings=study.ControllerConfig(
            cftoc=study.CFTOCConfig(solver="PIQP", path="native")))
        trace = study.run_closed_loop(cfg).trace.drop(columns=["solve_time_s", "solver_time_s"])
        print(hashlib.md5(trace.to_csv(index=False).encode()).hexdigest(), "cvxpy" in sys.modules)
    """)
    env = {**os.environ, qp_cache.CACHE_ENV: str(tmp_path)}
    runs = [subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True,
                           cwd=tmp_path).stdout.split() for _ in range(2)]  # fmt: skip
    assert runs[0][1] == "True" and runs[1][1] == "False"
    assert runs[0][0] == runs[1][0]
