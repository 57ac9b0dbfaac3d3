"""The one figure style of every generated figure (paper figures, population reports, benchmark),
and saving a figure reproducibly. Matplotlib is imported only when a function here is called, so
that the rest of the package does not load it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

#: rcParams of every figure: small fonts for a two-column paper, light grid, no top/right spines,
#: TrueType fonts in PDFs (editable text), tight bounding boxes.
STYLE: dict[str, Any] = {
    "figure.dpi": 110,
    "savefig.dpi": 150,
    "savefig.bbox": "tight",
    "font.size": 9,
    "axes.titlesize": 9,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "lines.linewidth": 1.1,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "pdf.fonttype": 42,
}

#: controller -> colour and label, the same in every figure
COLORS = {"mpc": "tab:blue", "gp-mpc": "tab:red"}
LABELS = {"mpc": "MPC", "gp-mpc": "GP-MPC"}


def use_style() -> None:
    """Select the non-interactive Agg backend and apply :data:`STYLE`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.style

    matplotlib.style.use(STYLE)


def save_figure(fig: Any, name: str, out: Path, formats: tuple[str, ...] = ("png", "pdf")) -> None:
    """Write ``out/name.<ext>`` for each format and close ``fig``. PDFs carry no creation date, so
    the same figure gives the same bytes."""
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    for ext in formats:
        fig.savefig(out / f"{name}.{ext}", metadata={"CreationDate": None} if ext == "pdf" else None)
    plt.close(fig)
