"""Config section of the randomization stage (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from airvla_synth.appearance.config import AppearanceConfig
from airvla_synth.dynamics.config import DisturbanceConfig, DynamicsConfig, FrameExecution
from airvla_synth.errors import InputError
from airvla_synth.typed_yaml import bounded

SEED_COLUMNS = ("time", "x", "y", "z", "qw", "qx", "qy", "qz", "yaw")
"""Canonical columns of a seed flight that ``randomize.seed_columns`` may rename: a mocap CSV's time, position
and quaternion columns (default names t, x, y, z, qw, qx, qy, qz), a LeRobot dataset's state dimensions
x, y, z, yaw (the time is its ``timestamp`` column)."""


@dataclass(frozen=True)
class GateRegion:
    """A named region of gate placements, relative to the scene's gate: offsets along its (normal, lateral,
    up) axes drawn from U(``offset_min``, ``offset_max``), m, and a turn from U(``yaw_deg``), deg."""

    offset_min: list[float] = bounded(length=3)
    offset_max: list[float] = bounded(length=3)
    yaw_deg: list[float] = bounded(length=2, ge=-90, le=90)


@dataclass(frozen=True)
class GatePoseConfig:
    """Per-episode gate placement (`airvla_synth.randomize.plans.gate_pose_draw`): the gate of each episode is
    the scene's moved along its own axes (normal, lateral, up) and turned about the vertical through its
    centre; the course's after-gate point (and so the gate entry, exit and recovery waypoints) moves with it,
    the start and the object stay. Drawn from the episode's own stream (the other draws are unchanged)."""

    enabled: bool
    """Draw a gate pose per episode from ``position`` / ``yaw_deg`` (or from ``region``)."""
    position: list[float] = bounded(length=3, ge=0)
    """Half-widths of the offset along the scene gate's (normal, lateral, up), m."""
    yaw_deg: float = bounded(ge=0, le=90)
    """Half-width of the turn, deg."""
    region: str | None
    """A name of ``regions``: draw from it instead (it turns placement on, e.g. for a held-out evaluation)."""
    regions: dict[str, GateRegion]
    """Named regions (`GateRegion`)."""

    @property
    def active(self) -> bool:
        """Whether episodes get a gate pose (``enabled`` or a ``region``)."""
        return self.enabled or self.region is not None

    def validate(self, where) -> None:
        if self.region is not None and self.region not in self.regions:
            raise InputError(f"unknown region {self.region!r} (regions: {', '.join(sorted(self.regions))})",
                             *where("region"))
        for name, r in self.regions.items():
            if any(a > b for a, b in zip(r.offset_min, r.offset_max, strict=True)) or r.yaw_deg[0] > r.yaw_deg[1]:
                raise InputError("offset_min must not exceed offset_max, nor yaw_deg[0] yaw_deg[1]",
                                 *where(f"regions.{name}"))


@dataclass(frozen=True)
class RandomizeConfig:
    """Per-episode draws (the paper's domain randomization) and the acceptance of flown rollouts.

    Positions in world metres, velocities in m/s, angles in degrees. Every half-width ``d``
    below means a draw from U(nominal - d, nominal + d).
    """

    rollout: Literal["track", "replan"]
    """``track``: the reference is planned from the unperturbed start and tracked from the perturbed x0
    (FiGS; the first seconds are a feedback recovery); ``replan``: planned from the perturbed x0."""
    recovery_prob: float = bounded(ge=0, le=1)
    """Probability that an episode gets a recovery waypoint near one side of the gate."""
    gripper_closed_prob: float = bounded(ge=0, le=1)
    """Probability that an episode is flown carrying a grasped object: the gripper closed from the start
    (aperture 0 in the state and the downward view, command +1 in the action), drawn from its own stream
    (`plans.gripper_closed_draw`). The object's mass is not added: the plant is the episode's usual draw."""
    goal_height: list[float] = bounded(length=2, ge=0)
    """Range [lo, hi] of h: the goal hover point is the object's reference point + (0, 0, h)."""
    after_gate_radius: float = bounded(ge=0)
    """Radius of the ball (uniform in its volume) around the nominal after-gate point, m."""
    x0_position: list[float] = bounded(length=3, ge=0)
    """Half-widths of the initial position box around course.start_position (x, y, z), m."""
    x0_velocity: list[float] = bounded(length=3, ge=0)
    """Half-widths of the initial velocity box around rest (x, y, z, world), m/s."""
    x0_yaw_deg: float = bounded(ge=0, le=180)
    """Half-width of the initial yaw range around course.start_yaw_deg, deg."""
    x0_tilt_deg: float = bounded(ge=0, le=45)
    """Half-width of the initial roll and pitch around level, deg."""
    crossing_margin: float = bounded(ge=0)
    """The crossing point is uniform over the opening shrunk by the vehicle radius plus this, m."""
    crossing_tilt_deg: float = bounded(ge=0, lt=60)
    """Half-width of the crossing direction's yaw and pitch away from the gate normal, deg."""
    crossing_lead: float = bounded(gt=0)
    """The path enters and leaves along the crossing direction: waypoints this far before and after the
    crossing point, m."""
    recovery_approach: float = bounded(gt=0)
    """Distance of the recovery waypoint before the gate plane (along -normal), m."""
    recovery_edge_offset: float
    """p_bar_s: offset of the edge point outwards (towards the frame) from the edge of the opening, m."""
    recovery_buffer: float = bounded(ge=0)
    """b: clearance buffer along n_s (pointing away from the frame, into the opening), m."""
    hover_position_tol: float = bounded(gt=0)
    """Acceptance: distance from the goal over the final hover window, m."""
    hover_speed_tol: float = bounded(gt=0)
    """Acceptance: speed over the final hover window, m/s."""
    hover_window_s: float = bounded(ge=0)
    """Acceptance: length of the final window that must hover near the goal, s."""
    collision_substeps: int = bounded(ge=1, le=64)
    """Collision checks at this many points per control interval (linear between samples)."""
    max_attempts_factor: float = bounded(ge=1)
    """A run gives up after ceil(episodes * factor) attempts (acceptance rate collapsed)."""
    write_rejected: bool
    """Also write ``rejected/attempt_NNNNNN.json`` (draws and reason) for rejected attempts."""
    rollouts_per_seed: int = bounded(ge=1)
    """N_s: attempt k flies around seed flight (k // rollouts_per_seed) mod (number of seed flights)."""
    seed_columns: dict[str, str]
    """Seed-flight column names: canonical name (`SEED_COLUMNS`) -> the name in the file / dataset."""
    seed_max_gap_s: float = bounded(gt=0)
    """A seed log with a longer time between two samples (outliers removed) is an error, s; shorter gaps
    are interpolated and reported."""
    seed_max_speed: float = bounded(gt=0)
    """A seed log faster than this between two consecutive (median-filtered) samples jumped: an error, m/s."""
    seed_outlier_m: float = bounded(gt=0)
    """A seed sample this far from the running median of its neighbours is an outlier (dropped), m."""
    seed_outlier_deg: float = bounded(gt=0, le=180)
    """A seed sample whose yaw is this far from the running median is an outlier (dropped), deg."""
    seed_outlier_window_s: float = bounded(gt=0)
    """Length of the running-median window of the outlier and jump checks, s (at least 5 samples)."""
    seed_smoothing_s: float = bounded(ge=0)
    """Standard deviation of the Gaussian smoothing of the resampled seed path, s (0: none)."""
    seed_rest_speed: float = bounded(gt=0)
    """A seed flight is at rest while slower than this ... m/s"""
    seed_rest_s: float = bounded(gt=0)
    """... for at least this long, s: the kept segment runs from its last rest before the gate to its first
    rest after it (the hover)."""
    seed_waypoint_spacing: float = bounded(gt=0)
    """Initial fit waypoints along the seed path every this much arc length, m."""
    seed_fit_tolerance: float = bounded(gt=0)
    """The fitted reference must stay within this of the seed path: waypoints are added at the worst seed
    sample until it does, m."""
    seed_max_waypoints: int = bounded(ge=3)
    """A seed flight needing more fit waypoints than this is an error."""
    appearance: AppearanceConfig
    """Per-episode camera look (`airvla_synth.appearance`), applied by the episodes stage."""
    gate_pose: GatePoseConfig
    """Per-episode gate placement."""

    def validate(self, where) -> None:
        lo, hi = self.goal_height
        if lo > hi:
            raise InputError(f"goal_height must be [lo, hi] with lo <= hi, got {self.goal_height}",
                             *where("goal_height"))
        unknown = sorted(set(self.seed_columns) - set(SEED_COLUMNS))
        if unknown:
            raise InputError(f"unknown seed column {', '.join(unknown)} (known: {', '.join(SEED_COLUMNS)})",
                             *where("seed_columns"))


@dataclass(frozen=True)
class AttemptConfig:
    """What an episode attempt reads (`randomize.attempt`, the trajectory files, the evaluation env's draws):
    the run seed, the seed flight paths that replace the scene's, the randomizer, the disturbance ranges and
    the dynamics and how a frame command is executed (the stages build it from the run config,
    ``Config.attempt``)."""

    seed: int
    """Run seed; attempt k draws from `episode_rng(seed, k)`."""
    seeds: str | list[str] | None
    """Seed flights replacing the scene's ``seeds:`` (`randomize.seeds.seed_paths`); None: the scene's."""
    randomize: RandomizeConfig
    disturbances: DisturbanceConfig
    dynamics: DynamicsConfig
    execution: FrameExecution
    """The frame executor the randomizer flies its episodes through (the env's: `dynamics.executor`)."""
