"""Table I: the GP hyperparameters used, beside the paper's, and theta and l_P refitted by marginal
likelihood on the training data the GP-MPC collected in the announced-meal run."""

import numpy as np
import pandas as pd

from paper_figures.cli import parse_args, run_main
from paper_figures.paper_values import TABLE_I
from paper_figures.paths import BUILD, run_dir
from paper_figures.plotting import load_run
from paper_figures.tables import write_table
from study.control.gp import GPHyperparameters, fit_theta_lp, log_marginal_likelihood

UNITS = {"theta": "1", "period_min": "min", "l_p": "1", "l_e_min": "min", "sigma_n": "1"}
SYMBOLS = {"theta": "theta", "period_min": "lambda", "l_p": "l_P", "l_e_min": "l_E", "sigma_n": "sigma_n"}


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    parse_args(
        __doc__,
        __file__,
        argv,
        inputs=[run_dir("paper", "gp-mpc")],
        outputs=[BUILD / "table1_hyperparameters.md", BUILD / "table1_hyperparameters.csv"],
    )
    run = load_run("paper", "gp-mpc")
    used = GPHyperparameters(**run.meta["config"]["controller_settings"]["gp"])
    kept = run.trace[run.trace.train_kept]
    t, y = kept.train_time_min.to_numpy(), kept.train_value_mg_dl_per_min.to_numpy()
    fitted = fit_theta_lp(t, y, used)
    rows = []
    for name in ("theta", "period_min", "l_p", "l_e_min", "sigma_n"):
        refit = getattr(fitted, name) if name in ("theta", "l_p") else None
        rows.append(
            {
                "parameter": f"{SYMBOLS[name]} [{UNITS[name]}]",
                "paper": f"{TABLE_I[name]:g}",
                "used here": f"{getattr(used, name):g}",
                "refitted (theta, l_P only)": "" if refit is None else f"{refit:.3g}",
            }
        )
    rows.append(
        {
            "parameter": f"log marginal likelihood ({len(t)} kept points)",
            "paper": "",
            "used here": f"{log_marginal_likelihood(t, y, used):.1f}",
            "refitted (theta, l_P only)": f"{log_marginal_likelihood(t, y, fitted):.1f}",
        }
    )
    assert np.isfinite(fitted.theta)
    write_table(
        pd.DataFrame(rows), "table1_hyperparameters", "Table I: hyperparameters of the Gaussian process"
    )


if __name__ == "__main__":
    raise SystemExit(run_main(main))
