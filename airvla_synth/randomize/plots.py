"""Pictures of a trajectories run: flown paths over the scene (top and side views) and draw histograms.

`plot_trajectories` draws the room, table, bin, gate frame and object of a scene spec with
flown paths over them: accepted nominal episodes in blue, accepted recovery episodes in
orange, rejected attempts faint grey dashed, ending in a cross (like the paper's figure of synthetic trajectories).
`plot_draws` shows histograms of the per-episode draws. `plot_seed_flights` draws seed flights (raw
samples, dropped outliers, the kept cleaned segment) and their fitted references. All write PNGs
(matplotlib Agg).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from airvla_synth.dynamics.state import POSITION
from airvla_synth.figures import save_figure, subplots
from airvla_synth.randomize.seeds import SeedFlight
from airvla_synth.scene.drawing import draw_gate, draw_scene
from airvla_synth.scene.spec import GATE_SIDES, Gate, SceneSpec

COLORS = {"nominal": "tab:blue", "recovery": "tab:orange", "rejected": "0.45"}


@dataclass(frozen=True)
class Track:
    """One path to draw: world positions [T, 3] (m), 'nominal' | 'recovery', accepted or not."""

    positions: np.ndarray
    kind: str
    accepted: bool
    gate: Gate | None = None
    """The episode's own gate (per-episode gate placement), drawn in the track's colour; None: the scene's."""


def plot_trajectories(spec: SceneSpec, tracks: list[Track], path: str | Path, title: str = "") -> Path:
    """Top (x-y) and side (x-z) views of the scene with ``tracks`` drawn over it -> PNG at ``path``. Tracks with a
    gate of their own (per-episode gate placement) get it drawn as an outline in their colour, and the scene's
    gate is drawn faint (no episode flew through it)."""
    from matplotlib.lines import Line2D  # lazy: matplotlib is slow to import and only pictures need it

    lo, hi = np.asarray(spec.room.min), np.asarray(spec.room.max)
    ratio_top = (hi[1] - lo[1]) / (hi[0] - lo[0])
    ratio_side = (hi[2] - lo[2]) / (hi[0] - lo[0])
    fig, axes = subplots(2, 1, figsize=(8, 8 * (ratio_top + ratio_side) + 1.2),
                             gridspec_kw={"height_ratios": [ratio_top, ratio_side]})
    placed = any(tr.gate is not None for tr in tracks)
    for ax, view, name in ((axes[0], (0, 1), "top view"), (axes[1], (0, 2), "side view")):
        draw_scene(ax, spec, view, gate_alpha=0.2 if placed else None)
        ordered = sorted(tracks, key=lambda tr: tr.accepted)  # rejected first, underneath
        for tr in ordered:
            p = np.asarray(tr.positions)
            if tr.gate is not None:
                draw_gate(ax, spec, tr.gate, view, COLORS.get(tr.kind, "k") if tr.accepted else COLORS["rejected"])
            if tr.accepted:
                ax.plot(p[:, view[0]], p[:, view[1]], color=COLORS.get(tr.kind, "k"), lw=1.0, alpha=0.85)
                ax.plot(p[0, view[0]], p[0, view[1]], "o", color=COLORS.get(tr.kind, "k"), ms=3)
            else:
                ax.plot(p[:, view[0]], p[:, view[1]], color=COLORS["rejected"], lw=0.9, alpha=0.5, ls="--")
                ax.plot(p[-1, view[0]], p[-1, view[1]], "x", color=COLORS["rejected"], ms=4, alpha=0.7)
        ax.set_title(name)
    n_acc = {k: sum(tr.accepted and tr.kind == k for tr in tracks) for k in ("nominal", "recovery")}
    n_rej = sum(not tr.accepted for tr in tracks)
    handles = [Line2D([], [], color=COLORS["nominal"], label=f"accepted nominal ({n_acc['nominal']})"),
               Line2D([], [], color=COLORS["recovery"], label=f"accepted recovery ({n_acc['recovery']})"),
               Line2D([], [], color=COLORS["rejected"], ls="--", label=f"rejected ({n_rej})")]
    axes[0].legend(handles=handles, loc="upper left", fontsize=8, framealpha=0.8)
    fig.suptitle(title or f"{spec.name}: flown trajectories")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def plot_seed_flights(spec: SceneSpec, flights: list[SeedFlight], path: str | Path, title: str = "") -> Path:
    """Top (x-y) and side (x-z) views of the scene with each seed flight: its raw samples (faint dots),
    dropped outliers (red crosses), the kept segment of its cleaned path (solid, its colour), the fitted
    reference (black dashed), the fit waypoints (black dots) and its gate crossing (star) -> PNG."""
    from matplotlib.lines import Line2D  # lazy: matplotlib is slow to import and only pictures need it

    lo, hi = np.asarray(spec.room.min), np.asarray(spec.room.max)
    ratio_top = (hi[1] - lo[1]) / (hi[0] - lo[0])
    ratio_side = (hi[2] - lo[2]) / (hi[0] - lo[0])
    fig, axes = subplots(2, 1, figsize=(8, 8 * (ratio_top + ratio_side) + 1.4),
                         gridspec_kw={"height_ratios": [ratio_top, ratio_side]})
    handles = []
    for ax, view, name in ((axes[0], (0, 1), "top view"), (axes[1], (0, 2), "side view")):
        draw_scene(ax, spec, view)
        a, b = view
        for i, f in enumerate(flights):
            color = f"C{i % 10}"
            raw, seg = f.path.kept, f.path.p[f.segment.start:f.segment.hover + 1]
            ax.plot(raw[:, a], raw[:, b], ".", color=color, ms=1.0, alpha=0.25)
            if len(f.path.outliers):
                ax.plot(f.path.outliers[:, a], f.path.outliers[:, b], "x", color="red", ms=4)
            ax.plot(seg[:, a], seg[:, b], "-", color=color, lw=2.2, alpha=0.8)
            ref = f.reference.x[:, POSITION]
            ax.plot(ref[:, a], ref[:, b], "--", color="k", lw=0.9)
            ax.plot(f.waypoints[:, a], f.waypoints[:, b], "o", color="k", ms=2.5)
            c = f.segment.crossing_point
            ax.plot(c[a], c[b], "*", color=color, ms=11, mec="k", mew=0.6)
            if ax is axes[0]:
                handles.append(Line2D([], [], color=color, lw=2.2,
                                      label=f"{f.name}: kept {f.report['segment_duration_s']:.1f} s, max dev "
                                            f"{f.report['max_deviation_m'] * 100:.1f} cm"))
        ax.set_title(name)
    handles += [Line2D([], [], color="k", ls="--", marker="o", ms=2.5, label="fitted reference, waypoints"),
                Line2D([], [], color="red", ls="", marker="x", label="outliers dropped")]
    axes[0].legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.8)
    fig.suptitle(title or f"{spec.name}: {len(flights)} seed flights")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def plot_draws(draws: list[dict], path: str | Path, title: str = "") -> Path:
    """Histograms of the draws (the ``draws`` dicts of `EpisodePlan.draws`): h, |delta|, side, x0 deltas."""
    fig, axes = subplots(3, 4, figsize=(13, 8))
    ax = axes.ravel()
    bins = max(5, min(30, int(np.sqrt(max(len(draws), 1))) + 2))
    ax[0].hist([d["goal_height"] for d in draws], bins=bins, color="tab:green")
    ax[0].set_title("goal height h (m)")
    ax[1].hist([d["after_gate_delta_norm"] for d in draws], bins=bins, color="tab:purple")
    ax[1].set_title("|delta| after gate (m)")
    counts = [sum(d.get("side") == s for d in draws) for s in GATE_SIDES]
    ax[2].bar(list(GATE_SIDES) + ["none"], counts + [sum(d.get("side") is None for d in draws)], color="tab:orange")
    ax[2].set_title("recovery side")
    ax[3].hist([d["x0_yaw_delta_deg"] for d in draws], bins=bins, color="tab:red")
    ax[3].set_title("x0 yaw delta (deg)")
    for i, axis in enumerate("xyz"):
        ax[4 + i].hist([d["x0_position_delta"][i] for d in draws], bins=bins, color="tab:blue")
        ax[4 + i].set_title(f"x0 position delta {axis} (m)")
        ax[8 + i].hist([d["x0_velocity_delta"][i] for d in draws], bins=bins, color="tab:cyan")
        ax[8 + i].set_title(f"x0 velocity delta {axis} (m/s)")
    ax[7].hist([d["after_gate_delta"][2] for d in draws], bins=bins, color="tab:purple")
    ax[7].set_title("delta z after gate (m)")
    ax[11].hist([float(np.hypot(*d["after_gate_delta"][:2])) for d in draws], bins=bins, color="tab:purple")
    ax[11].set_title("|delta xy| after gate (m)")
    fig.suptitle(title or f"draws of {len(draws)} attempts")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def plot_recovery(rows: list[dict], spec: SceneSpec, radius: float, path: str | Path, title: str = "") -> Path:
    """Histograms of the recovery content of accepted rollouts (``rows``: each a
    `airvla_synth.randomize.recovery.recovery_metrics` dict plus ``kind``): minimum frame clearance by
    kind, the gate-plane crossing points over the opening, the largest deviation from the nominal path,
    the time back on it, the tracking error."""
    from matplotlib.patches import Rectangle  # lazy: matplotlib is slow to import and only pictures need it

    fig, axes = subplots(2, 3, figsize=(14, 8))
    ax = axes.ravel()
    bins = max(5, min(30, int(np.sqrt(max(len(rows), 1))) + 2))
    for kind in ("nominal", "recovery"):
        v = [r["min_frame_clearance"] for r in rows if r.get("kind") == kind]
        if v:
            ax[0].hist(v, bins=bins, alpha=0.6, color=COLORS[kind], label=f"{kind} ({len(v)})")
    ax[0].axvline(0.15, color="k", ls=":", lw=1)
    ax[0].set_title("min clearance to the frame (m)")
    ax[0].legend(fontsize=8)
    hw, hh = spec.gate.half_width, spec.gate.half_height
    ax[1].add_patch(Rectangle((-hw, -hh), 2 * hw, 2 * hh, fill=False, ec="k", lw=1.5))
    ax[1].add_patch(Rectangle((-hw + radius, -hh + radius), 2 * (hw - radius), 2 * (hh - radius), fill=False,
                              ec="0.5", ls="--", lw=1))
    for kind in ("nominal", "recovery"):
        pts = [(r["crossing_lateral"], r["crossing_vertical"]) for r in rows
               if r.get("kind") == kind and r.get("crossing_lateral") is not None]
        if pts:
            a = np.asarray(pts)
            ax[1].plot(a[:, 0], a[:, 1], "o", ms=3, color=COLORS[kind], alpha=0.7, label=kind)
    ax[1].set_aspect("equal")
    ax[1].set_title("crossings in the gate plane (m)")
    ax[2].hist([r["max_deviation"] for r in rows], bins=bins, color="tab:red")
    ax[2].axvline(0.10, color="k", ls=":", lw=1)
    ax[2].set_title("largest deviation from the nominal path (m)")
    back = [r["reconverge_s"] for r in rows if r.get("reconverge_s") is not None]
    ax[3].hist(back, bins=bins, color="tab:green")
    ax[3].set_title(f"time back within 0.05 m (s); {sum(r.get('reconverged_before_gate', False) for r in rows)}"
                    f"/{len(rows)} before the gate")
    ax[4].hist([r["tracking_rmse"] for r in rows], bins=bins, color="tab:purple")
    ax[4].set_title("MPC tracking RMSE (m)")
    ax[5].hist([r.get("crossing_t") or 0.0 for r in rows], bins=bins, color="tab:gray")
    ax[5].set_title("time of the gate crossing (s)")
    fig.suptitle(title or f"recovery content of {len(rows)} rollouts")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)
