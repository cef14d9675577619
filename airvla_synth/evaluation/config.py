"""Config section of ``airvla-synth evaluate`` (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from airvla_synth.errors import InputError
from airvla_synth.typed_yaml import bounded

NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class GuidanceSettings:
    """Sampler guidance of a checkpoint policy that has it (``--policy.type=airflow``: its ``guidance`` config,
    plugins/lerobot_policy_airflow/README.md), set at evaluation time. Every null field keeps the checkpoint's
    own value (the plugin's defaults unless the checkpoint was saved with others)."""

    enabled: bool | None
    """true: guide the sampler (a checkpoint without guidance is refused); false: off; null: the checkpoint's."""
    mode: Literal["payload", "tracking"] | None
    lambda_z: float | None = bounded(ge=0)
    dz: float | None
    k: int | None = bounded(ge=1)
    intent: Literal["chunk", "aperture"] | None
    scale: float | None = bounded(ge=0)
    schedule: Literal["constant", "linear"] | None

    def overrides(self) -> dict:
        """The fields that are set (not null), by name."""
        values = {"enabled": self.enabled, "mode": self.mode, "lambda_z": self.lambda_z, "dz": self.dz, "k": self.k,
                  "intent": self.intent, "scale": self.scale, "schedule": self.schedule}
        return {k: v for k, v in values.items() if v is not None}


@dataclass(frozen=True)
class EvaluateConfig:
    """Which policy is flown closed loop in the splat, from which starts, and what is written.

    The starts are attempts ``first_attempt``, ``first_attempt + 1``, ... of the run's randomizer
    (`airvla_synth.sim.AirvlaEnv.reset(seed=k)`: the perturbed x0, the plant and the disturbances of
    attempt k under the root ``seed``), far from the attempts 0, 1, ... a dataset is made of.
    """

    policy: str
    """``oracle`` (tracks the episode's planned reference: the upper bound), ``hover`` (holds the start: the
    lower bound), ``replay`` (a finished run's dataset actions, ``replay_run``), a LeRobot checkpoint folder
    (``pretrained_model``, a ``checkpoints/<step>`` folder or a ``lerobot-train`` output folder: its last
    checkpoint)."""
    episodes: int = bounded(ge=1)
    """How many starts are flown."""
    first_attempt: int = bounded(ge=0)
    """The first randomizer attempt index flown."""
    starts: Literal["flyable", "all"]
    """``flyable``: skip attempts whose plan the randomizer rejects before flying it (goal outside the room,
    infeasible reference, a reference path that touches the scene or misses the gate: nothing can track such a
    plan, and the draws that decide it are independent of the start state and the disturbances); ``all``: every
    attempt from ``first_attempt``."""
    name: str | None
    """Output folder ``<work>/eval/<name>``; null: named after the policy."""
    video: bool
    """Write an MP4 per episode (the three cameras side by side; renders every frame)."""
    device: str
    """Torch device of a checkpoint policy (``cpu``, ``cuda``, ...)."""
    guidance: GuidanceSettings
    """Sampler guidance of a checkpoint that has it (`GuidanceSettings`)."""
    replay_run: str | None
    """``policy: replay``: the work folder of a finished run whose dataset episodes are replayed open loop (each
    from its recorded start with its recorded actions, plant and disturbances); null otherwise."""
    oracle_horizon_s: float = bounded(gt=0)
    """The oracle's look-ahead, s: each frame's setpoint is the one whose setpoint ramp (`sim.setpoint`) best
    fits the planned reference over this long (the MPC's horizon, ``mpc.horizon x mpc.dt``, by default)."""
    execution: Literal["ideal", "sync", "async", "ensemble", "rtc"]
    """How a checkpoint policy's action chunks are executed in simulated time (`evaluation.runtime`): ``ideal``
    (time stops while the policy computes; LeRobot's ``select_action``), ``sync`` (run ``n_action_steps``, then
    hold the last setpoint while the next chunk is computed), ``async`` (request the next chunk ``latency_s``
    before the current one's ``n_action_steps`` run out; switch when it arrives), ``ensemble`` (ACT's temporal
    ensembling of every chunk that covers a frame), ``rtc`` (LeRobot's ``ActionQueue`` and the policy's
    ``RTCProcessor``: real-time chunking, for policies whose ``supports_rtc()`` is true). The scripted policies
    act every frame with no latency."""
    execution_horizon: int | None = bounded(ge=1)
    """Actions of each chunk executed before the next one is due in ``sync``, ``async`` and ``rtc`` (RTC's
    execution horizon, its soft mask included); null: the policy's own (``n_action_steps``; the checkpoint's
    ``rtc_config.execution_horizon`` for ``rtc``, else ``n_action_steps``). ``ensemble`` requests a chunk whenever
    none is being computed and ``ideal`` runs ``select_action``: neither reads it."""
    latency_s: float | Literal["measured"]
    """Inference latency in simulated time, s (rounded up to whole frames), or ``measured``: each policy call's
    own wall time. The drone keeps executing what it has meanwhile. ``ideal`` ignores it."""
    observation_codec: Literal["dataset", "raw"]
    """``dataset``: each rendered frame is encoded and decoded with the export's video settings (``export.vcodec``,
    ``crf``, ``pix_fmt``, ...) before the policy sees it, as its training frames were; ``raw``: the renders."""
    scenes: tuple[str, ...] | str | None
    """Fly the same policy in each of these scenes (names or folders; each its own task texts, splat and work
    folder ``<work_dir>/<scene>``), one ``eval.json`` with a row per scene and the pooled rates; null: the run's
    ``scene``. A string is a comma-separated list (``scenes=gate_left,gate_right`` on the command line)."""

    def scene_names(self) -> tuple[str, ...] | None:
        """``scenes`` as a tuple of names (a comma-separated string split), None when null."""
        if self.scenes is None:
            return None
        items = self.scenes.split(",") if isinstance(self.scenes, str) else self.scenes
        return tuple(s.strip() for s in items if s.strip())

    def validate(self, where) -> None:
        if self.name is not None and not NAME_PATTERN.match(self.name):
            raise InputError(f"expected a folder name (letters, digits, '_', '-', '.'), got {self.name!r}",
                             *where("name"))
        if isinstance(self.latency_s, float) and not (self.latency_s >= 0.0 and self.latency_s < 60.0):
            raise InputError(f"expected a latency in [0, 60) s or 'measured', got {self.latency_s!r}",
                             *where("latency_s"))
        if self.scenes is not None and not self.scene_names():
            raise InputError("expected at least one scene (or null: the run's scene)", *where("scenes"))
        if not self.policy.strip():
            raise InputError("empty policy (oracle | hover | <checkpoint folder>)", *where("policy"))
