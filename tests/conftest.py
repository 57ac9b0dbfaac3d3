"""Shared test helpers: the paper's closed-loop runs are computed once per test session; the
``slow`` marker on every test that needs them; a fixed Hypothesis profile for CI."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

# One BLAS thread per process unless the caller chose otherwise (the portable variants run two):
# the Makefile exports the same, so `pytest` by hand runs what `make test` runs. Set before numpy
# is imported; if a plugin imported it first, its thread pool is limited the same way.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
if "numpy" in sys.modules:
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=int(os.environ["OPENBLAS_NUM_THREADS"]), user_api="blas")

# Compiled QPs (study.control.qp_cache) in a folder of this session's own, unless the caller names
# one: the tests then never read what an earlier checkout or a developer's runs compiled, and the
# CLI's subprocesses share this session's compilations as the session's own runs do.
_QP_CACHE = None
if "STUDY_CACHE_DIR" not in os.environ:
    import tempfile

    _QP_CACHE = tempfile.mkdtemp(prefix="study-test-cache-")
    os.environ["STUDY_CACHE_DIR"] = _QP_CACHE

# PIQP ships an AVX-512 and an AVX2 build and loads the first its ``instruction_set`` module allows;
# a stand-in module that reports no AVX-512 loads the AVX2 build, as on a CPU without AVX-512
# (``tests/variants.py``'s ``piqp-avx2`` variant). Only this process: the CLI's subprocesses load
# what the machine offers.
if os.environ.get("STUDY_PIQP_ISA") == "avx2":
    import types

    _isa = types.ModuleType("piqp.instruction_set")
    _isa.avx512f, _isa.avx2 = False, True  # type: ignore[attr-defined]
    sys.modules["piqp.instruction_set"] = _isa

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

from study.experiments.paper import RUNS, experiment_config  # noqa: E402
from study.sim.loop import ClosedLoopResult, run_closed_loop  # noqa: E402

DATA = Path(__file__).parent / "data"

#: Fixtures that run 7-day closed loops, an identification or a sweep: a test using one is ``slow``
#: (``make test-fast`` skips it).
SLOW_FIXTURES = frozenset({"paper_results", "record", "identification_job", "quick_tier"})

# CI: derandomised (the examples follow from each test's source, the same on every run), no
# example database carried between runs, no deadline (a shared CI machine's timing is not a test).
settings.register_profile("ci", derandomize=True, database=None, deadline=None, print_blob=True)
settings.register_profile("dev", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev"))


class DriftLog:
    """What the numerically sensitive tests measured against their golden values: one row per
    quantity (its value, the golden value, the tolerance). ``tests/variants.py`` runs the
    ``portable`` tests under other machines' floating point and tabulates the worst drift of each
    quantity against its tolerance from these rows (``$STUDY_DRIFT_FILE``, a CSV, when set)."""

    def __init__(self) -> None:
        self.rows: list[dict[str, object]] = []

    def __call__(self, group: str, quantity: str, value: float, golden: float, tolerance: float) -> None:
        """Record one comparison (``group``: the kind of golden value, e.g. ``golden metric``)."""
        self.rows.append(
            {"group": group, "quantity": quantity, "value": value, "golden": golden, "tolerance": tolerance}
        )


_DRIFTS = DriftLog()


@pytest.fixture(scope="session")
def drift() -> DriftLog:
    """The session's :class:`DriftLog`."""
    return _DRIFTS


def floating_point_environment() -> dict[str, object]:
    """What decides this process's rounding: Python, numpy's SIMD paths, each BLAS's kernel and
    threads, and which PIQP build is loaded (None if PIQP is not imported)."""
    import platform

    import numpy as np
    from numpy._core._multiarray_umath import (  # type: ignore[import-not-found]
        __cpu_dispatch__,
        __cpu_features__,
    )
    from threadpoolctl import threadpool_info

    piqp = [m.rsplit(".", 1)[1] for m in sys.modules if m.startswith("piqp.piqp_python")]
    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        # the dispatched SIMD targets in use (NPY_DISABLE_CPU_FEATURES switches them off here)
        "numpy_simd": [f for f in __cpu_dispatch__ if __cpu_features__.get(f)],
        "blas": sorted(
            {f"{i['prefix']}:{i.get('architecture')}:{i['num_threads']}" for i in threadpool_info()}
        ),
        "piqp_build": piqp[0] if piqp else None,
    }


def pytest_sessionfinish(session: pytest.Session) -> None:
    import shutil

    for job in _JOBS.values():
        if job.process.poll() is None:  # a session ended early (-x, ^C): no job outlives it
            job.process.kill()
        job.wait()
        shutil.rmtree(job.out, ignore_errors=True)
    if _QP_CACHE is not None:
        shutil.rmtree(_QP_CACHE, ignore_errors=True)
    target = os.environ.get("STUDY_DRIFT_FILE")
    if target:
        import json

        import pandas as pd

        pd.DataFrame(_DRIFTS.rows, columns=["group", "quantity", "value", "golden", "tolerance"]).to_csv(
            target, index=False, float_format="%.10g"
        )
        Path(target).with_suffix(".env.json").write_text(json.dumps(floating_point_environment(), indent=1))


class BackgroundJob:
    """A command a fixture waits for, run as a subprocess of its own (its output folder ``out``)."""

    def __init__(self, argv: list[str], out: Path) -> None:
        self.out = out
        root = Path(__file__).resolve().parents[1]
        self.process = subprocess.Popen(
            argv, cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )

    def wait(self) -> tuple[int, str]:
        """Its exit status and standard error, once it has ended."""
        _, err = self.process.communicate()
        return self.process.returncode, err


#: the patient the identification tests re-identify, by the command `make models` runs
IDENTIFIED_PATIENT = "adult#001"
_JOBS: dict[str, BackgroundJob] = {}


def _identification_job() -> BackgroundJob:
    """adult#001's identification, started on first call. It is a single process of about 100 s,
    so it is started as soon as collection shows a selected test needs it
    (:func:`pytest_collection_finish`): it then runs beside this process while this one runs the
    other tests, instead of on the suite's critical path. In `make test` the AVX2 variant starts
    its own as well, so for its first minutes four processes share two cores; the variant ends
    after about four minutes, and the main process's job then has the second core to itself
    (measured: pytest 542 s before, 442 s after, on a fresh clone). The job inherits this
    process's environment, so it computes with the same floating point. A session killed by a
    signal leaves it running to its end (about 100 s) and its temporary folder behind."""
    if "identification" not in _JOBS:
        import tempfile

        out = Path(tempfile.mkdtemp(prefix="study-test-identification-"))
        argv = [
            sys.executable,
            "-m",
            "study.identification",
            "--patient",
            IDENTIFIED_PATIENT,
            "--out",
            str(out),
        ]
        _JOBS["identification"] = BackgroundJob(argv, out)
    return _JOBS["identification"]


def pytest_collection_finish(session: pytest.Session) -> None:
    if session.config.option.collectonly:
        return
    if any("identification_job" in getattr(item, "fixturenames", ()) for item in session.items):
        _identification_job()


@pytest.fixture(scope="session")
def identification_job() -> BackgroundJob:
    """:func:`_identification_job`: the re-identification of :data:`IDENTIFIED_PATIENT`."""
    return _identification_job()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return DATA


@pytest.fixture(scope="session")
def paper_results() -> dict[tuple[str, str], ClosedLoopResult]:
    """The four runs of the paper study (experiment, controller) -> result, as `make figures` runs them."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return {(e, c): run_closed_loop(experiment_config(e, c)) for e, c in RUNS}
