"""Config section of ``airvla-synth dagger`` (types and ranges; defaults in configs/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from airvla_synth.errors import InputError
from airvla_synth.typed_yaml import bounded


@dataclass(frozen=True)
class DaggerConfig:
    """On-policy recovery data (`airvla_synth.stages.dagger`): rounds of flying a policy in the splat, labelling
    every visited state with the expert's command, merging the labelled frames into the training set and
    training the next round's policy.

    The flights start from randomizer attempts ``first_attempt``, ``first_attempt + 1``, ... (round k the k-th
    ``episodes`` of them), held-out starts like the evaluation's, away from the dataset's attempts and from
    ``evaluate.first_attempt``'s; they are flown with the evaluation's runtime (``evaluate.execution``,
    ``latency_s``, ``observation_codec``, ``starts``, ``device``).
    """

    policy: str | None
    """The checkpoint round 1 flies (a LeRobot checkpoint folder or a ``lerobot-train`` output folder)."""
    dataset: str | None
    """The training set the policy was trained on (a LeRobot dataset root): round 1's new episodes are merged
    after it; its schema must be the one this config writes."""
    rounds: int = bounded(ge=1, le=100)
    """DAgger rounds; a policy is trained after each round but the last (whose set is the caller's to train)."""
    episodes: int = bounded(ge=1)
    """Flights per round."""
    first_attempt: int = bounded(ge=0)
    """The first randomizer attempt flown (round 1); the rounds take consecutive starts after it."""
    steps: int | None = bounded(ge=1)
    """``lerobot-train`` steps of each round's policy; null: the checkpoint's own ``train_config.json`` steps."""

    def validate(self, where) -> None:
        if self.policy is not None and not self.policy.strip():
            raise InputError("empty policy (a LeRobot checkpoint folder)", *where("policy"))
        if self.dataset is not None and not self.dataset.strip():
            raise InputError("empty dataset (the training set's LeRobot dataset root)", *where("dataset"))
