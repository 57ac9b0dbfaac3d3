"""Open-loop demo: adult#001 over 2 days with meals, CR boluses, the paper's k_IS and a noisy CGM.

Writes demo.csv (the simulation, columns as the open-loop CSV of docs/columns.md) and
open_loop_demo.png / .pdf, drawn from that CSV only.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from paper_figures.cli import parse_args, run_main
from study.common.atomic import write_csv
from study.common.plotstyle import save_figure, use_style
from study.common.tables import read_frame
from study.patient.patients import load_patient
from study.sim.open_loop import OpenLoopConfig, simulate_open_loop
from study.sim.scenario import Bolus, Meal


def demo_config() -> OpenLoopConfig:
    """The demo's open-loop configuration: adult#001, 2 days, three meals a day with CR boluses."""
    p = load_patient("adult#001")
    daily = ((480, 50.0), (780, 80.0), (1140, 70.0))
    meals = tuple(Meal(d * 1440 + t, g) for d in range(2) for t, g in daily)
    return OpenLoopConfig(
        patient=p.name,
        days=2,
        meals=meals,
        boluses=tuple(Bolus(m.minute, m.grams / p.CR) for m in meals),
        sensitivity="paper",
        cgm_seed=1,
    )


def plot(frame: pd.DataFrame, out: Path) -> None:
    """Draw BG/CGM, insulin and k_IS from the demo CSV."""
    use_style()
    import matplotlib.pyplot as plt

    hours = frame.time_min / 60.0
    fig, ax = plt.subplots(3, 1, sharex=True, figsize=(8, 6), height_ratios=[3, 1.5, 1])
    ax[0].axhspan(70, 180, color="0.92")
    ax[0].plot(hours, frame.bg_mg_dl, label="BG")
    ax[0].plot(hours, frame.cgm_mg_dl, lw=0.8, alpha=0.7, label="CGM")
    ax[0].set_ylabel("glucose [mg/dl]")
    ax[0].legend(loc="upper right")
    ax[1].plot(hours, frame.insulin_u_per_min * 1000)
    ax[1].set_yscale("log")
    ax[1].set_ylabel("insulin [mU/min]")
    ax[2].plot(hours, frame.k_is)
    ax[2].set_ylabel("k_IS [1]")
    ax[2].set_xlabel("time [h]")
    fig.suptitle("adult#001 open loop: meals with CR boluses, paper k_IS profile")
    fig.tight_layout()
    save_figure(fig, "open_loop_demo", out)


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--out", type=Path, default=Path("build/demo"), metavar="FOLDER",
                    help="where to write demo.csv and open_loop_demo.png / .pdf")  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    args = parse_args(__doc__, __file__, argv, add=_options)
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path = args.out / "demo.csv"
    write_csv(simulate_open_loop(demo_config()), csv_path)
    plot(read_frame(csv_path, ("time_min", "bg_mg_dl", "cgm_mg_dl", "insulin_u_per_min", "k_is")), args.out)
    print(f"wrote {csv_path} and {args.out}/open_loop_demo.png")


if __name__ == "__main__":
    raise SystemExit(run_main(main))
