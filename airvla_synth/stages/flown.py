"""The flown trajectory of one attempt, for a batch worker.

Attempt k is flown by `airvla_synth.randomize.synthesize.synthesize_episode` (its randomness
comes from (seed, k) only) and its files are written with that module's writers into
``<work>/batch/trajectories/``: ``episode_<k>.npz/json`` when accepted (named by attempt
index, not by dataset episode), ``rejected/attempt_<k>.json`` when not. When the
trajectories stage (``airvla-synth trajectories``) already flew the attempt with the same
inputs (its folder's stamp matches), its files are reused instead of flying it again.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from airvla_synth.artifacts import atomic_write_bytes, is_fresh


@dataclass
class FlownTrajectory:
    """One attempt's verdict and, when it was flown, its control-rate log (world frame, SI units)."""

    attempt_index: int
    status: str
    """"accepted" or "rejected"."""
    reason: str | None
    task: str
    t: np.ndarray | None = None
    """[T] s."""
    x: np.ndarray | None = None
    """[T, 10] p, v, q_WB (w, x, y, z)."""
    gripper_aperture: np.ndarray | None = None
    """[T] in [0, 1], 1 = open."""
    gripper_command: np.ndarray | None = None
    """[T] in [-1, 1], +1 = close."""
    synthesis: dict[str, Any] = field(default_factory=dict)
    """The per-episode metadata kept in the dataset: kind, draws, metrics, vehicle."""


def trajectories_dir(config) -> Path:
    return config.work_path / "batch" / "trajectories"


def _paths(folder: Path, attempt: int) -> tuple[Path, Path, Path]:
    stem = folder / f"episode_{attempt:06d}"
    return stem.with_suffix(".npz"), stem.with_suffix(".json"), folder / "rejected" / f"attempt_{attempt:06d}.json"


def _from_files(attempt: int, npz: Path | None, meta: dict) -> FlownTrajectory:
    synthesis = {
        "kind": meta.get("kind"),
        "draws": meta.get("draws", {}),
        "metrics": {**(meta.get("metrics") or {}), **(meta.get("acceptance") or {})},
        "vehicle": meta.get("vehicle", {}),
    }
    traj = FlownTrajectory(attempt, meta.get("status", "rejected"), meta.get("reason"), meta.get("task", ""),
                           synthesis=synthesis)
    if npz is not None and npz.is_file():
        with np.load(npz, allow_pickle=False) as z:
            traj.t = np.asarray(z["t"], dtype=float)
            traj.x = np.asarray(z["x"], dtype=float)
            n = len(traj.t)
            traj.gripper_aperture = np.asarray(z["gripper_aperture"], float) if "gripper_aperture" in z.files \
                else np.ones(n)
            traj.gripper_command = np.asarray(z["gripper_command"], float) if "gripper_command" in z.files \
                else -np.ones(n)
    return traj


def read_trajectory(config, attempt: int) -> FlownTrajectory | None:
    """The files of attempt ``attempt`` under ``<work>/batch/trajectories``, or None if it was not flown."""
    npz, meta, rejected = _paths(trajectories_dir(config), attempt)
    for m, arrays in ((meta, npz), (rejected, None)):
        if m.is_file():
            try:
                return _from_files(attempt, arrays, json.loads(m.read_text()))
            except (OSError, ValueError, KeyError):
                return None
    return None


def _copy(src: Path, dst: Path) -> None:
    atomic_write_bytes(dst, src.read_bytes())


def _reuse_stage_output(config, spec, attempt: int) -> bool:
    """Copy attempt ``attempt`` from a fresh trajectories stage folder; False when it is not there."""
    from airvla_synth.randomize.synthesize import STAGE_DIR, SUMMARY_NAME, stage_digest

    stage = config.work_path / STAGE_DIR
    if not is_fresh(stage, stage_digest(config, spec)):
        return False
    try:
        summary = json.loads((stage / SUMMARY_NAME).read_text())
    except (OSError, ValueError):
        return False
    attempts = list(summary.get("episode_attempts", []))
    npz, meta, rejected = _paths(trajectories_dir(config), attempt)
    if attempt in attempts:
        i = attempts.index(attempt)
        src = stage / f"episode_{i:06d}"
        if not (src.with_suffix(".npz").is_file() and src.with_suffix(".json").is_file()):
            return False
        _copy(src.with_suffix(".npz"), npz)
        _copy(src.with_suffix(".json"), meta)
        return True
    src = stage / "rejected" / f"attempt_{attempt:06d}.json"
    if attempt < int(summary.get("attempts", 0)) and src.is_file():
        _copy(src, rejected)
        return True
    return False


def flown_trajectory(config, spec, attempt: int) -> FlownTrajectory:
    """Attempt ``attempt`` flown (or reused from earlier files), its files written, read back."""
    from airvla_synth.randomize.synthesize import synthesize_episode, write_episode, write_rejected

    done = read_trajectory(config, attempt)
    if done is not None:
        return done
    folder = trajectories_dir(config)
    if not _reuse_stage_output(config, spec, attempt):
        result = synthesize_episode(config, spec, attempt)
        if result.accepted:
            write_episode(folder, attempt, result, config, spec)
        else:
            write_rejected(folder, result, config, spec)
    traj = read_trajectory(config, attempt)
    if traj is None:
        raise RuntimeError(f"attempt {attempt}: trajectory files missing under {folder} after writing them")
    return traj
