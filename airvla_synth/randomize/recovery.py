"""How much recovery a flown rollout holds: how close it came to the gate frame, where it crossed the
gate plane, how far it strayed from the nominal path and how soon it came back.

World frame, metres, seconds. The nominal path is the reference the rollout was planned around (its
positions, as a polyline); a deviation is the distance from a flown position to the nearest point of
that polyline, so a rollout that is late or early along the path is not counted as off it.
"""

from __future__ import annotations

import numpy as np

from airvla_synth.dynamics.state import POSITION
from airvla_synth.randomize.acceptance import gate_crossings
from airvla_synth.scene.obstacles import clearances, densify
from airvla_synth.scene.spec import SceneSpec

RECONVERGE_TOL_M = 0.05
"""A rollout is back on the nominal path when its deviation is at most this, m."""


def path_deviation(points: np.ndarray, path: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Distance [N] from each of ``points`` [N, 3] to the polyline ``path`` [M, 3], m."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    path = np.atleast_2d(np.asarray(path, dtype=float))
    if len(path) == 1:
        return np.linalg.norm(points - path[0], axis=1)
    a, ab = path[:-1], np.diff(path, axis=0)
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s:s + chunk, None, :]
        f = np.clip(np.einsum("nmj,mj->nm", p - a, ab) / ab2, 0.0, 1.0)
        d = np.linalg.norm(p - (a + f[..., None] * ab), axis=-1)
        out[s:s + chunk] = d.min(axis=1)
    return out


def recovery_metrics(spec: SceneSpec, t: np.ndarray, x: np.ndarray, x_ref: np.ndarray, nominal_path: np.ndarray,
                     radius: float, substeps: int = 4) -> dict:
    """The recovery content of a rollout (``t`` [T] s, ``x`` [T, 10], ``x_ref`` [T, 10] the reference
    state tracked at each instant, ``nominal_path`` [M, 3] the nominal path):

    ``min_frame_clearance`` (distance to the nearest gate bar or post minus ``radius``, m);
    ``crossing_lateral`` / ``crossing_vertical`` (offset of the first forward gate-plane crossing from
    the opening's centre, m; None when it never crossed); ``max_deviation`` from the nominal path (m)
    and ``max_deviation_t`` (s); ``reconverge_s`` (first time after the largest deviation when it is
    back within `RECONVERGE_TOL_M`, s; None if never) and ``reconverged_before_gate``;
    ``tracking_rmse`` (flown vs tracked reference position, m).
    """
    t = np.asarray(t, dtype=float)
    p = np.asarray(x, dtype=float)[:, POSITION]
    clear = float(clearances(spec, densify(p, substeps))["gate"].min()) - radius
    forward = [c for c in gate_crossings(spec.gate, p) if c.forward]
    cross = forward[0] if forward else None
    t_cross = None if cross is None else float(t[cross.index] + cross.fraction * (t[cross.index + 1] - t[cross.index]))
    dev = path_deviation(p, nominal_path)
    k = int(np.argmax(dev))
    back = np.flatnonzero(dev[k:] <= RECONVERGE_TOL_M)
    t_back = float(t[k + back[0]]) if back.size else None
    err = np.linalg.norm(p - np.asarray(x_ref, dtype=float)[:, POSITION], axis=1)
    return {
        "min_frame_clearance": clear,
        "crossing_lateral": None if cross is None else cross.lateral,
        "crossing_vertical": None if cross is None else cross.vertical,
        "crossing_t": t_cross,
        "max_deviation": float(dev[k]),
        "max_deviation_t": float(t[k]),
        "reconverge_s": t_back,
        "reconverged_before_gate": bool(t_back is not None and t_cross is not None and t_back <= t_cross),
        "tracking_rmse": float(np.sqrt(np.mean(err ** 2))),
    }


def recovery_summary(rows: list[dict]) -> dict:
    """Run-level figures of per-rollout `recovery_metrics` (each with a ``kind``): crossing-offset
    spreads, the share of recovery rollouts within 0.15 m of the frame, the smallest clearance, the
    share that left the nominal path by > 0.10 m and were back before the gate, medians."""
    if not rows:
        return {}
    lat = [r["crossing_lateral"] for r in rows if r.get("crossing_lateral") is not None]
    ver = [r["crossing_vertical"] for r in rows if r.get("crossing_vertical") is not None]
    rec = [r for r in rows if r.get("kind") == "recovery"]
    return {
        "rollouts": len(rows),
        "crossing_lateral_std": float(np.std(lat)) if lat else None,
        "crossing_vertical_std": float(np.std(ver)) if ver else None,
        "recovery_within_0.15_m": float(np.mean([r["min_frame_clearance"] < 0.15 for r in rec])) if rec else None,
        "min_frame_clearance": float(min(r["min_frame_clearance"] for r in rows)),
        "deviated_0.10_and_back_before_gate": float(np.mean([r["max_deviation"] > 0.10 and r["reconverged_before_gate"]
                                                            for r in rows])),
        "max_deviation_median": float(np.median([r["max_deviation"] for r in rows])),
        "tracking_rmse_median": float(np.median([r["tracking_rmse"] for r in rows])),
    }
