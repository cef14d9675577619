"""A picture of one rollout: flown vs reference position, tracking error, inputs against their bounds."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from airvla_synth.dynamics.state import BODY_RATES, POSITION, THRUST
from airvla_synth.figures import save_figure, subplots


def plot_rollout(rollout, path: str | Path, title: str = "") -> Path:
    """Write a PNG of ``rollout`` (a `simulate.Rollout`) to ``path`` (atomically); returns the path.

    Rows: x / y / z (m) flown (solid) and reference at the resynchronised time (dashed); position error
    (cm); thrust f_th and body rates (rad/s) with the vehicle bounds.
    """
    t, x, u = rollout.t, rollout.x, rollout.u
    ref = rollout.x_ref
    veh = rollout.vehicle
    fig, axes = subplots(4, 1, figsize=(8, 9), sharex=True)
    p, p_ref = x[:, POSITION], ref[:, POSITION]
    for i, (name, color) in enumerate(zip("xyz", ("tab:red", "tab:green", "tab:blue"), strict=True)):
        axes[0].plot(t, p[:, i], color=color, label=name)
        axes[0].plot(t, p_ref[:, i], color=color, linestyle="--", linewidth=0.8)
    axes[0].set_ylabel("position (m)")
    axes[0].legend(loc="best", fontsize=8)
    err = np.linalg.norm(p - p_ref, axis=1)
    axes[1].plot(t, 100 * err, color="k")
    axes[1].set_ylabel("error (cm)")
    tu = t[:-1]
    axes[2].step(tu, u[:, THRUST], where="post", color="k")
    for bound in (veh["thrust_min"], veh["thrust_max"]):
        axes[2].axhline(bound, color="gray", linestyle=":")
    axes[2].set_ylabel("f_th")
    for i, name in enumerate(("wx", "wy", "wz")):
        axes[3].step(tu, u[:, BODY_RATES][:, i], where="post", label=name)
    axes[3].axhline(max(veh["rate_max"]), color="gray", linestyle=":")
    axes[3].axhline(-max(veh["rate_max"]), color="gray", linestyle=":")
    axes[3].set_ylabel("rates (rad/s)")
    axes[3].set_xlabel("t (s)")
    axes[3].legend(loc="best", fontsize=8)
    m = rollout.metrics
    fig.suptitle(title or f"{rollout.status}: RMSE {100 * m.get('position_rmse', float('nan')):.2f} cm "
                          f"{rollout.reason}".strip())
    fig.tight_layout()
    return save_figure(fig, path)
