"""Time-series figures of a run, after the paper's Figs 4-8 (PNG files)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simworld.outputs.report.plotting import agent_colour, agent_legend, pyplot, save


def _per_agent(path: Path, t: np.ndarray, values: np.ndarray, ids: np.ndarray, title: str,
               ylabel: str, reference: float | None = None) -> Path:
    """One line per agent of ``values`` (T, n) against ``t`` (s)."""
    plt = pyplot()
    n = values.shape[1]
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    for i in range(n):
        ax.plot(t, values[:, i], color=agent_colour(i, n), lw=1.0, label=f"agent {ids[i]}")
    if reference is not None:
        ax.axhline(reference, color="k", lw=0.6, ls=":")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    agent_legend(ax, n)
    return save(fig, path)


def fig_position_error(rec, path: Path) -> Path:
    """Fig 4: position errors |C_i - P_i| (m) over time."""
    return _per_agent(path, rec.t, rec.position_error, rec.ids,
                      "Position errors |C - P| (Fig. 4)", "|C - P| (m)", 0.0)


def fig_cost(rec, path: Path) -> Path:
    """Fig 5: coverage cost H (eq. 7) over time."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    ax.plot(rec.t, rec.cost, color="k", lw=1.2)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("H (m^4)")
    ax.set_title("Coverage cost (eq. 7, Fig. 5)")
    ax.grid(True, alpha=0.3)
    return save(fig, path)


def fig_estimation_error(rec, path: Path) -> Path:
    """Fig 6: parameter estimation errors K_hat - K per axis (1/s) over time."""
    plt = pyplot()
    n = rec.k_hat.shape[1]
    err = rec.k_hat - rec.true_gain[None, :, :]
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), dpi=110, sharex=True)
    for axis, ax in enumerate(axes):
        for i in range(n):
            ax.plot(rec.t, err[:, i, axis], color=agent_colour(i, n), lw=1.0,
                    label=f"agent {rec.ids[i]}")
        ax.axhline(0.0, color="k", lw=0.6, ls=":")
        ax.set_ylabel(f"K_hat_{'xy'[axis]} - K_{'xy'[axis]} (1/s)")
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"Parameter estimation errors, {rec.estimator} (Fig. 6)")
    axes[1].set_xlabel("t (s)")
    agent_legend(axes[0], n)
    return save(fig, path)


def fig_delta(rec, path: Path) -> Path:
    """Fig 7: delta_i = w_i - f(K_hat_i) (m^2, eq. 30) over time."""
    return _per_agent(path, rec.t, rec.deltas, rec.ids,
                      "w_i - f(K_hat_i) (eq. 30, Fig. 7)", "delta (m^2)")


def fig_weights(rec, path: Path) -> Path:
    """Fig 8: weights w_i (m^2) over time."""
    return _per_agent(path, rec.t, rec.weights, rec.ids, "Weights (eq. 31, Fig. 8)",
                      "w (m^2)", 0.0)
