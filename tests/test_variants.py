"""The portable-variant driver (tests/variants.py): its drift table and its refusal of unknown
variants. Its runs themselves are `make test` (the other-cpu variant) and `make test-portable`."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from variants import VARIANTS, Outcome, report, worst_drifts

ROOT = Path(__file__).parents[1]


def test_worst_drift_is_the_largest_share_of_the_tolerance_per_group() -> None:
    rows = [
        {"group": "g", "quantity": "a", "value": "1.0", "golden": "0.0", "tolerance": "4.0"},
        {"group": "g", "quantity": "b", "value": "-3.0", "golden": "0.0", "tolerance": "4.0"},
        {"group": "h", "quantity": "c", "value": "2.0", "golden": "2.5", "tolerance": "0.5"},
    ]
    assert worst_drifts(rows) == {"g": (0.75, "b"), "h": (1.0, "c")}
    outcome = Outcome(variant=VARIANTS["default"], tests=3, failed=0, skipped=0, wall_s=1.0,
                      environment={"python": "3.11"}, drifts=rows)  # fmt: skip
    text = report([outcome])
    assert "| default |" in text and "0.75 (b)" in text and "1.00 (c)" in text


def test_every_variant_changes_the_floating_point_environment_or_is_the_default() -> None:
    assert all(v.env for name, v in VARIANTS.items() if name != "default")
    assert set(VARIANTS["other-cpu"].env) == {k for v in VARIANTS.values() for k in v.env}


def test_an_unknown_variant_is_refused() -> None:
    out = subprocess.run([sys.executable, "tests/variants.py", "--variants", "nope"], cwd=ROOT,
                         capture_output=True, text=True)  # fmt: skip
    assert out.returncode == 2 and "nope" in out.stderr and "Traceback" not in out.stderr
