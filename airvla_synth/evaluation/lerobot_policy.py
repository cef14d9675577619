"""A LeRobot checkpoint as an evaluation policy: loaded from a local folder with LeRobot's own
``from_pretrained`` (policy and its saved pre/post-processor pipelines; nothing from a hub), run the way
``lerobot-eval`` runs it. Installed third-party policy plugins (``lerobot_policy_*``) are imported first
(`register_plugins`), so their checkpoints load like LeRobot's own. `LeRobotPolicy.act` is one frame's action
(``select_action``), `LeRobotPolicy.chunk` one ``predict_action_chunk`` call (what `evaluation.runtime` runs).

Each frame, the env observation goes through LeRobot's `preprocess_observation` (``pixels/<cam>`` ->
``observation.images.<cam>`` float [1, 3, H, W] in [0, 1], ``agent_pos`` -> ``observation.state``), is renamed
to the dataset's keys (the keys of the env's schema, `schema.dataset_schema` of ``export``: the layout the policy
was trained on, default or matched), gets the episode's ``task``, then the checkpoint's preprocessor
(normalisation, device), ``select_action`` and its postprocessor (unnormalisation) give the dataset action [Da].
`policy_features_mismatch` compares the
checkpoint's input and output features with the env's (the export's own features through LeRobot's
`dataset_to_policy_features`: keys, types and channel-first shapes).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from airvla_synth.errors import InputError
from airvla_synth.evaluation.runtime import Chunk
from airvla_synth.export import schema
from airvla_synth.sim.env import AirvlaEnv

CONFIG_FILE = "config.json"
"""The file that marks a LeRobot ``pretrained_model`` folder."""


def register_plugins() -> None:
    """Import the installed third-party LeRobot plugins (distributions named ``lerobot_policy_*``,
    ``lerobot_env_*``, ...: LeRobot's `register_third_party_plugins`, what its own scripts call first, through
    `export.lerobot_compat`), so that a checkpoint of a plugin's policy type loads (an already imported plugin
    costs nothing again)."""
    from airvla_synth.export import lerobot_compat  # lazy: LeRobot is heavy and optional

    lerobot_compat.register_third_party_plugins()


def checkpoint_folder(path: str | Path) -> Path | None:
    """The ``pretrained_model`` folder that ``path`` names: the folder itself, its ``pretrained_model`` (a
    ``checkpoints/<step>`` folder) or ``checkpoints/last/pretrained_model`` (a ``lerobot-train`` output); None
    when none of them holds a ``config.json``."""
    path = Path(path)
    for candidate in (path, path / "pretrained_model", path / "checkpoints" / "last" / "pretrained_model"):
        if (candidate / CONFIG_FILE).is_file():
            return candidate
    return None


def env_policy_features(layout: schema.DatasetSchema) -> dict[str, Any]:
    """The env's LeRobot `PolicyFeature`s under the dataset's keys (what a policy trained on the export sees);
    ``layout``: the dataset schema the env speaks (`AirvlaEnv.schema`)."""
    from airvla_synth.export.lerobot_compat import dataset_to_policy_features  # lazy: LeRobot is heavy and optional

    return dataset_to_policy_features(layout.features())


def policy_features_mismatch(policy_features: dict[str, Any], env_features: dict[str, Any]) -> list[str]:
    """Why a policy's features (``input_features`` and ``output_features`` merged) do not fit the env's: one
    line per key the env lacks or has with another type or shape; [] when they fit. Env features a policy
    does not use (a camera it was not trained on) are fine."""
    problems = []
    for key, feature in policy_features.items():
        mine = env_features.get(key)
        if mine is None:
            problems.append(f"{key} {tuple(feature.shape)}: not in the env")
        elif mine.type != feature.type or tuple(mine.shape) != tuple(feature.shape):
            problems.append(f"{key}: policy {feature.type.name} {tuple(feature.shape)}, env {mine.type.name} "
                            f"{tuple(mine.shape)}")
    return problems


def describe_features(features: dict[str, Any]) -> str:
    return ", ".join(f"{k} {tuple(f.shape)}" for k, f in features.items())


class LeRobotPolicy:
    """The LeRobot policy saved in ``folder`` (a ``pretrained_model`` folder), on ``device``, for an env speaking
    the dataset schema ``layout`` (`AirvlaEnv.schema`).

    Raises InputError (naming the checkpoint's ``config.json`` and ``field``) when its features do not match
    the env's, listing both sides' keys. ``guidance``: fields of the policy config's ``guidance`` (a policy with
    sampler guidance: ``--policy.type=airflow``) to set, by name (``evaluate.guidance``); InputError naming
    ``evaluate.guidance.enabled`` when the checkpoint's policy has none.
    """

    def __init__(self, folder: str | Path, layout: schema.DatasetSchema, device: str = "cpu",
                 field: str = "evaluate.policy", guidance: dict | None = None):
        from lerobot.configs.policies import PreTrainedConfig  # lazy: LeRobot is heavy and optional
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors  # lazy: as above
        register_plugins()  # a lerobot_policy_* plugin's type must be registered before its config is read
        self.folder = Path(folder)
        self.keys = layout.keys
        cfg = PreTrainedConfig.from_pretrained(self.folder, local_files_only=True)
        cfg.pretrained_path = self.folder
        cfg.device = device
        if hasattr(cfg, "pretrained_backbone_weights"):
            cfg.pretrained_backbone_weights = None  # every weight comes from the checkpoint: nothing to download
        features = {**cfg.input_features, **cfg.output_features}
        env_features = env_policy_features(layout)
        problems = policy_features_mismatch(features, env_features)
        if problems:
            raise InputError(f"the policy's features do not match the env's: {'; '.join(problems)} (policy: "
                             f"{describe_features(features)}; env: {describe_features(env_features)})",
                             self.folder / CONFIG_FILE, field)
        if guidance:
            if getattr(cfg, "guidance", None) is None:
                raise InputError(f"a {cfg.type} policy has no sampler guidance (--policy.type=airflow has it)",
                                 self.folder / CONFIG_FILE, "evaluate.guidance.enabled")
            cfg.guidance = dataclasses.replace(cfg.guidance, **guidance)
        self.config = cfg
        self.policy = get_policy_class(cfg.type).from_pretrained(self.folder, config=cfg, local_files_only=True)
        self.policy.eval()
        overrides = {"device_processor": {"device": device}}
        self.preprocessor, self.postprocessor = make_pre_post_processors(
            cfg, pretrained_path=str(self.folder), preprocessor_overrides=overrides)
        self.name = f"{cfg.type}:{self.folder}"
        self.needs_images = any(k in self.keys.images.values() for k in cfg.input_features)
        self.chunked = True
        """It has `chunk` (``predict_action_chunk``): the execution modes can run it."""
        self.n_action_steps = int(getattr(cfg, "n_action_steps", 1) or 1)
        """Actions of a chunk executed before the next (the policy's config; 1 for a policy without chunks)."""
        rtc = getattr(cfg, "rtc_config", None)
        self.rtc_execution_horizon = int(getattr(rtc, "execution_horizon", None) or self.n_action_steps)
        """RTC's execution horizon (the config's ``rtc_config``; else ``n_action_steps``)."""
        self.ensemble_coeff = getattr(cfg, "temporal_ensemble_coeff", None)
        """ACT's temporal ensembling coefficient when the checkpoint sets one (None: not set)."""
        self._rtc_ready = False

    @property
    def supports_rtc(self) -> bool:
        """The policy's own ``supports_rtc()`` (LeRobot's `PreTrainedPolicy`)."""
        return bool(getattr(self.policy, "supports_rtc", lambda: False)())

    @property
    def rtc_enabled(self) -> bool:
        """Whether the checkpoint's config enables RTC (its ``select_action`` then refuses to run)."""
        rtc = getattr(self.config, "rtc_config", None)
        return bool(rtc is not None and getattr(rtc, "enabled", False))

    def enable_rtc(self, execution_horizon: int | None = None) -> None:
        """Give the policy an enabled RTC config (LeRobot's `RTCConfig`; the checkpoint's own when it enables RTC)
        with ``execution_horizon`` (None: `rtc_execution_horizon`) and let it make its `RTCProcessor`
        (``init_rtc_processor``), for the rtc mode; `rtc_execution_horizon` becomes the horizon used."""
        horizon = int(execution_horizon or self.rtc_execution_horizon)
        if self._rtc_ready and horizon == self.rtc_execution_horizon:
            return
        from lerobot.policies.rtc.configuration_rtc import RTCConfig  # lazy: LeRobot is heavy and optional

        rtc = self.config.rtc_config
        if not self.rtc_enabled:
            rtc = RTCConfig(enabled=True, execution_horizon=horizon)
        elif rtc.execution_horizon != horizon:
            rtc = dataclasses.replace(rtc, execution_horizon=horizon)
        if rtc is not self.config.rtc_config:  # the checkpoint's own enabled config made its processor at load
            self.config.rtc_config = self.policy.config.rtc_config = rtc
            if hasattr(self.policy, "init_rtc_processor"):
                self.policy.init_rtc_processor()
        self.rtc_execution_horizon = horizon
        self._rtc_ready = True

    def reset(self, env: AirvlaEnv) -> None:
        self.policy.reset()
        self.preprocessor.reset()
        self.postprocessor.reset()

    def batch(self, observation: dict[str, Any], task: str) -> dict[str, Any]:
        """The policy's input batch (before its preprocessor) for one env observation."""
        from lerobot.envs.utils import preprocess_observation  # lazy: LeRobot is heavy and optional

        lerobot_batch = preprocess_observation(observation)
        rename = {f"observation.images.{cam}": key for cam, key in self.keys.images.items()}
        rename["observation.state"] = self.keys.state
        out = {rename.get(k, k): v for k, v in lerobot_batch.items()}
        out["task"] = [task]
        return out

    def chunk(self, observation: dict[str, Any], env: AirvlaEnv, **rtc: Any):
        """One call of the policy's ``predict_action_chunk`` on ``observation`` (``rtc``: ``inference_delay`` and
        ``prev_chunk_left_over`` for an RTC policy) -> `runtime.Chunk`: the postprocessed actions [n, Da] and the
        policy's own output [n, Da] (what RTC's leftover is made of)."""
        import torch  # lazy: torch is heavy and only checkpoint policies need it

        batch = self.preprocessor(self.batch(observation, env.task_description))
        with torch.inference_mode():
            raw = self.policy.predict_action_chunk(batch, **rtc)
        raw = raw.detach().reshape(-1, raw.shape[-1])  # [n, Da]: the batch of one (RTC's guidance ran autograd)
        actions = self.postprocessor(raw).detach()
        return Chunk(np.asarray(actions.to("cpu").numpy(), dtype=np.float32).reshape(raw.shape), raw.to("cpu"))

    def act(self, observation: dict[str, Any], env: AirvlaEnv) -> np.ndarray:
        import torch  # lazy: torch is heavy and only checkpoint policies need it

        batch = self.preprocessor(self.batch(observation, env.task_description))
        with torch.inference_mode():
            action = self.policy.select_action(batch)
        action = self.postprocessor(action)
        return np.asarray(action.to("cpu").numpy(), dtype=np.float32).reshape(-1)
