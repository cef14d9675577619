"""Which meaning a dataset's actions have, read from its own data.

The two meanings (`airvla_synth.export.schema`): ``delta``, action_t = setpoint_{t+1} - state_t, and
``absolute``, action_t = setpoint_{t+1}. A recorded setpoint is not where the vehicle got to, but it
is close to it, so over the motion dimensions that state and action share (x, y, z, roll, pitch,
yaw, matched by quantity) and every step t -> t+1 inside an episode, the residuals

    r_delta = action_t - (state_{t+1} - state_t)      r_absolute = action_t - state_{t+1}

(angles wrapped into [-pi, pi)) tell them apart: the meaning with the smaller root-mean-square
residual wins when the other's is at least ``min_ratio`` times larger; otherwise the data do not
decide.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.export.names import ANGLES, MOTION

MEANINGS = ("delta", "absolute")


@dataclass(frozen=True)
class ActionInference:
    """The outcome of comparing a dataset's actions with its states (`infer_action_meaning`)."""

    meaning: str | None
    """"delta", "absolute", or None when the data do not decide."""
    rms_delta: float
    """RMS of action_t - (state_{t+1} - state_t) over the compared dimensions and steps."""
    rms_absolute: float
    """RMS of action_t - state_{t+1}."""
    ratio: float
    """Larger over smaller RMS (inf when the smaller is 0)."""
    steps: int
    """Steps t -> t+1 compared."""
    quantities: tuple[str, ...]
    """The motion quantities compared."""
    min_ratio: float

    def describe(self) -> str:
        if not self.steps or not self.quantities:
            return "the actions could not be compared with the states (no common motion dimension or no steps)"
        head = (f"actions fit {self.meaning}" if self.meaning else "the data do not decide between delta and absolute")
        return (f"{head}: RMS residual {self.rms_delta:.3g} as delta vs {self.rms_absolute:.3g} as absolute "
                f"(ratio {self.ratio:.3g}, needs >= {self.min_ratio:g}) over {self.steps} steps of "
                f"{', '.join(self.quantities)}")


def infer_action_meaning(state: np.ndarray, action: np.ndarray, episode_index: np.ndarray,
                         state_quantities: Sequence[str], action_quantities: Sequence[str],
                         min_ratio: float = 2.0) -> ActionInference:
    """Compare ``action`` [N, Da] with ``state`` [N, Ds] of frames in episode and frame order
    (``episode_index`` [N]); dimensions are matched by quantity (`airvla_synth.export.names`)."""
    state = np.asarray(state, dtype=np.float64)
    action = np.asarray(action, dtype=np.float64)
    episode_index = np.asarray(episode_index).reshape(-1)
    common = [q for q in MOTION if q in state_quantities and q in action_quantities]
    si = [list(state_quantities).index(q) for q in common]
    ai = [list(action_quantities).index(q) for q in common]
    n = len(episode_index)
    step = np.flatnonzero(episode_index[1:] == episode_index[:-1]) if n > 1 else np.zeros(0, int)
    if not common or len(step) == 0:
        return ActionInference(None, float("nan"), float("nan"), float("nan"), 0, tuple(common), min_ratio)
    s0, s1, a = state[step][:, si], state[step + 1][:, si], action[step][:, ai]
    r_delta, r_abs = a - (s1 - s0), a - s1
    angles = [k for k, q in enumerate(common) if q in ANGLES]
    r_delta[:, angles] = geo.wrap_angle(r_delta[:, angles])
    r_abs[:, angles] = geo.wrap_angle(r_abs[:, angles])
    rms_delta, rms_abs = float(np.sqrt(np.mean(r_delta ** 2))), float(np.sqrt(np.mean(r_abs ** 2)))
    lo, hi = sorted((rms_delta, rms_abs))
    ratio = float("inf") if lo == 0 else hi / lo
    meaning = None
    if ratio >= min_ratio and ratio > 1:
        meaning = "delta" if rms_delta < rms_abs else "absolute"
    return ActionInference(meaning, rms_delta, rms_abs, ratio, int(len(step)), tuple(common), min_ratio)
