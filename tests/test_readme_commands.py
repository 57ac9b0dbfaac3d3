"""Every fenced block of README.md and of the documentation pages (docs/*.md) is run (or checked),
so that neither can drift from the code.

Each block runs in a temporary folder that mirrors the checkout (symlinks to its files, but no
``build/``, ``results/`` or ``runs/``), so that whatever the commands write lands there. Shell
blocks (``sh``): ``.venv/bin/study`` commands run as written, closed loops shortened with
``--days 1`` and sweeps with ``--dry-run``; ``make TARGET`` is checked with ``make -n TARGET`` (the
rule exists and names its commands) and ``--help`` of every script of ours the rule calls; a
command ending in ``> FILE`` has its standard output written to that file, as a shell does.
``python`` blocks are executed; ``toml`` blocks are parsed as sweep files; ``text`` blocks are
output, not run; the pages' MyST directives (``{toctree}``, ``{include}``) are not code.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
#: the pages whose blocks are run: the README and the site's Markdown pages (columns.md is generated)
PAGES = [README, *sorted(p for p in (ROOT / "docs").glob("*.md") if p.name != "columns.md")]
LANGUAGES = {"sh", "python", "toml", "text"}
#: what the mirror leaves out: outputs of earlier runs, and git's own files
NOT_MIRRORED = {"build", "results", "runs", ".git", "run.csv", ".pytest_cache", ".mypy_cache", ".ruff_cache"}
OUR_PACKAGES = ("study", "solvers_bench", "paper_figures")


def readme_blocks(page: Path = README) -> list[tuple[str, str, int]]:
    """``(language, text, line number)`` of every fenced block of a page (README.md by default),
    except MyST directives."""
    blocks: list[tuple[str, str, int]] = []
    lines = page.read_text().splitlines()
    i = 0
    while i < len(lines):
        m = re.match(r"```(\S*)", lines[i])
        if m:
            end = next(j for j in range(i + 1, len(lines)) if lines[j].startswith("```"))
            if not m.group(1).startswith("{"):
                blocks.append((m.group(1), "\n".join(lines[i + 1 : end]) + "\n", i + 1))
            i = end
        i += 1
    return blocks


def commands(block: str) -> list[str]:
    """The block's commands: continuation lines joined, blank lines dropped."""
    joined = re.sub(r"\\\n\s*", " ", block)
    return [line.strip() for line in joined.splitlines() if line.strip() and not line.startswith("#")]


def split(command: str) -> list[str]:
    """The arguments of a shell command; a comment starts at a word beginning with ``#`` (as in
    bash, so ``adult#001`` is one word)."""
    return shlex.split(re.sub(r"(^|\s)#.*$", "", command))


def short_form(command: str) -> list[str]:
    """The command as the test runs it (see module docstring), as an argument list."""
    argv = split(command)
    if argv[:2] == [".venv/bin/study", "run"] and "--days" not in argv:
        argv += ["--days", "1"]
    if argv[:2] == [".venv/bin/study", "sweep"]:
        argv += ["--dry-run"]
    if argv[0] == "make":
        argv = ["make", "-n", *argv[1:]]
    return argv


def mirror(tmp_path: Path) -> Path:
    """A folder with a symlink to every top-level entry of the checkout except outputs."""
    work = tmp_path / "checkout"
    work.mkdir()
    for entry in ROOT.iterdir():
        if entry.name not in NOT_MIRRORED:
            (work / entry.name).symlink_to(entry)
    return work


def _run(argv: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        argv, cwd=cwd, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL
    )


def script_help_checks(make_output: str) -> list[list[str]]:
    """``--help`` commands for every script of ours a ``make -n`` output runs (``python -m MOD``),
    if it takes options (uses argparse); ``python -m study SUB`` gives ``study SUB --help``."""
    checks: list[list[str]] = []
    for line in make_output.splitlines():
        m = re.match(r"\.venv/bin/python -m (\S+)(.*)", line.strip())
        if not m or not m.group(1).startswith(OUR_PACKAGES):
            continue
        module, rest = m.group(1), m.group(2).split()
        if module == "study":
            checks.append([".venv/bin/python", "-m", "study", rest[0], "--help"])
            continue
        source = ROOT / (module.replace(".", "/") + ".py")
        if not source.is_file():  # a package run as a script (python -m study.identification)
            package = ROOT / module.replace(".", "/")
            source = (
                package / "__main__.py" if (package / "__main__.py").is_file() else package / "__init__.py"
            )
        if "argparse" in source.read_text():
            checks.append([".venv/bin/python", "-m", module, "--help"])
    return checks


#: ``(language, text, "page:line")`` of every block of every page
BLOCKS = [(lang, text, f"{page.name}:{line}") for page in PAGES for lang, text, line in readme_blocks(page)]
SH_BLOCKS = [(text, where) for lang, text, where in BLOCKS if lang == "sh"]
PY_BLOCKS = [(text, where) for lang, text, where in BLOCKS if lang == "python"]
TOML_BLOCKS = [(text, where) for lang, text, where in BLOCKS if lang == "toml"]


def _slow(text: str) -> bool:
    """Closed loops and sweeps, and ``make`` blocks (each script's ``--help`` imports the package)."""
    words = ("study run", "study sweep", "run_closed_loop", "run_sweep")
    return any(w in text for w in words) or any(split(c)[0] == "make" for c in commands(text))


def _params(blocks: list[tuple[str, str]]) -> list[object]:
    return [
        pytest.param(text, id=where, marks=[pytest.mark.slow] if _slow(text) else [])
        for text, where in blocks
    ]


def test_every_block_says_its_language() -> None:
    langs = {(lang, where) for lang, _, where in BLOCKS}
    assert all(lang in LANGUAGES for lang, _ in langs), sorted(langs)
    assert len(SH_BLOCKS) >= 4 and PY_BLOCKS and TOML_BLOCKS


def test_commands_call_study_from_the_venv() -> None:
    """``study`` is not on the PATH after set-up: every command names ``.venv/bin/study``."""
    for text, line in SH_BLOCKS:
        for command in commands(text):
            assert split(command)[0] in (".venv/bin/study", "make"), (line, command)


@pytest.mark.parametrize("block", _params(SH_BLOCKS))
def test_shell_block_runs(block: str, tmp_path: Path) -> None:
    work = mirror(tmp_path)
    failures: list[str] = []
    helped_already: set[str] = set()
    for command in commands(block):
        into = None
        if " > " in command:
            command, target = command.rsplit(" > ", 1)
            into = work / target.strip()
        argv = short_form(command)
        result = _run(argv, work)
        if into is not None and result.returncode == 0:
            into.write_text(result.stdout)
        if result.returncode != 0:
            failures.append(f"{shlex.join(argv)} -> {result.returncode}: {result.stderr.strip()[-500:]}")
            continue
        if argv[0] == "make":
            for check in script_help_checks(result.stdout):
                if shlex.join(check) in helped_already:
                    continue
                helped_already.add(shlex.join(check))
                helped = _run(check, work, timeout=120)
                if helped.returncode != 0 or "usage" not in helped.stdout:
                    failures.append(
                        f"{shlex.join(check)} -> {helped.returncode}: {helped.stderr.strip()[-300:]}"
                    )
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("block", _params(PY_BLOCKS))
def test_python_block_runs(block: str, tmp_path: Path) -> None:
    work = mirror(tmp_path)
    result = _run([sys.executable, "-c", block], work)
    assert result.returncode == 0, result.stderr[-2000:]


@pytest.mark.parametrize("block", _params(TOML_BLOCKS))
def test_toml_block_is_a_valid_sweep(block: str) -> None:
    from study.experiments.sweep import parse_sweep

    assert parse_sweep(block).configs


def test_make_check_lock_message_is_the_readme_one() -> None:
    text = next(t for lang, t, _ in readme_blocks() if lang == "text" and "uv.lock" in t).strip()
    assert text in (ROOT / "Makefile").read_text().replace("LOCK_STALE := ", "")


@pytest.mark.slow
def test_changed_bound_without_make_lock_fails_with_one_line(tmp_path: Path) -> None:
    """A dependency bound changed in pyproject.toml without ``make lock``: ``make check-lock``
    (the first step of ``make test``, so of CI) fails with the one line, and writes no lock."""
    work = mirror(tmp_path)
    for name in ("pyproject.toml", "uv.lock"):
        (work / name).unlink()
        (work / name).write_text((ROOT / name).read_text())
    pyproject = (work / "pyproject.toml").read_text()
    assert '"numpy>=1.26"' in pyproject
    (work / "pyproject.toml").write_text(pyproject.replace('"numpy>=1.26"', '"numpy>=2.0"'))
    result = _run(["make", "-s", "check-lock"], work)
    assert result.returncode != 0
    lines = [ln for ln in result.stderr.splitlines() if not ln.startswith("make")]
    assert lines == ["error: uv.lock does not match pyproject.toml; run 'make lock' and commit uv.lock"]
    assert (work / "uv.lock").read_text() == (ROOT / "uv.lock").read_text()
    (work / "pyproject.toml").write_text(pyproject)
    assert _run(["make", "-s", "check-lock"], work).returncode == 0


def test_the_readmes_links_resolve() -> None:
    """Every relative link of README.md names a file of the checkout (outputs under build/ are made
    by the make targets, so only their folder's writer is checked: it is named in the Makefile)."""
    makefile = (ROOT / "Makefile").read_text()
    links = re.findall(r"\]\(([^)#\s]+)\)", README.read_text())
    assert links
    for link in links:
        if "://" in link:
            continue
        if link.startswith("build/"):
            assert str(Path(link).parent) in makefile, link
        else:
            assert (ROOT / link).exists(), link
