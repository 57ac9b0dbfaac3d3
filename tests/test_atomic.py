"""An interrupted write leaves no half file: a process writing a large CSV through
study.common.atomic is SIGKILLed mid-write; the target is then absent, or still the old complete
file, never a prefix of the new one."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

_WRITER = """
import sys
import numpy as np, pandas as pd
from study.common.atomic import write_csv
rng = np.random.default_rng(0)
frame = pd.DataFrame(rng.normal(size=(3_000_000, 4)), columns=list("abcd"))
print("ready", flush=True)
write_csv(frame, sys.argv[1])
print("done", flush=True)
"""


def _kill_mid_write(target: Path) -> None:
    """Start the writer, wait until some file of the target's folder (its temporary file, or the
    target itself were the write not atomic) has grown past 1 MB, SIGKILL it."""
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(target)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if any(p.stat().st_size > 1_000_000 for p in target.parent.iterdir()):
                break
            assert proc.poll() is None, "the writer finished before it could be interrupted"
            time.sleep(0.01)
        else:
            pytest.fail("the writer's output never grew")
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL


def test_killed_first_write_leaves_no_target(tmp_path: Path) -> None:
    target = tmp_path / "big.csv"
    _kill_mid_write(target)
    assert not target.exists()


def test_killed_rewrite_leaves_the_old_complete_file(tmp_path: Path) -> None:
    target = tmp_path / "big.csv"
    old = pd.DataFrame({"a": [1.0, 2.0], "b": [3.0, 4.0]})
    old.to_csv(target, index=False)
    before = target.read_bytes()
    _kill_mid_write(target)
    assert target.read_bytes() == before
    pd.testing.assert_frame_equal(pd.read_csv(target), old)
