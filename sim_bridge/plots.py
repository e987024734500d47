"""Figures in the manner of the paper's: errors against time with the morph instants marked.

matplotlib is imported here only, with the file-writing Agg backend, so nothing else in the
simulator pays for it.
"""

from __future__ import annotations

import numpy as np

from sim_bridge.scenarios import ScenarioResult


def _morph_instants(time_s: np.ndarray, fold_command_rad: np.ndarray) -> list[tuple[float, str]]:
    """Times where the fold command starts to change, labelled contract/expand."""
    moving = np.abs(np.diff(fold_command_rad)) > 1e-9
    starts = np.nonzero(moving & ~np.concatenate([[False], moving[:-1]]))[0]
    return [(float(time_s[i]), "contract" if fold_command_rad[i + 1] > fold_command_rad[i] else "expand") for i in starts]


def plot_result(result: ScenarioResult, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = result.log
    keep = log.time_s >= 0.0
    t = log.time_s[keep]
    err = (log.position_w_m - log.setpoint_w_m)[keep]
    marks = _morph_instants(t, log.fold_command_rad[keep])
    if result.scenario == "grasp":
        fig, axes = plt.subplots(3, 1, figsize=(7.0, 7.0), sharex=True)
        axes[0].plot(t, log.setpoint_w_m[keep, 2], "k--", lw=1, label="reference")
        axes[0].plot(t, log.position_w_m[keep, 2], lw=1.3, label="altitude")
        axes[0].set_ylabel("z [m]")
        axes[1].plot(t, err[:, 0], lw=1, label="e_x")
        axes[1].plot(t, err[:, 1], lw=1, label="e_y")
        axes[1].plot(t, err[:, 2], lw=1, label="e_z")
        axes[1].set_ylabel("error [m]")
        axes[2].plot(t, log.mass_estimate_kg[keep], lw=1.3, label="m̂")
        axes[2].set_ylabel("mass estimate [kg]")
        events = [(at, label.split()[0]) for at, label in log.events if at >= 0.0]
    else:
        fig, axes = plt.subplots(2, 1, figsize=(7.0, 5.2), sharex=True)
        for k, name in enumerate("xyz"):
            axes[0].plot(t, err[:, k], lw=1, label=f"e_{name}")
        axes[0].set_ylabel("position error [m]")
        axes[1].plot(t, np.degrees(log.fold_rad[keep]), lw=1.3, label="fold α (truth)")
        axes[1].set_ylabel("fold [deg]")
        events = marks
    for ax in axes:
        for k, (at, label) in enumerate(events):
            ax.axvline(at, color="0.5", lw=0.8, ls=":")
            if ax is axes[0]:
                ax.annotate(f"t{k + 1}", (at, 1.0), xycoords=("data", "axes fraction"), fontsize=8, ha="center", va="bottom")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    items = [f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in result.metrics.items()
             if not k.endswith("time_s")]
    lines = [", ".join(items[i:i + 4]) for i in range(0, len(items), 4)]
    fig.suptitle("\n".join([f"{result.scenario} — {result.controller}, seed {result.seed}", *lines]), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
