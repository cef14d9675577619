"""Random streams, defined once: every draw of a run comes from a ``numpy.random.Generator`` seeded by
the run seed and a named stream, so that any episode (or the capture, or the gripper library) can be
regenerated alone and no two streams ever share numbers.

A stream is ``default_rng([seed, index, stream])`` with a distinct nonzero ``stream`` word last:
numpy's SeedSequence treats trailing zero words as absent (``[s, k]`` and ``[s, k, 0]`` are the same
generator), so the last word is what keeps, say, episode attempt 202 apart from the capture noise.
Fixed streams that do not depend on the run seed (the procedural room's textures, seeded by the
scene's ``splat.texture_seed``; the drone asset) keep their own two-word seeds in their modules.
"""

from __future__ import annotations

import numpy as np

EPISODES = 1
"""Episode attempt k of a run: its plan, then its plant and disturbance draw, then its gusts and noise."""
CAPTURE_NOISE = 2
"""The mocap noise of a simulated walk-through capture."""
GRIPPER_FRAMES = 3
"""The body poses of the generated downward frames the gripper library is segmented from."""
APPEARANCE = 4
"""Episode attempt k's camera look (`airvla_synth.appearance.look`): apart from its flight's draws."""
GATE_POSE = 5
"""Episode attempt k's gate placement (`airvla_synth.randomize.plans.gate_pose_draw`): apart from its plan."""
GRIPPER_STATE = 6
"""Whether episode attempt k is flown with the gripper closed (`airvla_synth.randomize.plans.gripper_closed_draw`)."""


def stream_rng(seed: int, stream: int, index: int = 0) -> np.random.Generator:
    """The generator of item ``index`` of ``stream`` (one of the constants above) in a run with ``seed``."""
    return np.random.default_rng([int(seed), int(index), int(stream)])


def episode_rng(seed: int, attempt: int) -> np.random.Generator:
    """The one generator of episode attempt ``attempt`` of a run with ``seed``."""
    return stream_rng(seed, EPISODES, attempt)
