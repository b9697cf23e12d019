"""Shared matplotlib setup for the run figures: Agg backend, one colour per agent, saving."""

from __future__ import annotations

from pathlib import Path

import numpy as np

LEGEND_MAX_AGENTS = 20
"""Fleets larger than this get no per-agent legend."""


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def agent_colour(i: int, n: int):
    """Colour of the agent at position ``i`` of ``n``: agent 1 red, the others a red-free cycle."""
    if i == 0:
        return "tab:red"
    plt = pyplot()
    if n <= 10:
        palette = [plt.get_cmap("tab10")(k) for k in range(10) if k != 3]
    else:
        palette = [plt.get_cmap("tab20")(k) for k in range(20) if k not in (6, 7)]
    return palette[(i - 1) % len(palette)]


def agent_legend(ax, n: int) -> None:
    """Per-agent legend when the fleet is small enough."""
    if n <= LEGEND_MAX_AGENTS:
        ax.legend(fontsize=7, ncol=max(1, int(np.ceil(n / 8))), loc="best", framealpha=0.8)


def save(fig, path: Path) -> Path:
    """Write the figure as PNG and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    pyplot().close(fig)
    return path
