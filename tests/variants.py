"""Run the numerically sensitive tests (marker ``portable``) as another machine would compute them.

Another x86-64 machine differs from this one in the floating point of numpy's SIMD paths (AVX-512
or not), OpenBLAS's kernel (chosen by CPU), the BLAS thread count, PIQP's build (AVX-512 or AVX2)
and the Python version. Each variant below changes one of them (``other-cpu`` all at once), runs
``pytest -m portable`` in a fresh process, and records what the tests measured against their golden
values (``conftest.DriftLog``). The report is a table: variant, the floating-point environment the
tests saw, tests run and failed, and per kind of golden value the worst drift as a share of its
tolerance (1.0 = at the tolerance).

Usage: ``python tests/variants.py [--variants NAME ...] [--out build/portable] [-- PYTEST ARGS]``;
``make test-portable`` runs every variant and every Python the project allows that the machine
has; ``make test`` runs ``avx2-cpu`` beside the whole suite. Exit status 1 if any variant fails a test.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: numpy 2's names of the dispatched targets above AVX2 (absent ones are ignored by numpy)
NO_AVX512 = "X86_V4 AVX512_ICL AVX512_SPR"


@dataclass(frozen=True)
class Variant:
    """A floating-point environment: its name, what it imitates, and the environment it sets."""

    name: str
    imitates: str
    env: dict[str, str] = field(default_factory=dict)
    python: str | None = None  # another interpreter (a venv of its own), None: this one


VARIANTS = {
    v.name: v
    for v in (
        Variant("default", "this machine as it is (one BLAS thread, as make test runs)"),
        Variant("blas-2-threads", "a BLAS that splits its work over two threads",
                {"OMP_NUM_THREADS": "2", "OPENBLAS_NUM_THREADS": "2"}),
        Variant("no-avx512", "a CPU without AVX-512 for numpy's own loops", {"NPY_DISABLE_CPU_FEATURES": NO_AVX512}),
        Variant("openblas-haswell", "an AVX2 CPU's OpenBLAS kernels", {"OPENBLAS_CORETYPE": "Haswell"}),
        Variant("piqp-avx2", "PIQP's AVX2 build (a CPU without AVX-512)", {"STUDY_PIQP_ISA": "avx2"}),
        Variant("avx2-cpu", "an AVX2 CPU (numpy, OpenBLAS and PIQP without AVX-512), one BLAS thread", {
            "NPY_DISABLE_CPU_FEATURES": NO_AVX512, "OPENBLAS_CORETYPE": "Haswell", "STUDY_PIQP_ISA": "avx2"}),
        Variant("other-cpu", "all four at once: an AVX2 machine with a two-threaded BLAS", {
            "OMP_NUM_THREADS": "2", "OPENBLAS_NUM_THREADS": "2", "NPY_DISABLE_CPU_FEATURES": NO_AVX512,
            "OPENBLAS_CORETYPE": "Haswell", "STUDY_PIQP_ISA": "avx2"}),
    )
}  # fmt: skip


def python_variant(version: str) -> Variant:
    """The default environment on Python ``version`` (its own venv, ``.venv-py<version>``)."""
    return Variant(f"python-{version}", f"Python {version} (its own venv from the same lock)", python=version)


def find_python(version: str) -> str | None:
    """An interpreter of ``version`` that runs: ``pythonX.Y`` on PATH, else pyenv's installed
    versions (pyenv's shim on PATH fails unless that version is selected)."""
    candidates = [shutil.which(f"python{version}")]
    candidates += sorted(str(p) for p in Path.home().glob(f".pyenv/versions/{version}.*/bin/python{version}"))
    for c in candidates:
        if c and subprocess.run([c, "-c", "pass"], capture_output=True).returncode == 0:
            return c
    return None


def interpreter(variant: Variant) -> str:
    """The Python of ``variant``: this one, or a venv of the locked packages for another version,
    made (once) by the project's uv; raises ``RuntimeError`` if that Python is not on the machine."""
    if variant.python is None:
        return sys.executable
    venv = ROOT / f".venv-py{variant.python}"
    exe = venv / "bin" / "python"
    if not exe.exists():
        found = find_python(variant.python)
        if found is None:
            raise RuntimeError(f"python{variant.python} is not on this machine")
        uv = ROOT / ".tools" / "uv" / "bin" / "uv"
        env = {
            **os.environ,
            "UV_PROJECT_ENVIRONMENT": str(venv),
            "UV_PYTHON": found,
            "UV_COMPILE_BYTECODE": "1",
        }
        subprocess.run(
            [str(uv), "sync", "--frozen", "--extra", "dev", "--quiet"], cwd=ROOT, env=env, check=True
        )
    return str(exe)


@dataclass(frozen=True, kw_only=True)
class Outcome:
    """One variant's run: tests run, failed and skipped, wall time, environment and drifts."""

    variant: Variant
    tests: int
    failed: int
    skipped: int
    wall_s: float
    environment: dict[str, object]
    drifts: list[dict[str, object]]
    error: str = ""


def _not_run(variant: Variant, wall_s: float, error: str) -> Outcome:
    """The outcome of a variant whose tests did not run (or left no report), and why."""
    return Outcome(variant=variant, tests=0, failed=0, skipped=0, wall_s=wall_s, environment={}, drifts=[],
                   error=error)  # fmt: skip


def run_variant(variant: Variant, out: Path, pytest_args: list[str]) -> Outcome:
    """``pytest -m portable`` under ``variant`` in a fresh process (``out`` holds its files)."""
    base = out / variant.name
    base.mkdir(parents=True, exist_ok=True)
    junit, drifts = base / "junit.xml", base / "drifts.csv"
    for f in (junit, drifts, drifts.with_suffix(".env.json")):
        f.unlink(missing_ok=True)
    try:
        exe = interpreter(variant)
    except (RuntimeError, subprocess.CalledProcessError) as exc:
        return _not_run(variant, 0.0, f"not run: {exc}")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", **variant.env,
           "STUDY_DRIFT_FILE": str(drifts)}  # fmt: skip
    for key in ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE", "STUDY_PIQP_ISA"):
        if key not in variant.env:
            env.pop(key, None)
    cmd = [
        exe,
        "-m",
        "pytest",
        "-m",
        "portable",
        "-q",
        "-p",
        "no:cacheprovider",
        f"--junitxml={junit}",
        *pytest_args,
    ]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    (base / "pytest.log").write_text(proc.stdout + proc.stderr)
    (base / "wall_s.txt").write_text(f"{wall:.1f}\n")
    if not junit.exists():
        return _not_run(variant, wall, f"pytest exited {proc.returncode} without a report")
    return load_outcome(variant, base, wall)


def load_outcome(variant: Variant, base: Path, wall: float | None = None) -> Outcome:
    """The outcome of ``variant`` from the files its run left in ``base`` (junit report, drifts,
    environment, wall time), so that variants run by separate processes make one report."""
    junit, drifts = base / "junit.xml", base / "drifts.csv"
    if wall is None:
        wall_file = base / "wall_s.txt"
        wall = float(wall_file.read_text()) if wall_file.exists() else 0.0
    if not junit.exists():
        return _not_run(variant, wall, "not run")
    suite = ET.parse(junit).getroot()
    suite = suite if suite.tag == "testsuite" else suite[0]
    count = {k: int(suite.get(k, "0")) for k in ("tests", "failures", "errors", "skipped")}
    env_file = drifts.with_suffix(".env.json")
    environment = json.loads(env_file.read_text()) if env_file.exists() else {}
    rows = _read_drifts(drifts)
    return Outcome(variant=variant, tests=count["tests"], failed=count["failures"] + count["errors"],
                   skipped=count["skipped"], wall_s=wall, environment=environment, drifts=rows)  # fmt: skip


def _read_drifts(path: Path) -> list[dict[str, object]]:
    import csv

    if not path.exists():
        return []
    with path.open() as fh:
        return list(csv.DictReader(fh))


def worst_drifts(rows: list[dict[str, object]]) -> dict[str, tuple[float, str]]:
    """Per group: the largest ``|value - golden| / tolerance`` and the quantity it belongs to."""
    out: dict[str, tuple[float, str]] = {}
    for r in rows:
        share = abs(float(str(r["value"])) - float(str(r["golden"]))) / float(str(r["tolerance"]))
        group = str(r["group"])
        if group not in out or share > out[group][0]:
            out[group] = (share, str(r["quantity"]))
    return out


def report(outcomes: list[Outcome]) -> str:
    """The Markdown table of every variant's outcome and worst drifts."""
    groups = sorted({g for o in outcomes for g in worst_drifts(o.drifts)})
    lines = [
        "# The portable tests under other machines' floating point",
        "",
        "Each variant reruns `pytest -m portable` (identification, golden metrics, solver agreement, the",
        "reference checks) in a fresh process. Drift: the worst |value - golden| / tolerance of each kind of",
        "golden value (1.0 = at the tolerance), with the quantity it belongs to.",
        "",
        "| variant | imitates | environment seen | tests | failed | wall s | " + " | ".join(groups) + " |",
        "|---|---|---|---|---|---|" + "---|" * len(groups),
    ]
    for o in outcomes:
        env = o.environment
        seen = (
            f"Python {env.get('python')}, numpy SIMD {'+'.join(map(str, env.get('numpy_simd', [])))}, "
            f"BLAS {'; '.join(map(str, env.get('blas', [])))}, PIQP {env.get('piqp_build')}"
            if env
            else o.error
        )
        worst = worst_drifts(o.drifts)
        cells = [f"{worst[g][0]:.2f} ({worst[g][1]})" if g in worst else "-" for g in groups]
        lines.append(
            f"| {o.variant.name} | {o.variant.imitates} | {seen} | {o.tests} | {o.failed} | {o.wall_s:.0f} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run the chosen variants, write ``OUT/REPORT.md``, print it; 1 if any variant failed."""
    words = list(sys.argv[1:] if argv is None else argv)
    pytest_args = words[words.index("--") + 1 :] if "--" in words else []
    words = words[: words.index("--")] if "--" in words else words
    ap = argparse.ArgumentParser(prog="python tests/variants.py", description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), metavar="NAME",
                    help=f"variants to run: {', '.join(VARIANTS)}")  # fmt: skip
    ap.add_argument("--pythons", nargs="*", default=[], metavar="X.Y",
                    help="other Python versions to run the default environment on (each in its own venv)")  # fmt: skip
    ap.add_argument("--out", type=Path, default=ROOT / "build" / "portable", metavar="FOLDER")
    ap.add_argument("--collect", action="store_true",
                    help="run nothing: the report of the variants' files already in --out")  # fmt: skip
    args = ap.parse_args(words)
    unknown = sorted(set(args.variants) - set(VARIANTS))
    if unknown:
        ap.error(f"argument --variants: {', '.join(unknown)}: allowed are {', '.join(VARIANTS)}")
    chosen = [VARIANTS[n] for n in args.variants] + [python_variant(v) for v in args.pythons]
    outcomes = []
    for variant in chosen:
        if args.collect:
            outcomes.append(load_outcome(variant, args.out / variant.name))
            continue
        print(f"variant {variant.name}: {variant.imitates} ...", file=sys.stderr, flush=True)
        outcomes.append(run_variant(variant, args.out, pytest_args))
        o = outcomes[-1]
        print(
            f"  {o.tests} tests, {o.failed} failed, {o.wall_s:.0f} s {o.error}", file=sys.stderr, flush=True
        )
    text = report(outcomes)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "REPORT.md").write_text(text)
    print(text, end="")
    # pytest's own closing line would name one variant only: this one counts them all
    passed = sum(o.tests - o.failed - o.skipped for o in outcomes)
    print(f"portable: {passed} passed, {sum(o.failed for o in outcomes)} failed")
    return 1 if any(o.failed or (o.error and o.variant.python is None) for o in outcomes) else 0


if __name__ == "__main__":
    sys.exit(main())
