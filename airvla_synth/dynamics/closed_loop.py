"""The plant side of the closed loop, one control step at a time: what happens to an MPC command.

`simulate.fly` and the evaluation env (`airvla_synth.sim`) both fly the vehicle one control step
at a time: the MPC computes a command from the measured state, then the command goes through the
chain below and the plant integrates. `ClosedLoopPlant` is that chain, with the plant and
disturbance draw of a `Disturbances` value and the random draws in `fly`'s order (so the same
config, draw, MPC and generator give the same states; a test checks it bit for bit; and the first n steps
of a plant drawn for more steps are the same, so the data's flight and the env's replay of it match):

- the plant: the nominal vehicle with the draw's mass and k_th scales; the MPC predicts with the
  nominal vehicle, or the plant's mass and k_th when ``simulation.mpc_knows_params`` (set here);
- the world force over each step: the plant's own f_ext + the mean wind + Ornstein-Uhlenbeck gusts
  (`disturbances.gust_forces`), all ``steps`` of them drawn up front from the first of two child streams
  of ``rng`` (``rng.spawn(2)``);
- per step: the command delayed by ``delay_steps`` (hover input before the first commands), Gaussian
  actuation noise (drawn from the second child stream step by step), clipping to the input bounds, RK4 over
  1 / ``control_hz`` in ``simulation.substeps`` steps under that step's force, then the disturbance
  observer (``simulation.disturbance_observer_gain`` > 0) moves the MPC's force estimate towards the
  force that explains the velocity its model did not predict.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from airvla_synth.dynamics.config import DynamicsConfig
from airvla_synth.dynamics.disturbances import Disturbances, gust_forces
from airvla_synth.dynamics.mpc import TrackingMPC
from airvla_synth.dynamics.quadrotor import Quadrotor
from airvla_synth.dynamics.state import NU, VELOCITY


@dataclass(frozen=True)
class PlantStep:
    """One control step's result: the next state x [10], the input u [4] that acted (after delay,
    noise and the bounds) and the world force f_ext [3] (N) that acted over the step."""

    x: np.ndarray
    u: np.ndarray
    f_ext: np.ndarray


class ClosedLoopPlant:
    """The plant of one rollout of at most ``steps`` control steps.

    ``dynamics``: its ``simulation``, ``vehicle`` and ``control_hz`` are read; ``mpc``: the controller
    whose model parameters this sets (mass, k_th, the observer's force estimate); ``disturbances``:
    the rollout's draw (None: the nominal, undisturbed plant); ``rng``: drives gusts and noise (required
    only when they are on); ``quadrotor``: the nominal plant (default: ``dynamics.vehicle``).
    """

    def __init__(self, dynamics: DynamicsConfig, mpc: TrackingMPC, steps: int, disturbances: Disturbances | None = None,
                 rng: np.random.Generator | None = None, quadrotor: Quadrotor | None = None):
        sim = dynamics.simulation
        dist = disturbances or Disturbances()
        nominal = quadrotor or Quadrotor(dynamics.vehicle)
        self.sim = sim
        self.disturbances = dist
        self.quadrotor = nominal.with_params(mass=nominal.mass * dist.mass_scale, k_th=nominal.k_th * dist.k_th_scale)
        """The plant that flies (the drawn mass and k_th)."""
        self.mpc = mpc
        if sim.mpc_knows_params:
            mpc.set_params(mass=self.quadrotor.mass, k_th=self.quadrotor.k_th, f_ext=np.zeros(3))
        else:
            mpc.set_params(mass=dynamics.vehicle.mass, k_th=dynamics.vehicle.k_th, f_ext=np.zeros(3))
        if dist.stochastic and rng is None:
            raise ValueError("gusts / actuation noise are on: pass rng (a numpy Generator)")
        # gusts and noise from two child streams: the first n steps are the same whatever ``steps`` is
        gust_rng, self.rng = rng.spawn(2) if rng is not None else (None, None)
        self.dt = 1.0 / dynamics.control_hz
        self.f_ext = (np.asarray(self.quadrotor.f_ext) + np.asarray(dist.wind_mean)
                      + gust_forces(gust_rng, steps, self.dt, dist.gust_std, dist.gust_time_constant))
        """[steps, 3] the world force over each control step, N."""
        self._noise = np.asarray(dist.actuation_noise)
        self._noisy = bool(np.any(self._noise > 0))
        self._pending: deque = deque([self.quadrotor.hover_input()] * dist.delay_steps)
        self.force_estimate = np.zeros(3)
        """The observer's external-force estimate (N, world) the MPC predicts with."""
        self.step_index = 0
        """Control steps applied so far."""
        self.payload_kg = 0.0
        """Mass added to the plant by `add_payload` (the MPC is not told), kg."""

    def add_payload(self, kg: float) -> None:
        """Add ``kg`` to the plant's mass from the next step on (a grasped payload); the MPC keeps predicting with
        the mass it was given, so hover thrust falls short and the vehicle sags (with the disturbance observer
        on, the observer learns the missing force)."""
        self.quadrotor = self.quadrotor.with_params(mass=self.quadrotor.mass + kg)
        self.payload_kg += kg

    def apply(self, x: np.ndarray, command: np.ndarray) -> PlantStep:
        """Apply MPC ``command`` [4] at state ``x`` [10] for the next control step; the state after it."""
        k = self.step_index
        if k >= len(self.f_ext):
            raise RuntimeError(f"the plant was drawn for {len(self.f_ext)} control steps")
        self._pending.append(np.asarray(command, float))
        intended = self._pending.popleft()  # the command acting now (the controller knows it; not the noise)
        applied = intended + self._noise * self.rng.standard_normal(NU) if self._noisy else intended
        u = np.clip(applied, self.quadrotor.u_min, self.quadrotor.u_max)
        f_ext = self.f_ext[k]
        x_next = self.quadrotor.with_params(f_ext=f_ext).step(x, u, self.dt, self.sim.substeps)
        gain = self.sim.disturbance_observer_gain
        if gain > 0:
            predicted = self.mpc.quadrotor.step(x, intended, self.dt, self.sim.substeps)
            self.force_estimate = self.force_estimate + gain * (
                self.mpc.quadrotor.mass * (x_next[VELOCITY] - predicted[VELOCITY]) / self.dt)
            self.mpc.set_params(f_ext=self.force_estimate)
        self.step_index = k + 1
        return PlantStep(x=x_next, u=u, f_ext=f_ext.copy())
