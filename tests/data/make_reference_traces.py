"""Regenerate ``tests/data/simglucose_reference.csv`` from simglucose 0.2.11 itself.

simglucose is not a dependency of the suite: this script builds a throwaway virtual environment,
installs simglucose 0.2.11 there with ``--no-deps`` (its declared dependencies pin gym 0.9.4, which is
neither needed nor installable here) plus NumPy, SciPy, pandas and a setuptools old enough to ship
``pkg_resources``, and loads ``simglucose/patient/t1dpatient.py`` without running the package
``__init__`` (which imports gym). It then steps ``T1DPatient`` minute by minute, exactly as
simglucose's own simulator does, for one adolescent, one adult and one child over 24 h with three
meals and their carbohydrate-ratio boluses, and writes BG and sensor glucose per minute.

Usage: ``python tests/data/make_reference_traces.py`` (needs the package registry; ~1 min).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import venv
from pathlib import Path

OUT = Path(__file__).with_name("simglucose_reference.csv")

PATIENTS = ("adolescent#001", "adult#001", "child#001")
#: (minute, grams) of the three meals; the bolus G / CR is given at the meal's first minute.
MEALS = ((420, 50.0), (720, 70.0), (1080, 60.0))
#: an extra correction bolus (minute, units) to exercise the insulin route alone.
CORRECTION = (900, 1.0)
MINUTES = 1440

RUNNER = r"""
import csv, importlib.util, sys, types
from pathlib import Path
import simglucose_locate
root = simglucose_locate.ROOT
pkg = types.ModuleType("simglucose"); pkg.__path__ = [str(root)]; pkg.__file__ = str(root / "__init__.py")
sys.modules["simglucose"] = pkg
sub = types.ModuleType("simglucose.patient"); sub.__path__ = [str(root / "patient")]
sub.__file__ = str(root / "patient" / "__init__.py")
sys.modules["simglucose.patient"] = sub
spec = importlib.util.spec_from_file_location(
    "simglucose.patient.t1dpatient", root / "patient" / "t1dpatient.py")
mod = importlib.util.module_from_spec(spec); sys.modules[spec.name] = mod; spec.loader.exec_module(mod)
import pandas as pd
quest = pd.read_csv(root / "params" / "Quest.csv")
patients, meals, correction, minutes, out = eval(sys.argv[1])
with open(out, "w", newline="") as fh:
    w = csv.writer(fh)
    w.writerow(["patient", "minute", "cho_g", "insulin_u_per_min", "bg", "sensor_glucose"])
    for name in patients:
        p = mod.T1DPatient.withName(name)
        cr = float(quest.loc[quest.Name == name, "CR"].iloc[0])
        basal = p._params.u2ss * p._params.BW / 6000
        meal_at = dict(meals)
        for minute in range(minutes + 1):
            bg = p.state[3] / p._params.Vg
            gs = p.observation.Gsub
            cho = meal_at.get(minute, 0.0)
            ins = basal + (cho / cr if cho else 0.0) + (correction[1] if minute == correction[0] else 0.0)
            w.writerow([name, minute, cho, repr(ins), repr(bg), repr(gs)])
            if minute < minutes:
                p.step(mod.Action(CHO=cho, insulin=ins))
"""


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        env_dir = Path(tmp) / "venv"
        venv.create(env_dir, with_pip=True)
        py = env_dir / "bin" / "python"
        pip = [str(py), "-m", "pip", "install", "-q"]
        subprocess.run([*pip, "numpy<2", "scipy", "pandas<2.2", "setuptools<70"], check=True)
        subprocess.run([*pip, "--no-deps", "simglucose==0.2.11"], check=True)
        site = subprocess.run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
        (Path(tmp) / "simglucose_locate.py").write_text(
            f"from pathlib import Path\nROOT = Path({str(Path(site) / 'simglucose')!r})\n"
        )
        args = repr((PATIENTS, MEALS, CORRECTION, MINUTES, str(OUT)))
        subprocess.run([str(py), "-c", RUNNER, args], check=True, cwd=tmp)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    sys.exit(main())
