"""What the env renders from: the scene spec, the room splat and the gripper library (values).

`airvla_synth.stages.sim_assets.load_run_assets(config)` reads them from the run's work folder (making them
there by their stages first when it lacks them), so that the env flies in the same room and composites the
same gripper as the dataset.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from airvla_synth.scene.spec import SceneSpec


@dataclass(frozen=True)
class SimAssets:
    """The scene spec; the splat (`Gaussians`) and the gripper library (`GripperLibrary`), None when the
    env observes no images."""

    spec: SceneSpec
    gaussians: Any = None
    library: Any = None
