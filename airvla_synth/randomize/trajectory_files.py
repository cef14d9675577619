"""The trajectory files of episode attempts, written and read in one place.

In a trajectories folder, attempt k (its index in the run, not its place among the accepted) is

- ``episode_<k>.npz`` + ``episode_<k>.json`` when accepted: the closed-loop log (``t`` [T], ``x``
  [T, 10] = p, v, q_WB (w, x, y, z) world frame, ``u`` [T-1, 4], the reference, ...; written by
  `airvla_synth.dynamics.simulate.write_trajectory`) plus ``gripper_aperture`` / ``gripper_command``
  [T], and the record: seed, every draw, task, verdict, metrics, vehicle;
- ``rejected/attempt_<k>.json`` when rejected: the same record without arrays.

Each file is written atomically, so a reader sees a whole attempt or none.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from airvla_synth.artifacts import atomic_save_npz, atomic_write_json
from airvla_synth.dynamics.simulate import write_trajectory
from airvla_synth.randomize.acceptance import AttemptStatus
from airvla_synth.randomize.attempt import Attempt
from airvla_synth.randomize.config import AttemptConfig
from airvla_synth.scene.spec import SceneSpec

GRIPPER_OPEN = 1.0
"""Gripper aperture of navigation episodes (1 = open)."""
GRIPPER_COMMAND_OPEN = -1.0
"""Gripper command of navigation episodes in [-1, 1] (+1 = close)."""
GRIPPER_CLOSED = 0.0
"""Gripper aperture of an episode flown carrying (``randomize.gripper_closed_prob``)."""
GRIPPER_COMMAND_CLOSE = 1.0
"""Gripper command that closes it (a carrying episode's; a scripted close, ``sim.close_gripper_at``)."""


def plan_gripper(closed: bool) -> tuple[float, float]:
    """(aperture, command) of a navigation episode's gripper, which does not move in flight: closed when it is
    flown carrying (`EpisodePlan.gripper_closed`), else open."""
    return (GRIPPER_CLOSED, GRIPPER_COMMAND_CLOSE) if closed else (GRIPPER_OPEN, GRIPPER_COMMAND_OPEN)


def episode_stem(folder: str | Path, attempt_index: int) -> Path:
    """``<folder>/episode_NNNNNN`` of an accepted attempt (the npz and json share it)."""
    return Path(folder) / f"episode_{attempt_index:06d}"


def rejected_path(folder: str | Path, attempt_index: int) -> Path:
    """``<folder>/rejected/attempt_NNNNNN.json`` of a rejected attempt."""
    return Path(folder) / "rejected" / f"attempt_{attempt_index:06d}.json"


def attempt_record(config: AttemptConfig, spec: SceneSpec, attempt: Attempt) -> dict:
    """The json record of an attempt: seed, index, every draw, task, verdict and metrics."""
    plan = attempt.plan
    return {
        "scene": spec.name,
        "seed": config.seed,
        "attempt_index": plan.attempt_index,
        "rng": {"seed_sequence": [config.seed, plan.attempt_index]},
        "kind": plan.kind,
        "task": plan.task,
        "draws": {**plan.draws(), "disturbances": dataclasses.asdict(attempt.disturbances)},
        "status": AttemptStatus.ACCEPTED if attempt.accepted else AttemptStatus.REJECTED,
        "reason": attempt.reason,
        "rejected_at": None if attempt.accepted else attempt.stage,
        "acceptance": attempt.acceptance.metrics,
        "waypoint_times": None if attempt.reference is None else np.asarray(attempt.reference.waypoint_times).tolist(),
        "control_hz": config.dynamics.control_hz,
        "simulation": dataclasses.asdict(config.dynamics.simulation),
        "seconds": attempt.seconds,
    }


def write_attempt(folder: str | Path, attempt: Attempt, config: AttemptConfig, spec: SceneSpec,
                  rejected: bool = True) -> Path | None:
    """Write ``attempt``'s files into ``folder`` (``rejected=False``: nothing for a rejected one);
    returns the json written."""
    index = attempt.plan.attempt_index
    record = attempt_record(config, spec, attempt)
    if not attempt.accepted:
        return atomic_write_json(rejected_path(folder, index), record) if rejected else None
    n = len(attempt.rollout.t)
    aperture, command = plan_gripper(attempt.plan.gripper_closed)
    record["arrays"] = {"gripper_aperture": np.full(n, aperture), "gripper_command": np.full(n, command)}
    stem = episode_stem(folder, index)
    write_trajectory(stem, attempt.rollout, record)
    return stem.with_suffix(".json")


def write_frame_log(folder: str | Path, index: int, record: dict, t: np.ndarray, x: np.ndarray,
                    aperture: np.ndarray, command: np.ndarray, setpoint: np.ndarray) -> Path:
    """Write a frame-rate log as the accepted attempt ``index`` of ``folder`` (what `read_attempt` reads back and
    the episode's render + export consumes): ``t`` [F] s, ``x`` [F, 10] (p, v, q_WB), gripper ``aperture`` /
    ``command`` [F], ``setpoint`` [F, 4] (the frame command executed from each frame: x, y, z world m, yaw rad);
    ``record`` (task, kind, draws, ...) with ``status`` accepted. Returns the json written."""
    stem = episode_stem(folder, index)
    atomic_save_npz(stem.with_suffix(".npz"), t=np.asarray(t, float), x=np.asarray(x, float),
                    gripper_aperture=np.asarray(aperture, float), gripper_command=np.asarray(command, float),
                    setpoint=np.asarray(setpoint, float))
    return atomic_write_json(stem.with_suffix(".json"), {**record, "status": AttemptStatus.ACCEPTED})


@dataclass
class FlownTrajectory:
    """An attempt read back: its verdict and, when accepted, its control-rate log (world frame, SI units)."""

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
    setpoint: np.ndarray | None = None
    """[T, 4] the executed frame command at each control instant (x, y, z, yaw; `dynamics.executor.fly_frames`)."""
    synthesis: dict[str, Any] = field(default_factory=dict)
    """The per-episode metadata kept in the dataset: kind, draws, metrics, vehicle, the recovery columns and
    ``seed_flight`` (the name of the seed flight it was drawn around, None for the scene's course), and
    ``gate_center`` / ``gate_yaw_deg`` (the episode's gate with per-episode placement, else None)."""

    @property
    def accepted(self) -> bool:
        return self.status == AttemptStatus.ACCEPTED


RECOVERY_COLUMNS = ("min_frame_clearance", "crossing_lateral", "crossing_vertical", "max_deviation", "reconverge_s",
                    "reconverged_before_gate", "tracking_rmse")
"""Recovery-content metrics (`airvla_synth.randomize.recovery`) kept as their own columns of the
dataset's synthesis table."""


def _from_files(attempt_index: int, npz: Path | None, meta: dict) -> FlownTrajectory:
    recovery = (meta.get("acceptance") or {}).get("recovery") or {}
    synthesis = {
        "kind": meta.get("kind"),
        "draws": meta.get("draws", {}),
        "metrics": {**(meta.get("metrics") or {}), **(meta.get("acceptance") or {})},
        "vehicle": meta.get("vehicle", {}),
        **{k: recovery.get(k) for k in RECOVERY_COLUMNS},
        "seed_flight": (meta.get("draws", {}).get("seed_flight") or {}).get("name"),
        "gate_center": (meta.get("draws", {}).get("gate_pose") or {}).get("center"),
        "gate_yaw_deg": (meta.get("draws", {}).get("gate_pose") or {}).get("gate_yaw_deg"),
    }
    traj = FlownTrajectory(attempt_index, meta.get("status", AttemptStatus.REJECTED), meta.get("reason"),
                           meta.get("task", ""), synthesis=synthesis)
    if npz is not None and npz.is_file():
        with np.load(npz, allow_pickle=False) as z:
            traj.t = np.asarray(z["t"], dtype=float)
            traj.x = np.asarray(z["x"], dtype=float)
            n = len(traj.t)
            traj.gripper_aperture = np.asarray(z["gripper_aperture"], float) if "gripper_aperture" in z.files \
                else np.full(n, GRIPPER_OPEN)
            traj.gripper_command = np.asarray(z["gripper_command"], float) if "gripper_command" in z.files \
                else np.full(n, GRIPPER_COMMAND_OPEN)
            traj.setpoint = np.asarray(z["setpoint"], float) if "setpoint" in z.files else None
    return traj


def read_attempt(folder: str | Path, attempt_index: int) -> FlownTrajectory | None:
    """Attempt ``attempt_index`` of a trajectories folder, or None when it is not there (or unreadable)."""
    stem = episode_stem(folder, attempt_index)
    for meta, arrays in ((stem.with_suffix(".json"), stem.with_suffix(".npz")),
                         (rejected_path(folder, attempt_index), None)):
        if meta.is_file():
            try:
                return _from_files(attempt_index, arrays, json.loads(meta.read_text()))
            except (OSError, ValueError, KeyError):
                return None
    return None
