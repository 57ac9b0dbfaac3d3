"""Running the CLI in a subprocess and checking its bad-input contract, shared by the CLI tests."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Sequence


def study(args: Sequence[str]) -> subprocess.CompletedProcess[str]:
    """``python -m study ARGS`` with captured output (``args`` a list, as for ``subprocess.run``)."""
    return subprocess.run([sys.executable, "-m", "study", *args], capture_output=True, text=True)


def assert_bad_input(result: subprocess.CompletedProcess[str], field: str) -> None:
    """Exit status 2, one line on stderr naming ``field``, no traceback."""
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in result.stderr, result.stderr


def study_here(args: Sequence[str]) -> subprocess.CompletedProcess[str]:
    """``study ARGS`` in this process (``study.cli.main.main``), as :func:`study` returns it: for the
    bad-input checks, which then cost milliseconds instead of an interpreter's start. An exception
    the CLI does not turn into its one-line error propagates, so a would-be traceback fails the test."""
    import contextlib
    import io

    from study.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as exc:  # argparse's usage errors
            code = exc.code if isinstance(exc.code, int) else 1
    return subprocess.CompletedProcess(["study", *args], code, out.getvalue(), err.getvalue())
