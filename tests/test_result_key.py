"""The result key (configuration + code version) changes when anything a run executes changes:
every file of the ``study`` package, the identified model the run reads (and no other run's), and
the versions of the numerical packages; and a run executes no file of the repository outside
``study``."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import study
from study.common import provenance
from study.sim.results import code_version

STUDY = Path(study.__file__).resolve().parent
ROOT = STUDY.parent


@pytest.fixture(scope="module")
def copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    dst = tmp_path_factory.mktemp("key") / "study"
    shutil.copytree(STUDY, dst, ignore=shutil.ignore_patterns("__pycache__"))
    return dst


def test_code_version_hashes_the_whole_package(copy: Path) -> None:
    assert code_version() == code_version(copy)  # by relative path and content, not location


@pytest.mark.slow
def test_any_changed_file_changes_the_code_version(copy: Path) -> None:
    base = code_version(copy)
    files = sorted(p for p in copy.rglob("*") if p.is_file())
    assert {"control/native.py", "sim/loop.py", "data/paper_meals.csv"} <= {
        str(p.relative_to(copy)) for p in files
    }
    unchanged, models = [], []
    for path in files:
        original = path.read_bytes()
        path.write_bytes(original + b"\n")
        try:
            if code_version(copy) == base:
                unchanged.append(str(path.relative_to(copy)))
        finally:
            path.write_bytes(original)
        if path.parent == copy / "data" / "models":
            models.append(str(path.relative_to(copy)))
    # the identified models are keyed per run instead (test_a_changed_model_changes_the_keys_...)
    assert len(models) == 30 and sorted(unchanged) == sorted(models)
    assert code_version(copy) == base
    (copy / "common" / "new_module.py").write_text("X = 1\n")  # a new file counts too
    try:
        assert code_version(copy) != base
    finally:
        (copy / "common" / "new_module.py").unlink()


def test_a_package_version_changes_the_code_version(monkeypatch: pytest.MonkeyPatch, copy: Path) -> None:
    base = code_version(copy)
    real = provenance._dist_info_versions()
    monkeypatch.setattr(provenance, "_dist_info_versions", lambda wanted=(): {**real, "clarabel": "99.0"})
    provenance._package_versions.cache_clear()  # the versions are read once per process
    try:
        assert code_version(copy) != base
    finally:
        provenance._package_versions.cache_clear()


_PROBE = """
import json, sys, warnings
from study.sim.loop import ClosedLoopConfig, run_closed_loop
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    for path, solver in (("cvxpy", "CLARABEL"), ("native", "PROXQP")):
        run_closed_loop(ClosedLoopConfig(days=1, scenario="random").with_cftoc(path=path, solver=solver))
print(json.dumps(sorted({m.__file__ for m in list(sys.modules.values()) if getattr(m, "__file__", None)})))
"""


@pytest.mark.slow
def test_a_run_executes_nothing_of_the_repository_outside_study() -> None:
    out = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, check=True,
                         cwd=ROOT, timeout=600)  # fmt: skip
    files = [Path(f).resolve() for f in json.loads(out.stdout)]
    prefixes = {Path(p).resolve() for p in sysconfig.get_paths().values()} | {Path(sys.base_prefix).resolve()}
    outside = [
        f for f in files
        if f.is_relative_to(ROOT) and not f.is_relative_to(STUDY) and not any(f.is_relative_to(p) for p in prefixes)
    ]  # fmt: skip
    assert not outside, outside
    assert any(f.is_relative_to(STUDY / "control") for f in files)  # the probe did run the controller


def test_package_versions_are_those_importlib_metadata_reads(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The versions in every key and record are read from the installs' metadata folders in
    sys.path's order; they are what importlib.metadata reads from the same installs (an egg-info
    of the checkout first on sys.path included), and a name held twice by one folder is left to it."""
    from importlib import metadata

    versions = provenance.package_versions()
    assert versions.pop("python") == sys.version.split()[0]
    assert versions == {p: metadata.version(p) for p in provenance.PACKAGES}
    for where, folder, version in (("a", "Some_Pkg-9.9.9.dist-info", "9.9.9"), ("b", "Some_Pkg-1.0.dist-info", "1.0"),
                                   ("b", "other-2.0.dist-info", "2.0"), ("c", "other.egg-info", "2.1"),
                                   ("d", "twice-1.0.dist-info", "1.0"), ("d", "twice-1.1.dist-info", "1.1")):  # fmt: skip
        (tmp_path / where / folder).mkdir(parents=True)
        meta = "PKG-INFO" if folder.endswith("egg-info") else "METADATA"
        (tmp_path / where / folder / meta).write_text(
            f"Metadata-Version: 2.1\nName: x\nVersion: {version}\n\nbody\n"
        )
    path = [str(tmp_path / w) for w in ("c", "a", "missing", "b", "d")]
    monkeypatch.setattr(sys, "path", path)
    got = provenance._dist_info_versions(["some-pkg", "other", "twice"])
    assert got == {"some-pkg": "9.9.9", "other": "2.1", "twice": None}
    import importlib

    importlib.invalidate_caches()
    assert provenance._dist_info_versions(["some-pkg", "other", "twice"]) == {
        n: metadata.version(n) if n != "twice" else None for n in ("some-pkg", "other", "twice")
    }


def test_an_oref_runs_key_names_the_oref0_and_node_that_run_it(monkeypatch: pytest.MonkeyPatch) -> None:
    from study.control.oref0 import bridge
    from study.sim.loop import ClosedLoopConfig
    from study.sim.results import result_key

    oref, mpc = ClosedLoopConfig(controller="oref1"), ClosedLoopConfig(controller="mpc")
    before = result_key(oref, code="c"), result_key(mpc, code="c")
    monkeypatch.setattr(bridge, "runtime_versions", lambda: {"oref0": "0.7.2", "node": "24.19.0"})
    assert result_key(oref, code="c") != before[0]
    assert result_key(mpc, code="c") == before[1]


def test_a_changed_model_changes_the_keys_of_the_runs_that_read_it_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A re-identified model changes the key of every run that reads that part of that patient's
    record (the linear model: the MPC and GP-MPC on ``identified``; the nonlinear variant: those on
    ``identified-nonlinear``), and of no other run: not another patient's, not the baselines', not
    the printed model's; the record's provenance, timings and scores change no key."""
    from study.control import models
    from study.control.mpc import ControllerConfig
    from study.sim import results
    from study.sim.loop import ClosedLoopConfig

    base = ClosedLoopConfig(patient="adult#001", controller="gp-mpc")

    def on(model: Any) -> ClosedLoopConfig:
        settings: ControllerConfig = dataclasses.replace(base.controller_settings, model=model)
        return dataclasses.replace(base, controller_settings=settings)

    for name in ("adult#001", "adult#002"):
        shutil.copy(models.model_path(name), tmp_path / f"{name}.json")
    monkeypatch.setattr(results, "model_path", lambda name: models.model_path(name, tmp_path))
    configs = [
        base,
        ClosedLoopConfig(patient="adult#001", controller="mpc"),
        on("identified-nonlinear"),
        ClosedLoopConfig(patient="adult#002", controller="gp-mpc"),
        on("paper"),
        ClosedLoopConfig(patient="adult#001", controller="basal-bolus"),
        ClosedLoopConfig(patient="adult#001", controller="oref0"),
    ]

    def changed(edit: Any) -> list[bool]:
        before = [results.result_key(c, code="c") for c in configs]
        record = json.loads((tmp_path / "adult#001.json").read_text())
        edit(record)
        (tmp_path / "adult#001.json").write_text(json.dumps(record))
        return [
            b != a for b, a in zip(before, [results.result_key(c, code="c") for c in configs], strict=True)
        ]

    def bookkeeping(r: dict[str, Any]) -> None:
        r["provenance"]["git_commit"], r["fit"]["seconds"] = "0" * 40, 1.0
        r["nonlinear"]["fit"]["seconds"] = 2.0
        r["scores"] = {}

    def linear(r: dict[str, Any]) -> None:
        b = r["b"]
        b[max(range(len(b)), key=lambda k: abs(b[k]))] *= 1.01  # an entry that is not 0

    def nonlinear(r: dict[str, Any]) -> None:
        r["nonlinear"]["gamma"] *= 1.01

    assert changed(bookkeeping) == [False] * 7
    assert changed(linear) == [True, True] + [False] * 5
    assert changed(nonlinear) == [False, False, True] + [False] * 4
    (tmp_path / "adult#001.json").unlink()
    assert results.model_digest(base) == "absent"  # the run will refuse; its key is still made


@pytest.mark.parametrize("kind", ["identified", "identified-nonlinear"])
def test_the_loader_reads_nothing_of_a_record_but_its_stored_fields(kind: Any, tmp_path: Path) -> None:
    """A record cut down to ``stored_fields`` loads as the same model as the whole record: what the
    key holds of a record is all the run reads of it."""
    from study.control import models
    from study.patient.patients import load_patient

    p = load_patient("adult#001")
    record = json.loads(models.model_path("adult#001").read_text())
    (tmp_path / "adult#001.json").write_text(json.dumps(models.stored_fields(kind, record)))
    whole = models.controller_model(kind, "adult#001", p.Vg, p.BW)
    cut = models.controller_model(kind, "adult#001", p.Vg, p.BW, models_dir=tmp_path)
    np.testing.assert_array_equal(cut.a, whole.a)
    np.testing.assert_array_equal(cut.b, whole.b)
    assert (cut.nonlinear is None) == (whole.nonlinear is None) == (kind == "identified")
    if whole.nonlinear is not None and cut.nonlinear is not None:
        for field in dataclasses.fields(whole.nonlinear):
            np.testing.assert_array_equal(
                getattr(cut.nonlinear, field.name), getattr(whole.nonlinear, field.name)
            )
