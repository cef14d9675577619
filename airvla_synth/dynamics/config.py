"""Config sections of the dynamics stage (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from airvla_synth.errors import InputError
from airvla_synth.typed_yaml import bounded


@dataclass(frozen=True)
class VehicleConfig:
    """Quadrotor parameters: mass (kg), k_th (N at full normalised thrust), thrust bounds
    (normalised, [0, 1]), body-rate limits (rad/s, per axis), collision radius (m)."""

    mass: float = bounded(gt=0)
    k_th: float = bounded(gt=0)
    thrust_min: float = bounded(ge=0, le=1)
    thrust_max: float = bounded(ge=0, le=1)
    rate_max: list[float] = bounded(length=3, gt=0)
    radius: float = bounded(gt=0)

    def validate(self, where) -> None:
        if self.thrust_min >= self.thrust_max:
            raise InputError("thrust_min must be below thrust_max", *where("thrust_min"))
        if self.mass * 9.81 >= self.k_th * self.thrust_max:
            raise InputError(f"k_th * thrust_max ({self.k_th * self.thrust_max} N) cannot lift mass "
                             f"{self.mass} kg", *where("k_th"))


@dataclass(frozen=True)
class ReferenceConfig:
    """Reference generation.

    Time allocation per segment from a trapezoidal speed profile with ``v_max`` (m/s) and
    ``a_max`` (m/s^2), at least ``min_segment_s`` (s); segments whose samples exceed
    ``limit_margin`` x the vehicle's thrust or rate limits are stretched by ``retime_factor``
    up to ``max_retimes`` times. ``hover_s``: hover appended at the goal (s).
    """

    v_max: float = bounded(gt=0)
    a_max: float = bounded(gt=0)
    min_segment_s: float = bounded(gt=0)
    hover_s: float = bounded(ge=0)
    limit_margin: float = bounded(gt=0, le=1)
    retime_factor: float = bounded(gt=1)
    max_retimes: int = bounded(ge=0)


@dataclass(frozen=True)
class MPCWeights:
    """Diagonal weights of the tracking cost (per stage; terminal = ``terminal`` x the state weights).

    position (1/m^2), velocity (s^2/m^2), attitude on 2 vec(q_ref^-1 q) (~ the rotation vector, 1/rad^2),
    thrust on f_th - f_th_ref, rates on omega - omega_ref (s^2/rad^2).
    """

    position: list[float] = bounded(length=3, ge=0)
    velocity: list[float] = bounded(length=3, ge=0)
    attitude: list[float] = bounded(length=3, ge=0)
    thrust: float = bounded(gt=0)
    rates: list[float] = bounded(length=3, gt=0)
    terminal: float = bounded(ge=0)


@dataclass(frozen=True)
class MPCConfig:
    """Tracking MPC: ``horizon`` steps of ``dt`` s (multiple shooting, RK4 with
    ``integrator_substeps``), Gauss-Newton SQP-RTI (``sqp_iterations`` per control step, more
    (``initial_iterations``) on a cold start), QP solver HPIPM (through
    casadi.conic) in ``hpipm_mode`` with at most ``qp_iter_max`` interior-point iterations (a QP it
    cannot finish is retried once in HPIPM's "robust" mode with 4x the iterations).
    The reference window is resynchronised to the reference sample nearest the drone (searched within
    +-``resync_search_s`` of the running reference clock) when that sample is closer than the clock's
    by more than ``resync_tolerance_m``: forward at once, backward no faster than a clock slowed to
    ``resync_min_rate`` x real time. ``codegen``: compile the
    QP-building function with gcc once per machine (cached; ~10x faster to evaluate, ~30 s to build)."""

    horizon: int = bounded(ge=2)
    dt: float = bounded(gt=0)
    integrator_substeps: int = bounded(ge=1)
    weights: MPCWeights
    hpipm_mode: Literal["speed_abs", "speed", "balance", "robust"]
    qp_iter_max: int = bounded(ge=1)
    sqp_iterations: int = bounded(ge=1)
    initial_iterations: int = bounded(ge=1)
    resync_search_s: float = bounded(ge=0)
    resync_min_rate: float = bounded(ge=0, le=1)
    resync_tolerance_m: float = bounded(ge=0)
    codegen: bool


@dataclass(frozen=True)
class SimulationConfig:
    """Closed-loop simulation: RK4 integration ``substeps`` per control step. A rollout ends as
    "diverged" when the position is farther than ``divergence_m`` from the reference or the tilt
    exceeds ``divergence_tilt_deg``. ``mpc_knows_params``: the MPC predicts with the plant's mass
    and k_th (true) or with the nominal ``vehicle`` values (false: a payload the controller was not
    told about; no integral action, so a 10 % mass error leaves a steady offset of ~1-2 cm without
    the observer). ``disturbance_observer_gain`` in [0, 1] (0 = off): each control step moves the
    MPC's external-force estimate this fraction towards the force that explains the last step's
    velocity prediction error (offset-free tracking under wind or an unknown payload). What
    disturbs the plant is not here but in `DisturbanceConfig` (drawn per rollout)."""

    substeps: int = bounded(ge=1)
    divergence_m: float = bounded(gt=0)
    divergence_tilt_deg: float = bounded(gt=0, le=180)
    mpc_knows_params: bool
    disturbance_observer_gain: float = bounded(ge=0, le=1)


@dataclass(frozen=True)
class DisturbanceConfig:
    """Ranges of the per-rollout plant and disturbance draw (`airvla_synth.dynamics.disturbances`).

    ``[lo, hi]`` pairs are uniform ranges (lo = hi: a fixed value). Plant mass = vehicle mass x
    U(``mass_scale``), k_th = vehicle k_th x U(``k_th_scale``) (the MPC keeps the nominal vehicle
    unless ``simulation.mpc_knows_params``); mean wind force ~ U(-w, w) per world axis with w =
    ``wind_mean_n`` (N); gusts: a first-order Gauss-Markov (Ornstein-Uhlenbeck) force per world axis
    with stationary std ~ U(``gust_std_n``) (N) and correlation time ~ U(``gust_time_constant_s``)
    (s); Gaussian ``actuation_noise`` std per input (f_th, omega_B rad/s), drawn per control step;
    command delay ~ U{``delay_steps``} whole control steps. ``enabled: false``: the nominal plant,
    no wind, noise or delay (nothing drawn)."""

    enabled: bool
    mass_scale: list[float] = bounded(length=2, gt=0)
    k_th_scale: list[float] = bounded(length=2, gt=0)
    wind_mean_n: list[float] = bounded(length=3, ge=0)
    gust_std_n: list[float] = bounded(length=2, ge=0)
    gust_time_constant_s: list[float] = bounded(length=2, gt=0)
    actuation_noise: list[float] = bounded(length=4, ge=0)
    delay_steps: list[int] = bounded(length=2, ge=0)

    def validate(self, where) -> None:
        for name in ("mass_scale", "k_th_scale", "gust_std_n", "gust_time_constant_s", "delay_steps"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise InputError(f"range [{lo}, {hi}] is empty (lo > hi)", *where(name))


@dataclass(frozen=True)
class FrameExecution:
    """How a frame command is executed (`dynamics.executor`), in the data's flights and the evaluation env alike:
    ``fps`` (frames per second: one command per frame), ``coast_s`` (``sim.setpoint_coast_s``: the setpoint
    ramp's coast time constant, s) and ``command_limits`` (``sim.command_limits``: commands filtered to feasible
    ones first). The stages build it from the run config (``Config.execution``)."""

    fps: int
    coast_s: float
    command_limits: bool


@dataclass(frozen=True)
class DynamicsConfig:
    """The sections a reference and a closed-loop flight read, with the control rate: what
    `dynamics.reference.plan_reference`, `dynamics.simulate.fly` and `ClosedLoopPlant` take (the stages
    build it from the run config, ``Config.dynamics``)."""

    control_hz: int
    """Simulation / MPC rate, Hz."""
    vehicle: VehicleConfig
    reference: ReferenceConfig
    mpc: MPCConfig
    simulation: SimulationConfig
