"""The states a policy visits in the evaluation env, recorded while `evaluation.rollout.fly_episode` flies it."""

from __future__ import annotations

import numpy as np

from airvla_synth import geometry as geo


class VisitedStates:
    """`evaluation.rollout.fly_episode`'s ``on_state``: the state of the env (`sim.AirvlaEnv`) at every frame the
    policy flew, and the command its action executed from there (`AirvlaEnv.command`)."""

    def __init__(self):
        self.t, self.x, self.aperture, self.command, self.gate_passed, self.policy_setpoint = [], [], [], [], [], []

    def _executed(self, env) -> None:
        c = env.command
        self.policy_setpoint.append([*c.position, float(geo.wrap_angle(c.yaw))])

    def __call__(self, env) -> None:
        if self.t:
            self._executed(env)
        frame = env.frame_states()
        self.t.append(float(frame.t[0]))
        self.x.append(env.state)
        self.aperture.append(float(frame.aperture[0]))
        self.command.append(float(frame.command[0]))
        self.gate_passed.append(env.gate_passed)

    def arrays(self, env) -> dict[str, np.ndarray]:
        """The visited states, after the episode ended in ``env``: ``t`` [F] s, ``x`` [F, 10] (p, v, q_WB; world, SI),
        gripper ``aperture`` / ``command`` [F], ``gate_passed`` [F], ``policy_setpoint`` [F, 4] (x, y, z world m, yaw
        rad wrapped: the command the policy's action executed from each state, after the command limits)."""
        if len(self.policy_setpoint) < len(self.t):
            self._executed(env)
        return {"t": np.asarray(self.t), "x": np.asarray(self.x).reshape(-1, 10), "aperture": np.asarray(self.aperture),
                "command": np.asarray(self.command), "gate_passed": np.asarray(self.gate_passed, dtype=bool),
                "policy_setpoint": np.asarray(self.policy_setpoint).reshape(-1, 4)}
