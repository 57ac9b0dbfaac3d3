"""Table III: meal sizes and times, as the code used them (read from the run's metadata)."""

import pandas as pd

from paper_figures.cli import parse_args, run_main
from paper_figures.paths import BUILD, run_dir
from paper_figures.plotting import load_run
from paper_figures.tables import write_table

NAMES = ("Breakfast", "Lunch", "Dinner")


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    parse_args(
        __doc__,
        __file__,
        argv,
        inputs=[run_dir("paper", "gp-mpc"), run_dir("paper-unannounced", "gp-mpc")],
        outputs=[BUILD / "table3_meals.md", BUILD / "table3_meals.csv"],
    )
    meals = load_run("paper", "gp-mpc").meta["meals"]
    un = {m["minute"] for m in load_run("paper-unannounced", "gp-mpc").meta["meals"] if not m["announced"]}
    days = sorted({m["minute"] // 1440 + 1 for m in meals})
    rows = []
    for i, name in enumerate(NAMES):
        row = {"Meal": name}
        for d in days:
            todays = sorted((m for m in meals if m["minute"] // 1440 + 1 == d), key=lambda m: m["minute"])
            m = todays[i]
            tod = m["minute"] % 1440
            mark = " *" if m["minute"] in un else ""
            row[f"Day {d}"] = f"{m['grams']:g} g, {tod // 60:02d}:{tod % 60:02d}{mark}"
        rows.append(row)
    write_table(
        pd.DataFrame(rows),
        "table3_meals",
        "Table III: meal sizes (g carbohydrate) and times; * = not announced in paper-unannounced",
    )


if __name__ == "__main__":
    raise SystemExit(run_main(main))
