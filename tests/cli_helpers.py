"""Running the CLI in a subprocess and checking its bad-input contract, shared by the CLI tests."""

from __future__ import annotations

import subprocess
import sys


def study(*args: str) -> subprocess.CompletedProcess[str]:
    """``python -m study ARGS`` with captured output."""
    return subprocess.run([sys.executable, "-m", "study", *args], capture_output=True, text=True)


def assert_bad_input(result: subprocess.CompletedProcess[str], field: str) -> None:
    """Exit status 2, one line on stderr naming ``field``, no traceback."""
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in result.stderr, result.stderr
