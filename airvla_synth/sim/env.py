"""`AirvlaEnv`: the synthesizer's closed loop as a gymnasium env that speaks the dataset's schema.

An episode is attempt ``k`` of the run's randomizer: ``reset(seed=k)`` draws its plan with
`randomize.plans.draw_plan` from `episode_rng(config.seed, k)` (perturbed start x0, goal height,
task prompt, ...), exactly as ``airvla-synth trajectories`` draws attempt k; the same generator then
draws the plant and its disturbances (`Disturbances.draw` with the ``disturbances`` section: mass and
k_th scales, wind, gusts, actuation noise, delay) and the per-step gusts and noise. ``reset()``
without a seed takes the next attempt (k + 1; 0 first), so a sequence of resets is deterministic
too. ``options``: ``{"attempt": k}`` (same as seed k), ``{"x0": [10]}`` to start from another state,
``{"aperture": a}`` (default: open, closed for an episode flown carrying, ``randomize.gripper_closed_prob``).

The env speaks the dataset schema the export writes (`AirvlaEnv.schema` =
`export.schema.dataset_schema(config.export, config.image_size)`: the default layout, or with
``export.match`` the matched dataset's names, order, dtypes, image keys and sizes and action meaning).

Observation = one dataset frame at the current instant, made by the export's own code:
``{"pixels": {<camera>: uint8 [H, W, 3]}, "agent_pos": [Ds]}``, one image per camera the schema writes (a
camera mapped to null is absent) at that camera's size, from `airvla_synth.episode.render_views` (body
cameras at ``T_WB @ T_BC``, the drone drawn into the external view, the gripper composited on the downward
one); the state from `DatasetSchema.state_at` (default: x, y, z, yaw, 0, 0, aperture, float32; matched: the
dataset's quantities in its order and dtype, its gripper range). The key names are LeRobot's env convention
(``preprocess_observation`` maps ``pixels/<cam>`` to ``observation.images.<cam>`` and ``agent_pos`` to
``observation.state``); `dataset_frame` maps them to the dataset's own keys.

Action = one dataset action [Da] of the schema: the command to the low-level controller for the next frame,
turned into that frame's setpoint by the inverse of the export's mapping (`sim.setpoint.setpoint_from_action`
over `schema.setpoints_from_actions`: delta or absolute, the gripper command or aperture), clipped to the
action space (``sim.max_step_m``, ``sim.max_step_yaw_deg`` for delta motion; the room and +-pi for absolute;
the gripper's range) and executed for 1 / ``fps`` s by `dynamics.executor.FrameExecutor`, the executor the
randomizer flies its data through: the command limits (``sim.command_limits``), then at every control step
(``control_hz``) the tracking MPC solves towards the frame's setpoint ramp and its command goes through
`dynamics.closed_loop.ClosedLoopPlant` (delay, noise, input bounds, wind and gusts, the drawn plant).

A payload (``sim.payload_kg``, from ``sim.payload_at``: a time or ``grasp``) adds mass to the plant the MPC is
not told about, with the disturbance observer off for the episode; ``sim.close_gripper_at`` closes the gripper by
script (sim/README.md).

The episode ends (terminated) on success (gate passed, then the goal held: `sim.outcome`), a
contact with the room or its solids, divergence (non-finite state, tilt beyond
``simulation.divergence_tilt_deg``, or farther than ``simulation.divergence_m`` from the commanded
setpoint at the end of a frame), an MPC failure or a non-finite action; it is truncated after
``sim.max_episode_s``. Reward: 1 on the success step, else 0. ``info``: is_success, outcome
(`sim.outcome.episode_outcome`, None until the end), gate_passed, gate_passed_time (s from the start, None
before), reached_goal, hover_after_gate, collision,
collided_with, reason, min_frame_clearance, min_clearance, path_length, time, goal_distance, attempt,
action_clipped, command_clipped (the limits changed this step's command), command_clips (so far).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from airvla_synth.appearance.look import draw_look, noise_rng
from airvla_synth.dynamics.closed_loop import ClosedLoopPlant
from airvla_synth.dynamics.disturbances import Disturbances
from airvla_synth.dynamics.executor import FrameExecutor
from airvla_synth.dynamics.mpc import TrackingMPC
from airvla_synth.dynamics.simulate import non_finite_state, too_far_from_reference, too_tilted
from airvla_synth.dynamics.state import ATTITUDE, NX, POSITION
from airvla_synth.episode import FrameStates, render_views
from airvla_synth.export import schema
from airvla_synth.export.names import ANGLES
from airvla_synth.randomize.attempt import draw_attempt, reference_for
from airvla_synth.randomize.plans import EpisodePlan, check_course, gate_move, placed_scene
from airvla_synth.randomize.trajectory_files import GRIPPER_COMMAND_CLOSE, plan_gripper
from airvla_synth.sim.assets import SimAssets
from airvla_synth.sim.outcome import FlightMonitor, episode_outcome, goal_region
from airvla_synth.sim.setpoint import Setpoint, action_for_setpoint, setpoint_from_action
from airvla_synth.splats.edit import ObjectMover

PIXELS = "pixels"
STATE = "agent_pos"
ROOM_MARGIN_M = 1.0
"""The state space's positions: the room's box grown by this much (a terminal state may overshoot a wall)."""

REASONS = ("success", "collision", "diverged", "solver_failure", "invalid_action", "timeout")
"""Why an episode ended (``info["reason"]``; ``collision`` appears as ``collision:<surface>``)."""


class AirvlaEnv(gym.Env):
    """The closed-loop evaluation env of ``config`` (a run `Config`; the ``sim`` section) in ``assets``.

    Construction unpacks the run config into the typed sections the episode reads (``attempt_config``,
    ``dynamics``, ``sim_config``, ``render_config``, ``compositing_config``); nothing after it reads the
    run config. It observes and acts in the dataset schema of ``config`` (`schema.dataset_schema`; module
    docstring).
    ``observe_images``: False leaves the cameras out of the observation (state-only flights, e.g. for
    scripted policies); ``task``: a prompt replacing the episode's drawn one.
    """

    def __init__(self, config, assets: SimAssets, observe_images: bool = True,
                 render_mode: str | None = "rgb_array", task: str | None = None):
        if config.control_hz % config.fps:
            raise ValueError(f"control_hz ({config.control_hz}) must be a multiple of fps ({config.fps})")
        if observe_images and (assets.gaussians is None or assets.library is None):
            raise ValueError("observe_images needs the assets' splat and gripper library")
        self.config = config
        """The run config the env was made from (read at construction only)."""
        self.attempt_config = config.attempt
        self.dynamics = config.dynamics
        self.sim_config = config.sim
        self.render_config = config.render
        self.compositing_config = config.compositing
        self.assets = assets
        self.scene = assets.spec
        check_course(self.scene, config.randomize, config.vehicle.radius)
        self.schema = schema.dataset_schema(config.export, config.image_size)
        self.observe_images = observe_images
        self.render_mode = render_mode
        self.task_override = task
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": config.fps}
        self.frame_dt = 1.0 / config.fps
        self.control_dt = 1.0 / config.control_hz
        self.steps_per_frame = config.control_hz // config.fps
        self.max_episode_steps = int(math.ceil(config.sim.max_episode_s * config.fps - 1e-9))
        self._max_episode_steps = self.max_episode_steps  # the name LeRobot's rollout reads
        self.observation_space = self._observation_space()
        self.action_space = self._action_space()
        self._mpc = TrackingMPC.from_config(config.vehicle, config.mpc)  # one per env: it holds its warm start
        self._attempt = -1
        self._plan: EpisodePlan | None = None
        self._reference = None
        self._done = True
        self._frame_images: dict[str, np.ndarray] | None = None
        self.placed_scene = self.scene
        """The current episode's scene: the gate where its draw put it (``randomize.gate_pose``)."""
        self._room = assets.gaussians
        self._mover = None
        self._look = None
        self._noise: dict[str, np.random.Generator] = {}

    def _place_episode(self, attempt: int) -> None:
        """The episode's placed scene, room (the gate's Gaussians moved) and look (``randomize.appearance``)."""
        pose = self._plan.gate_pose
        self.placed_scene = placed_scene(self.scene, pose)
        if pose and self.assets.gaussians is not None:
            if self._mover is None:
                self._mover = ObjectMover(self.assets.gaussians, self.scene, "gate")
            self._room = self._mover.moved(gate_move(pose))
        else:
            self._room = self.assets.gaussians
        appearance = self.attempt_config.randomize.appearance
        self._look = draw_look(appearance, self.attempt_config.seed, attempt) if appearance.enabled else None
        self._noise = {cam: noise_rng(self.attempt_config.seed, attempt, cam) for cam in self.cameras}

    @property
    def action_meaning(self) -> str:
        """The schema's action meaning: "delta" or "absolute"."""
        return self.schema.action_meaning

    @property
    def cameras(self) -> tuple[str, ...]:
        """The cameras the schema writes (and the observation holds), in its order."""
        return self.schema.cameras

    # ----------------------------------------------------------------------------- spaces
    def _vector_bounds(self, layout: schema.VectorLayout, motion: dict[str, tuple[float, float]]) -> spaces.Box:
        """A Box over ``layout``'s dimensions: ``motion`` bounds per motion quantity, the gripper's range, [-1, 1]
        for pads (always 0; not degenerate)."""
        low, high = [], []
        for quantity in layout.quantities:
            if quantity == "gripper":
                lo, hi = sorted(layout.gripper_range)
            elif quantity == "pad":
                lo, hi = -1.0, 1.0
            else:
                lo, hi = motion[quantity]
            low.append(lo)
            high.append(hi)
        dtype = np.dtype(layout.dtype)
        return spaces.Box(np.array(low, dtype), np.array(high, dtype), (len(low),), dtype)

    def _observation_space(self) -> spaces.Dict:
        room_lo = np.asarray(self.scene.room.min, dtype=float) - ROOM_MARGIN_M
        room_hi = np.asarray(self.scene.room.max, dtype=float) + ROOM_MARGIN_M
        motion = {q: (room_lo[i], room_hi[i]) for i, q in enumerate(("x", "y", "z"))}
        motion.update({"roll": (-np.pi, np.pi), "pitch": (-np.pi / 2, np.pi / 2), "yaw": (-np.pi, np.pi)})
        parts: dict[str, spaces.Space] = {STATE: self._vector_bounds(self.schema.state, motion)}
        if self.observe_images:
            parts[PIXELS] = spaces.Dict({cam: spaces.Box(0, 255, self.schema.image_sizes[cam].shape, np.uint8)
                                         for cam in self.cameras})
        return spaces.Dict(parts)

    def _action_space(self) -> spaces.Box:
        sim = self.sim_config
        if self.action_meaning == "absolute":
            lo, hi = np.asarray(self.scene.room.min, float), np.asarray(self.scene.room.max, float)
            angle = {q: (-np.pi, np.pi) for q in ANGLES}
        else:
            lo, hi = -np.full(3, sim.max_step_m), np.full(3, sim.max_step_m)
            step = float(np.deg2rad(sim.max_step_yaw_deg))
            angle = {q: (-step, step) for q in ANGLES}
        motion = {q: (lo[i], hi[i]) for i, q in enumerate(("x", "y", "z"))}
        return self._vector_bounds(self.schema.action, {**motion, **angle})

    # ----------------------------------------------------------------------------- episode
    @property
    def plan(self) -> EpisodePlan | None:
        """The randomizer's plan of the current episode (x0, goal, waypoints, task, ...)."""
        return self._plan

    @property
    def attempt(self) -> int:
        """The randomizer attempt index of the current episode."""
        return self._attempt

    @property
    def task_description(self) -> str:
        """The episode's language prompt (LeRobot's rollout reads ``task_description``)."""
        if self.task_override:
            return self.task_override
        return self._plan.task if self._plan is not None else self.scene.tasks[0]

    @property
    def task(self) -> str:
        return self.task_description

    @property
    def state(self) -> np.ndarray:
        """The plant state [10] (p, v, q_WB) now."""
        return self._x.copy()

    @property
    def gate_passed(self) -> bool:
        """Whether the current episode has passed the gate so far (`sim.outcome.FlightMonitor`)."""
        return bool(self._monitor.gate_passed)

    @property
    def disturbances(self) -> Disturbances:
        """The plant and disturbance draw of the current episode."""
        return self._disturbances

    def planned_reference(self):
        """The randomizer's reference for this episode (`dynamics.reference.Reference`, planned from the plan's
        `reference_start`: the unperturbed start in track mode; with a seed flight's timing): what the data
        generator tracks. Computed on first use."""
        if self._reference is None:
            self._reference = reference_for(self._plan, self.dynamics)
        return self._reference

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        if "attempt" in options:
            attempt = int(options["attempt"])
        elif seed is not None:
            attempt = int(seed)
        else:
            attempt = self._attempt + 1
        if attempt < 0:
            raise ValueError(f"attempt / seed must be >= 0, got {attempt}")
        self._attempt = attempt
        self._plan, self._disturbances, rng = draw_attempt(self.attempt_config, self.scene, attempt)
        self._place_episode(attempt)
        x0 = np.array(options["x0"] if "x0" in options else self._plan.x0, dtype=float, copy=True).reshape(NX)
        x0[ATTITUDE] /= np.linalg.norm(x0[ATTITUDE])
        self._x0 = x0.copy()
        self._x = x0
        self._reference = None
        aperture, self._command = plan_gripper(self._plan.gripper_closed)  # a carrying episode starts closed
        self._aperture = float(options.get("aperture", aperture))
        self._mpc.reset()
        dynamics = self.dynamics
        if self.sim_config.payload_kg > 0:  # the paper's MPC has no disturbance observer: the payload sags
            dynamics = replace(dynamics, simulation=replace(dynamics.simulation, disturbance_observer_gain=0.0))
        self._plant = ClosedLoopPlant(dynamics, self._mpc, self.max_episode_steps * self.steps_per_frame,
                                      self._disturbances, rng)
        self._executor = FrameExecutor(self.dynamics, self.attempt_config.execution, self._mpc, self._plant)
        self._command_clipped = False
        self._command_clips = 0
        self._setpoint = None
        self._target_aperture = self._aperture
        randomize = self.attempt_config.randomize
        goal = goal_region(self.placed_scene, randomize.goal_height, self._plan.goal, self.sim_config.goal)
        self._monitor = FlightMonitor(self.placed_scene, goal, x0, self.dynamics.vehicle.radius, randomize,
                                      self.control_dt)
        self._frame = 0
        self._reason = ""
        self._done = False
        self._frame_images = None
        self._update_payload()
        obs = self._observe()
        return obs, self._info(action_clipped=False)

    def _update_payload(self) -> None:
        """Add ``sim.payload_kg`` to the plant once its time (``sim.payload_at``) or the grasp has come."""
        sim = self.sim_config
        if sim.payload_kg <= 0 or self._plant.payload_kg > 0:
            return
        due = self._aperture <= 1e-6 if sim.payload_at == "grasp" else self._monitor.time >= sim.payload_at - 1e-9
        if due:
            self._plant.add_payload(sim.payload_kg)

    def step(self, action):
        if self._done:
            raise RuntimeError("the episode has ended: call reset()")
        a = np.asarray(action, dtype=self.action_space.dtype).reshape(-1)
        if a.shape != self.action_space.shape:
            names = ", ".join(self.schema.action.names)
            raise ValueError(f"expected an action {list(self.action_space.shape)} ({names}), "
                             f"got shape {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            self._reason = "invalid_action"
            return self._finish(terminated=True, truncated=False, clipped=False)
        clipped_action = np.clip(a, self.action_space.low, self.action_space.high)
        clipped = bool(np.any(clipped_action != a))
        setpoint = self.setpoint_for(clipped_action)
        position, yaw, limited = self._executor.feasible(self._x, setpoint.position, setpoint.yaw)
        self._command_clipped = limited
        self._command_clips += int(limited)
        self._command = setpoint.gripper_command
        closing = self.sim_config.close_gripper_at
        if closing is not None and self._monitor.time >= closing - 1e-9:
            self._command = GRIPPER_COMMAND_CLOSE  # the scripted close overrides the policy's command
        self._setpoint = Setpoint(position, yaw, self._command)
        self._target_aperture = 0.5 * (1.0 - self._command)
        result = self._executor.fly_frame(self._x, position, yaw, self._after_control_step)
        finite = np.flatnonzero(np.all(np.isfinite(result.x), axis=1))
        if len(finite):
            self._x = result.x[finite[-1]]  # the last finite state (a non-finite one ends the episode)
        if result.reason:
            self._reason = result.reason
        elif too_far_from_reference(self._x, position, self.dynamics.simulation.divergence_m, self._monitor.time):
            self._reason = "diverged"
        self._frame += 1
        if self._reason:
            return self._finish(terminated=True, truncated=False, clipped=clipped)
        if self._frame >= self.max_episode_steps:
            self._reason = "timeout"
            return self._finish(terminated=False, truncated=True, clipped=clipped)
        obs = self._observe()
        return obs, 0.0, False, False, self._info(action_clipped=clipped)

    def _after_control_step(self, x_prev: np.ndarray, x_next: np.ndarray) -> str:
        """Account for one control step (gripper, `FlightMonitor`); the reason it ends the episode, "" if none: a
        non-finite state (diverged; the monitor never sees it), a contact (a collision stays one when the tilt
        limit trips in the same step), the tilt limit (diverged), success."""
        t = self._monitor.time + self.control_dt
        if non_finite_state(x_next, t):
            return "diverged"
        max_change = self.sim_config.gripper_rate * self.control_dt
        self._aperture += float(np.clip(self._target_aperture - self._aperture, -max_change, max_change))
        self._monitor.update(x_prev, x_next)
        self._update_payload()
        if self._monitor.collision:
            return f"collision:{self._monitor.collided_with}"
        if too_tilted(x_next, self.dynamics.simulation.divergence_tilt_deg, t):
            return "diverged"
        if self._monitor.success:
            return "success"
        return ""

    def _finish(self, terminated: bool, truncated: bool, clipped: bool):
        self._done = True
        obs = self._observe()
        reward = 1.0 if self._reason == "success" else 0.0
        return obs, reward, terminated, truncated, self._info(action_clipped=clipped)

    # ----------------------------------------------------------------------------- observations
    def _dataset_state(self) -> np.ndarray:
        """The dataset state [Ds] now (the schema's quantities and dtype)."""
        return self.schema.state_at(self._x[None, POSITION], self._x[None, ATTITUDE], np.array([self._aperture]))[0]

    def pose(self) -> dict[str, np.ndarray]:
        """The motion quantities [1] (x, y, z, roll, pitch, yaw) now as the dataset state holds them (rounded to
        its dtype): what an action is relative to (`DatasetSchema.pose_at`)."""
        return self.schema.pose_at(self._x[None, POSITION], self._x[None, ATTITUDE])

    @property
    def command(self) -> Setpoint | None:
        """The frame command the last step executed (after the command limits; None before the first step)."""
        return self._setpoint

    def current_setpoint(self) -> Setpoint:
        """The pose now (as the dataset state holds it) and the gripper command now, as a `Setpoint`."""
        now = self.pose()
        return Setpoint(np.array([now[q][0] for q in ("x", "y", "z")]), float(now["yaw"][0]), float(self._command))

    def setpoint_for(self, action: np.ndarray) -> Setpoint:
        """The setpoint a dataset action [Da] names from the current state (the inverse of the export's mapping)."""
        return setpoint_from_action(self.schema, self.pose(), action, self._command)

    def action_for(self, setpoint: Setpoint) -> np.ndarray:
        """The dataset action [Da] that names ``setpoint`` from the current state (the export's mapping)."""
        return action_for_setpoint(self.schema, self.pose(), setpoint)

    def frame_states(self) -> FrameStates:
        """The current instant as the one-frame `FrameStates` the export renders."""
        return FrameStates(t=np.array([self._monitor.time]), p=self._x[None, POSITION].copy(),
                           q=self._x[None, ATTITUDE].copy(),
                           aperture=np.array([self._aperture]), command=np.array([self._command]))

    def _render_frame(self) -> dict[str, np.ndarray]:
        look = self._look
        sensor = None if look is None else (lambda cam, img: look.apply(img, self._noise[cam]))
        views = render_views(self.render_config, self.compositing_config,
                             self.scene if look is None else look.rig_spec(self.scene), self._room,
                             self.frame_states(), self.assets.library, self.schema.image_sizes, sensor=sensor)
        return {cam: views.images[cam][0] for cam in self.cameras}

    def _observe(self) -> dict[str, Any]:
        obs: dict[str, Any] = {STATE: self._dataset_state()}
        if self.observe_images:
            self._frame_images = self._render_frame()
            obs[PIXELS] = {cam: img.copy() for cam, img in self._frame_images.items()}
        return obs

    def _info(self, action_clipped: bool) -> dict[str, Any]:
        m = self._monitor
        return {
            "is_success": self._reason == "success",
            "gate_passed": bool(m.gate_passed),
            "gate_passed_time": m.gate_passed_time,
            "reached_goal": bool(m.reached_goal),
            "hover_after_gate": bool(m.hover_after_gate),
            "outcome": episode_outcome(self._reason, m),
            "collision": bool(m.collision),
            "collided_with": m.collided_with,
            "reason": self._reason,
            "min_frame_clearance": float(m.min_frame_clearance),
            "min_clearance": float(m.min_clearance),
            "path_length": float(m.path_length),
            "time": float(m.time),
            "goal_distance": float(m.goal_distance),
            "attempt": int(self._attempt),
            "action_clipped": bool(action_clipped),
            "command_clipped": bool(self._command_clipped),
            "command_clips": int(self._command_clips),
        }

    def render(self) -> np.ndarray | None:
        """The schema's views of the current frame side by side in its camera order (default: external | forward |
        downward), uint8 [H, sum W, 3]; a view lower than the highest is padded with black below."""
        if self.render_mode != "rgb_array":
            return None
        images = self._frame_images if self._frame_images is not None else self._render_frame()
        views = [images[cam] for cam in self.cameras]
        height = max(v.shape[0] for v in views)
        views = [np.pad(v, ((0, height - v.shape[0]), (0, 0), (0, 0))) for v in views]
        return np.concatenate(views, axis=1)

    @property
    def path(self) -> np.ndarray:
        """Flown positions [n, 3] at the control instants of this episode."""
        return self._monitor.path


def dataset_frame(observation: dict[str, Any], keys: schema.DatasetKeys) -> dict[str, np.ndarray]:
    """An env observation under the dataset's keys (``keys``: the schema's, `AirvlaEnv.schema.keys`)."""
    frame = {keys.state: observation[STATE]}
    for cam, image in observation.get(PIXELS, {}).items():
        frame[keys.images[cam]] = image
    return frame


ENV_ID = "airvla_synth/Airvla-v0"
"""The gymnasium id: ``gymnasium.make(ENV_ID, config=..., assets=...)``."""
if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point="airvla_synth.sim.env:AirvlaEnv", disable_env_checker=True)

__all__ = ["ENV_ID", "AirvlaEnv", "PIXELS", "REASONS", "STATE", "dataset_frame"]
