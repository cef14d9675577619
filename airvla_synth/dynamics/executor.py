"""What the low-level controller does with one frame's command: the one executor of the data and the env.

A frame command is the pose the vehicle is asked to be at one frame later: a position (world m) and a yaw
(rad). The executor turns it into what the tracking MPC follows over the frame and flies that frame:

1. `CommandLimits.filter` (``sim.command_limits``, on by default): the command is made feasible from the
   measured state x [10]. Its velocity u = (target - p) / (kappa T) (T = 1 / fps; kappa =
   `steady_step_ratio`, 1.91 at the defaults: the steady speed whose ramp fit the step is, since the ramp
   coasts on after the frame) is kept within ``acceleration`` x T of the measured velocity, then within
   ``speed``; the yaw change within ``yaw_rate`` x T. The limits are the ones the reference planner
   holds its references to (`CommandLimits.from_dynamics`): speed ``reference.v_max /
   reference.limit_margin`` (above it the planner re-times a segment); acceleration: what the thrust its
   feasibility check allows (``vehicle.thrust_max`` less ``1 - limit_margin`` of the thrust range, x
   ``k_th`` / ``mass``) gives upwards, less gravity (10.2 m/s^2 at the defaults: the weakest direction);
   yaw rate ``limit_margin x vehicle.rate_max[2]``. The limits bound the command, not the flown speed:
   under a steady far command the vehicle, tracking ramps that coast on, flies up to ~1.7 x ``speed``
   (1.9 m/s measured).
2. `SetpointRamp`: from the measured position and yaw to the (filtered) target over T at constant velocity,
   then coasting with time constant ``sim.setpoint_coast_s``.
3. `FrameExecutor.fly_frame`: at each of the frame's control steps (``control_hz / fps``) the MPC solves
   towards the ramp's window and its command goes through `ClosedLoopPlant` (delay, noise, the drawn plant,
   wind and gusts).

The randomizer flies its episodes through this executor (`fly_frames`, the `RampFitExpert` turning the
planned reference into frame commands) and the evaluation env executes every dataset action through it
(`airvla_synth.sim.env`), so a dataset action is exactly the command that was executed, and replaying an
episode's actions from its start under its plant and disturbance draws flies the same path.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.dynamics.closed_loop import ClosedLoopPlant
from airvla_synth.dynamics.config import DynamicsConfig, FrameExecution, MPCConfig
from airvla_synth.dynamics.disturbances import Disturbances
from airvla_synth.dynamics.mpc import TrackingMPC
from airvla_synth.dynamics.reference import Reference, ReferenceClock
from airvla_synth.dynamics.simulate import Exit, ExitStatus, Rollout, diverged, tracking_metrics
from airvla_synth.dynamics.state import ATTITUDE, NU, NX, POSITION, VELOCITY
from airvla_synth.geometry import GRAVITY

CLIP_TOLERANCE = 1e-6
"""A command beyond a limit by less than this fraction of it is left as it is (a filtered command, rounded
to a dataset's dtype, passes the filter again unchanged)."""


@dataclass(frozen=True)
class CommandLimits:
    """Feasible frame commands: the command's velocity u (`steady_step_ratio`) at most ``acceleration`` (m/s^2) x
    the frame time from the measured velocity and at most ``speed`` (m/s); the yaw rate at most ``yaw_rate``
    (rad/s)."""

    speed: float
    acceleration: float
    yaw_rate: float

    @staticmethod
    def from_dynamics(dynamics: DynamicsConfig) -> CommandLimits:
        """The reference planner's limits (module docstring): the speed it re-times above, the acceleration its
        thrust check allows upwards (the weakest direction) and its yaw-rate check."""
        ref, veh = dynamics.reference, dynamics.vehicle
        m = ref.limit_margin
        thrust_hi = veh.thrust_max - (1.0 - m) * (veh.thrust_max - veh.thrust_min)
        return CommandLimits(speed=ref.v_max / m, acceleration=thrust_hi * veh.k_th / veh.mass - GRAVITY,
                             yaw_rate=m * float(veh.rate_max[2]))

    def filter(self, x: np.ndarray, position: np.ndarray, yaw: float, frame_dt: float,
               step_ratio: float) -> tuple[np.ndarray, float, bool]:
        """(position [3], yaw, clipped): the command ``position`` / ``yaw`` from state ``x`` [10] made feasible
        over one frame of ``frame_dt`` s: its velocity u = step / (``step_ratio`` x frame_dt) kept within
        ``acceleration`` x frame_dt of the measured velocity, then within ``speed``; the yaw change within
        ``yaw_rate`` x frame_dt; ``clipped`` when a limit changed it."""
        x = np.asarray(x, dtype=float)
        p, v = x[POSITION], x[VELOCITY]
        target = np.asarray(position, dtype=float)
        scale = step_ratio * frame_dt
        velocity = (target - p) / scale
        clipped = False
        change = velocity - v
        bound = self.acceleration * frame_dt
        norm = float(np.linalg.norm(change))
        if norm > bound * (1.0 + CLIP_TOLERANCE):
            velocity = v + change * (bound / norm)
            clipped = True
        speed = float(np.linalg.norm(velocity))
        if speed > self.speed * (1.0 + CLIP_TOLERANCE):
            velocity = velocity * (self.speed / speed)
            clipped = True
        if clipped:
            target = p + velocity * scale
        yaw_now = float(geo.yaw_from_quat(x[ATTITUDE]))
        dyaw = float(geo.wrap_angle(float(yaw) - yaw_now))
        yaw_bound = self.yaw_rate * frame_dt
        out_yaw = float(yaw)
        if abs(dyaw) > yaw_bound * (1.0 + CLIP_TOLERANCE):
            out_yaw = yaw_now + math.copysign(yaw_bound, dyaw)
            clipped = True
        return target, out_yaw, clipped


@dataclass(frozen=True)
class SetpointRamp:
    """The reference of one frame: from ``start_position`` / ``start_yaw`` (at tau = 0) to the setpoint
    at tau = ``duration``, then coasting with time constant ``coast_s``. tau: seconds since the frame began."""

    start_position: np.ndarray
    start_yaw: float
    velocity: np.ndarray
    """[3] m/s along the ramp."""
    yaw_rate: float
    """rad/s along the ramp."""
    duration: float
    coast_s: float

    @staticmethod
    def between(x: np.ndarray, position: np.ndarray, yaw: float, duration: float, coast_s: float) -> SetpointRamp:
        """The ramp from the measured state ``x`` [10] (p, v, q_WB) to ``position`` [3] / ``yaw`` in ``duration`` s."""
        if coast_s < 0:
            raise ValueError(f"coast_s must be >= 0, got {coast_s}")
        x = np.asarray(x, dtype=float)
        yaw_now = float(geo.yaw_from_quat(x[ATTITUDE]))
        target_yaw = yaw_now + float(geo.wrap_angle(float(yaw) - yaw_now))
        return SetpointRamp(start_position=x[POSITION].copy(), start_yaw=yaw_now,
                            velocity=(np.asarray(position, float) - x[POSITION]) / duration,
                            yaw_rate=(target_yaw - yaw_now) / duration, duration=float(duration),
                            coast_s=float(coast_s))

    def sample(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(positions [n, 3], velocities [n, 3], yaws [n], yaw rates [n]) at times ``tau`` [n]."""
        tau = np.asarray(tau, dtype=float).reshape(-1)
        after = np.maximum(tau - self.duration, 0.0)
        if self.coast_s > 0:
            decay = np.exp(-after / self.coast_s)
            travel = np.minimum(tau, self.duration) + self.coast_s * (1.0 - decay)
        else:
            decay = np.zeros_like(tau)
            travel = np.minimum(tau, self.duration)
        speed = np.where(tau < self.duration, 1.0, decay)
        p = self.start_position + travel[:, None] * self.velocity
        v = speed[:, None] * self.velocity
        return p, v, self.start_yaw + travel * self.yaw_rate, speed * self.yaw_rate

    def window(self, tau: float, steps: int, dt: float, hover_thrust: float) -> tuple[np.ndarray, np.ndarray]:
        """MPC reference window from ``tau``: states [steps + 1, 10] (p, v, level attitude at the yaw) and
        inputs [steps, 4] (``hover_thrust``, body rates (0, 0, yaw rate)) at tau + j dt."""
        p, v, yaw, yaw_rate = self.sample(tau + dt * np.arange(steps + 1))
        x_ref = np.concatenate([p, v, geo.quat_from_yaw(yaw)], axis=1)
        u_ref = np.zeros((steps, 4))
        u_ref[:, 0] = hover_thrust
        u_ref[:, 3] = yaw_rate[:steps]
        return x_ref, u_ref


def ramp_fraction(lookahead: np.ndarray, frame_dt: float, coast_s: float) -> np.ndarray:
    """g(tau) [n]: the fraction of a frame's commanded step that the setpoint ramp has covered ``lookahead``
    [n] s after the frame began (1 at the frame's end, up to 1 + coast_s / frame_dt while coasting)."""
    unit = SetpointRamp(start_position=np.zeros(3), start_yaw=0.0, velocity=np.full(3, 1.0 / frame_dt),
                        yaw_rate=1.0 / frame_dt, duration=frame_dt, coast_s=coast_s)
    return unit.sample(np.asarray(lookahead, dtype=float))[0][:, 0]


def steady_step_ratio(frame_dt: float, coast_s: float, sample_dt: float, samples: int) -> float:
    """kappa: the step the ramp fit commands for a steady motion at velocity v, over v x frame_dt:
    sum_j g_j t_j / (frame_dt sum_j g_j^2) over the look-ahead t_j = j x ``sample_dt``, j = 1 .. ``samples``
    (`ramp_fraction` g). A command's velocity is its step / (kappa frame_dt): the steady velocity it stands for
    (the ramp itself runs faster, because it coasts out after one frame); kappa = 1.91 at the defaults."""
    t = sample_dt * np.arange(1, samples + 1)
    g = ramp_fraction(t, frame_dt, coast_s)
    return float(g @ t / (frame_dt * (g @ g)))


class RampFitExpert:
    """Frame commands that track a planned ``reference``: the reference time is the MPC's resynchronised clock
    (`ReferenceClock`, at the frame instants) and the command of each frame is the one whose setpoint ramp is
    the least-squares fit of the reference over the next ``horizon_s`` (sampled every ``mpc.dt``), per axis and
    for the yaw. The ramp is linear in the commanded step, so the fit is closed form: step = sum_j g_j (r_j - p)
    / sum_j g_j^2 with g_j the fraction of the step the ramp has covered at look-ahead j (`ramp_fraction`)."""

    def __init__(self, reference: Reference, fps: int, mpc: MPCConfig, coast_s: float, horizon_s: float):
        self.reference = reference
        self.frame_dt = 1.0 / fps
        self.sample_dt = float(mpc.dt)
        self.samples = max(1, int(round(horizon_s / self.sample_dt)))
        self.gain = ramp_fraction(self.sample_dt * np.arange(1, self.samples + 1), self.frame_dt, coast_s)
        self.clock = ReferenceClock.from_config(mpc)
        self._t = 0.0

    @property
    def tau(self) -> float | None:
        """The reference time (s) the last command was fitted from."""
        return self.clock.tau

    def __call__(self, position: np.ndarray, yaw: float) -> tuple[np.ndarray, float]:
        """The next frame command (position [3], yaw) from the pose ``position`` / ``yaw`` now."""
        position = np.asarray(position, dtype=float)
        tau = self.clock(position, self.reference, self._t)
        self._t += self.frame_dt
        return self.fit(tau, position, yaw)

    def fit(self, tau: float, position: np.ndarray, yaw: float) -> tuple[np.ndarray, float]:
        """The command (position [3], yaw) whose ramp from ``position`` / ``yaw`` best fits the reference from
        reference time ``tau`` (s) over the horizon (the class docstring's closed form)."""
        position = np.asarray(position, dtype=float)
        x_ref, _ = self.reference.window(tau, self.samples, self.sample_dt)
        targets = x_ref[1:]
        ref_yaw = np.array([geo.yaw_from_quat(q) for q in targets[:, ATTITUDE]])
        yaw_err = geo.wrap_angle(ref_yaw - yaw)
        g = self.gain
        step = (g[:, None] * (targets[:, POSITION] - position)).sum(axis=0) / float(g @ g)
        return position + step, float(yaw) + float(g @ yaw_err) / float(g @ g)


@dataclass(frozen=True)
class FrameResult:
    """One flown frame: the states after each control step [n, 10], the MPC commands [n, 4] and what acted
    (`PlantStep` u [n, 4], f_ext [n, 3]); ``reason``: why it stopped early ("" when it flew the whole frame)."""

    x: np.ndarray
    u_command: np.ndarray
    u: np.ndarray
    f_ext: np.ndarray
    reason: str


class FeasibleCommand:
    """Step 1 of the executor (module docstring): a frame command made feasible from the measured state, with
    ``dynamics``' limits (`CommandLimits.from_dynamics`) when ``execution.command_limits`` is on."""

    def __init__(self, dynamics: DynamicsConfig, execution: FrameExecution):
        self.frame_dt = 1.0 / execution.fps
        self.limits = CommandLimits.from_dynamics(dynamics) if execution.command_limits else None
        self.step_ratio = steady_step_ratio(self.frame_dt, execution.coast_s, dynamics.mpc.dt, dynamics.mpc.horizon)
        """kappa (`steady_step_ratio`) of the MPC's horizon: a command's velocity is step / (kappa frame_dt)."""

    def __call__(self, x: np.ndarray, position: np.ndarray, yaw: float) -> tuple[np.ndarray, float, bool]:
        """(position [3], yaw, clipped): ``position`` / ``yaw`` from state ``x`` [10] through the limits (when
        on); ``clipped``: they changed it."""
        if self.limits is None:
            return np.asarray(position, dtype=float), float(yaw), False
        return self.limits.filter(x, position, yaw, self.frame_dt, self.step_ratio)


def expert_command(reference: Reference, x: np.ndarray, dynamics: DynamicsConfig,
                   execution: FrameExecution) -> tuple[np.ndarray, float, bool]:
    """The first frame command of the data's expert flying ``reference`` from state ``x`` [10] (what `fly_frames`
    executes over its first frame): the `RampFitExpert` over the MPC's horizon at episode time 0, made feasible
    (`FeasibleCommand`). Returns (position [3] world m, yaw rad, clipped)."""
    x = np.asarray(x, dtype=float)
    expert = RampFitExpert(reference, execution.fps, dynamics.mpc, execution.coast_s,
                           dynamics.mpc.horizon * dynamics.mpc.dt)
    position, yaw = expert(x[POSITION], float(geo.yaw_from_quat(x[ATTITUDE])))
    return FeasibleCommand(dynamics, execution)(x, position, yaw)


class FrameExecutor:
    """Executes frame commands (module docstring) with ``mpc`` on ``plant`` at ``dynamics.control_hz``."""

    def __init__(self, dynamics: DynamicsConfig, execution: FrameExecution, mpc: TrackingMPC, plant: ClosedLoopPlant):
        if dynamics.control_hz % execution.fps:
            raise ValueError(f"control_hz ({dynamics.control_hz}) must be a multiple of fps ({execution.fps})")
        self.execution = execution
        self.frame_dt = 1.0 / execution.fps
        self.control_dt = 1.0 / dynamics.control_hz
        self.steps_per_frame = dynamics.control_hz // execution.fps
        self.command = FeasibleCommand(dynamics, execution)
        self.mpc = mpc
        self.plant = plant

    @property
    def limits(self) -> CommandLimits | None:
        """The command limits (None: ``sim.command_limits`` off)."""
        return self.command.limits

    @property
    def step_ratio(self) -> float:
        """kappa (`steady_step_ratio`) of the MPC's horizon: a command's velocity is step / (kappa frame_dt)."""
        return self.command.step_ratio

    def feasible(self, x: np.ndarray, position: np.ndarray, yaw: float) -> tuple[np.ndarray, float, bool]:
        """The command the controller executes from state ``x`` (`FeasibleCommand`)."""
        return self.command(x, position, yaw)

    def fly_frame(self, x: np.ndarray, position: np.ndarray, yaw: float,
                  stop: Callable[[np.ndarray, np.ndarray], str] | None = None) -> FrameResult:
        """Fly one frame from state ``x`` [10] towards the (already feasible) command ``position`` / ``yaw``;
        ``stop(x_prev, x_next)`` after each control step returns a reason to stop ("" to go on)."""
        ramp = SetpointRamp.between(x, position, yaw, self.frame_dt, self.execution.coast_s)
        mpc = self.mpc
        xs, cmds, us, fs = [], [], [], []
        reason = ""
        for j in range(self.steps_per_frame):
            window = ramp.window(j * self.control_dt, mpc.horizon, mpc.dt, mpc.quadrotor.hover_thrust)
            command = mpc.solve(x, window, elapsed=self.control_dt)
            if mpc.last_status != "ok":
                reason = "solver_failure"
                break
            acted = self.plant.apply(x, command)
            x_prev, x = x, acted.x
            xs.append(x)
            cmds.append(command)
            us.append(acted.u)
            fs.append(acted.f_ext)
            if stop is not None:
                reason = stop(x_prev, x)
                if reason:
                    break
        n = len(xs)
        return FrameResult(x=np.array(xs).reshape(n, NX), u_command=np.array(cmds).reshape(n, NU),
                           u=np.array(us).reshape(n, NU), f_ext=np.array(fs).reshape(n, 3), reason=reason)


class _DivergenceCheck:
    """`simulate.diverged` after each control step of a frame against the reference positions ``p_ref`` [n, 3]
    of its steps; the frame starts at ``t0`` s."""

    def __init__(self, p_ref: np.ndarray, sim, t0: float, dt: float):
        self.p_ref, self.sim, self.t0, self.dt = p_ref, sim, t0, dt
        self.step = 0
        self.exit: Exit | None = None

    def __call__(self, x_prev: np.ndarray, x_next: np.ndarray) -> str:
        self.exit = diverged(x_next, self.p_ref[self.step], self.sim, self.t0 + (self.step + 1) * self.dt)
        self.step += 1
        return self.exit.reason if self.exit else ""


def frame_count(reference: Reference, fps: int) -> int:
    """Frames flown along ``reference`` (course and hover): its duration x fps, rounded down."""
    return int(math.floor(float(reference.t[-1]) * fps + 1e-9))


def fly_frames(x0: np.ndarray, reference: Reference, dynamics: DynamicsConfig, execution: FrameExecution,
               mpc: TrackingMPC, rng: np.random.Generator | None = None, *,
               disturbances: Disturbances | None = None):
    """Fly ``reference`` from x0 [10] one frame command at a time (`RampFitExpert` over the MPC's horizon,
    ``mpc.horizon x mpc.dt``), each through `FrameExecutor`: the data's flight. Returns a
    `dynamics.simulate.Rollout` whose ``setpoint`` [T, 4] (x, y, z, yaw wrapped to [-pi, pi)) holds, at each
    control instant, the command executed over the frame it belongs to (the last instant: its own pose) and
    ``command_clipped`` [T] whether the limits changed it. ``x_ref`` is the planned reference at the expert's
    clock; the exits are `simulate.fly`'s (solver failure; non-finite, too far from that reference, too tilted).
    """
    sim = dynamics.simulation
    mpc.reset()
    frames = frame_count(reference, execution.fps)
    spf = dynamics.control_hz // execution.fps
    plant = ClosedLoopPlant(dynamics, mpc, frames * spf, disturbances, rng)
    executor = FrameExecutor(dynamics, execution, mpc, plant)
    expert = RampFitExpert(reference, execution.fps, dynamics.mpc, execution.coast_s,
                           dynamics.mpc.horizon * dynamics.mpc.dt)
    x = np.asarray(x0, dtype=float).copy()
    x[ATTITUDE] /= np.linalg.norm(x[ATTITUDE])
    xs, cmds, us, fs, refs, taus, setpoints, clips = [x], [], [], [], [], [], [], []
    ended = Exit(ExitStatus.OK, "")
    dt = 1.0 / dynamics.control_hz
    for k in range(frames):
        position, yaw = expert(x[POSITION], float(geo.yaw_from_quat(x[ATTITUDE])))
        position, yaw, clipped = executor.feasible(x, position, yaw)
        tau = float(expert.tau)
        window, _ = reference.window(tau, spf, dt)
        check = _DivergenceCheck(window[1:, POSITION], sim, k * spf * dt, dt)
        result = executor.fly_frame(x, position, yaw, check)
        n = len(result.x)
        xs.extend(result.x)
        cmds.extend(result.u_command)
        us.extend(result.u)
        fs.extend(result.f_ext)
        refs.extend(window[:n])
        taus.extend(tau + dt * np.arange(n))
        setpoints.extend([[*position, float(geo.wrap_angle(yaw))]] * n)
        clips.extend([clipped] * n)
        if n:
            x = result.x[-1]
        if result.reason == "solver_failure":
            ended = Exit(ExitStatus.SOLVER_FAILURE, f"QP failed at t = {(len(xs) - 1) * dt:.2f} s: {mpc.last_status}")
            break
        if result.reason:
            ended = check.exit
            break
    final_tau = min(float(taus[-1]) + dt, float(reference.t[-1])) if taus else 0.0
    refs.append(reference.window(final_tau, 1, dt)[0][0])
    taus.append(final_tau)
    last = xs[-1]
    setpoints.append([*last[POSITION], float(geo.wrap_angle(geo.yaw_from_quat(last[ATTITUDE])))])
    clips.append(False)
    n = len(xs)
    x_arr = np.array(xs)
    t_arr = np.arange(n) * dt
    x_ref = np.array(refs)
    idx = np.clip(np.round(np.array(taus) / reference.dt).astype(int), 0, len(reference.u) - 1)
    u_ref = reference.u[idx]
    clock_idx = np.clip(np.arange(n), 0, len(reference.t) - 1)
    quad = plant.quadrotor
    u_arr = np.array(us).reshape(-1, NU)
    metrics = tracking_metrics(x_arr, x_ref, reference.x[clock_idx], u_arr, quad)
    clipped_frames = int(sum(1 for j in range(0, n - 1, spf) if clips[j]))
    metrics.update({
        "qp_fallbacks": int(mpc.fallbacks),
        "reference_feasible": bool(reference.feasible),
        "duration_s": float(t_arr[-1]),
        "frames": frames,
        "command_clipped_frames": clipped_frames,
        "disturbances": {**asdict(plant.disturbances), "mpc_mass": mpc.quadrotor.mass, "mpc_k_th": mpc.quadrotor.k_th,
                         "observer_gain": sim.disturbance_observer_gain,
                         "force_estimate": plant.force_estimate.tolist()},
    })
    return Rollout(t=t_arr, x=x_arr, u=u_arr, f_ext=np.array(fs).reshape(-1, 3), x_ref=x_ref, u_ref=u_ref,
                   t_ref=np.array(taus), status=ended.status, reason=ended.reason, metrics=metrics,
                   vehicle=quad.limits(), u_command=np.array(cmds).reshape(-1, NU), disturbances=plant.disturbances,
                   setpoint=np.array(setpoints), command_clipped=np.array(clips, dtype=bool))
