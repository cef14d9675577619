"""LeRobot env plugin ``airvla``: evaluate a LeRobot policy closed loop in an airvla_synth splat.

LeRobot 0.6 (``lerobot.utils.import_utils.register_third_party_plugins``, called by ``lerobot-eval``,
``lerobot-train`` and the other scripts before they parse their arguments) imports every installed
distribution whose metadata Name starts with ``lerobot_env_`` as a module of that name; importing
this one registers `AirvlaEnvConfig` under ``--env.type=airvla``::

    lerobot-eval --policy.path=<checkpoint>/pretrained_model --env.type=airvla --env.scene=ci_tiny \\
        --env.work_dir=outputs/ci_tiny --eval.n_episodes=20 --eval.batch_size=1

The env is `airvla_synth.sim.AirvlaEnv` of the airvla_synth config ``--env.config`` (a name under
``configs/`` or a path; default ``configs/<scene>.yaml`` when it exists) with ``--env.overrides``
(``key=value`` strings) layered on top, rendering from the splat and gripper library in ``--env.work_dir``
(default ``outputs/<scene>``): those an ``airvla-synth run`` left there, or made there by the same stages
when missing (`airvla_synth.stages.sim_assets.make_run_assets`: the splat, the scene check, the gripper
library; not the dataset). It speaks the dataset schema
that run's export writes (`airvla_synth.export.schema.dataset_schema`: the default layout, or with
``export.match`` the matched dataset's): its features are that dataset's (same keys, per-camera image sizes,
state and action sizes; a camera mapped to null is absent). Episode seeds are held-out start indices
(`HeldOutStarts`): seed s flies ``airvla-synth evaluate``'s start s, i.e. attempt
``evaluation.rollout.StartSequence(first_attempt=evaluate.first_attempt, flyable=evaluate.starts)[s]`` of the
config's randomizer (1 000 000, 1 000 001, ... less the plans the randomizer rejects), never one of the attempts
0, 1, ... a dataset is made of. ``lerobot-eval`` seeds episode i with ``--seed`` + i (1000 by default), so
``lerobot-eval --seed=0 --eval.n_episodes=N`` flies exactly ``evaluate``'s N starts (``episodes=N``), and the
default flies starts 1000, 1001, ... of the same sequence. ``reset(options={"attempt": k})`` flies attempt k
itself. Only module-level
imports of LeRobot and gymnasium here (LeRobot imports plugins in every script): airvla_synth is
imported when an env config is made.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.processor import PolicyProcessorPipeline, RenameObservationsProcessorStep
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

PIXELS = "pixels"
STATE = "agent_pos"
"""The env's observation keys (LeRobot's convention: `lerobot.envs.utils.preprocess_observation`)."""


OPTION_OF_KEY = {"scene": "scene", "work_dir": "work_dir", "resolution": "resolution",
                 "export.action": "action_meaning"}
"""The airvla_synth config keys the env options set (``--env.<option>``); every other key is ``--env.overrides``'."""


def airvla_config(scene: str | None, config: str | None, work_dir: str | None, resolution: int | str | None,
                  overrides: list[str] | tuple[str, ...] = (), action_meaning: str | None = None):
    """The airvla_synth `Config` of the env: ``config`` (default ``configs/<scene>.yaml`` if it exists) with
    ``scene`` (None: the config's), ``work_dir``, ``resolution`` (N or "WxH", the config's own parser),
    ``action_meaning`` (``export.action``) and ``overrides`` (``key=value``) on top. A bad value or an unknown
    key is a ValueError naming the ``--env.<option>`` it came from and the key."""
    from airvla_synth.config import CONFIG_DIR, load_config  # lazy: only when an airvla env is configured
    from airvla_synth.errors import InputError  # lazy: as above

    if config is not None:
        name = config
    else:
        name = scene if scene is not None and (CONFIG_DIR / f"{scene}.yaml").is_file() else None
    settings = {"scene": scene, "work_dir": work_dir, "resolution": resolution, "export.action": action_meaning}
    args = [f"{key}={value}" for key, value in settings.items() if value is not None]
    try:
        return load_config(name, [*args, *overrides])
    except InputError as err:
        raise ValueError(f"--env.type=airvla: {_where(err, settings, overrides)}") from err


def _where(err, settings: dict, overrides) -> str:
    """``--env.<option>: <what is wrong>``: the option that set the offending key (an env option, or
    ``overrides``), else ``config`` (a key from the config file, whose message names the file)."""
    field = err.field or ""
    given = {key: OPTION_OF_KEY[key] for key, value in settings.items() if value is not None}
    given.update({str(text).split("=", 1)[0].strip(): "overrides" for text in overrides if "=" in str(text)})
    option = next((o for key, o in given.items()
                   if field and (field == key or field.startswith(key + ".") or key.startswith(field + "."))), None)
    if option is None:
        option = "overrides" if str(err.path) == "command line" else "config"
    message = str(err)
    if str(err.path) == "command line":
        message = message.removeprefix("command line: ")
    return f"--env.{option}: {message}"


def make_airvla_env(scene: str | None, config: str | None, work_dir: str | None, resolution: int | str | None,
                    overrides: tuple[str, ...], action_meaning: str | None, task: str | None, render_mode: str):
    """One `AirvlaEnv` (a top-level function so that AsyncVectorEnv workers can rebuild it)."""
    from airvla_synth.sim.env import AirvlaEnv  # lazy: the simulator, renderer and splat I/O
    from airvla_synth.stages.sim_assets import load_run_assets  # lazy: as above

    cfg = airvla_config(scene, config, work_dir, resolution, overrides, action_meaning)
    return HeldOutStarts(AirvlaEnv(cfg, load_run_assets(cfg), render_mode=render_mode, task=task))


class HeldOutStarts(gym.Wrapper):
    """An `AirvlaEnv` whose reset seed s is ``evaluate``'s start s (module docstring): attempt
    ``StartSequence(...)[s]`` of its config; no seed: the next start; ``options["attempt"]``: that attempt."""

    def __init__(self, env):
        from airvla_synth.evaluation.rollout import StartSequence  # lazy: airvla_synth on first env

        super().__init__(env)
        cfg = env.config
        self.starts = StartSequence(cfg.attempt, env.scene, cfg.evaluate.first_attempt,
                                    cfg.evaluate.starts == "flyable")
        self._next = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = dict(options or {})
        if "attempt" not in options:
            index = self._next if seed is None else int(seed)
            options["attempt"] = self.starts[index]
            self._next = index + 1
        return self.env.reset(seed=seed, options=options)


@EnvConfig.register_subclass("airvla")
@dataclass
class AirvlaEnvConfig(EnvConfig):
    """``--env.type=airvla``: fly in the splat of an airvla_synth run.

    ``scene``: a folder under ``scenes/`` (None: the config's scene); ``config``: the airvla_synth config (None:
    ``configs/<scene>.yaml`` when it exists, else the defaults); ``work_dir``: the run's work folder (None:
    ``outputs/<scene>``); ``resolution``: image size, N or "WxH" (None: the config's; with ``export.match`` the
    matched dataset's); ``overrides``: more ``key=value`` settings (e.g. ``sim.max_episode_s=20``,
    ``export.match=<dataset>``); ``action_meaning``: "delta" or "absolute" (``export.action``; None: the
    config's, or what a matched dataset's data fit); ``task``: a prompt replacing each episode's drawn one.
    ``fps``, ``features`` and ``features_map`` are set from the config's dataset schema
    (`airvla_synth.export.schema.dataset_schema`: keys, per-camera image shapes, state and action sizes).
    """

    scene: str | None = None
    config: str | None = None
    work_dir: str | None = None
    resolution: int | str | None = None
    overrides: list[str] = field(default_factory=list)
    action_meaning: str | None = None
    task: str | None = None
    fps: int = 10
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from airvla_synth.export.schema import dataset_schema  # lazy: only when configured

        cfg = airvla_config(self.scene, self.config, self.work_dir, self.resolution, self.overrides,
                            self.action_meaning)
        layout = dataset_schema(cfg.export, cfg.image_size)
        self.fps = cfg.fps
        self.features = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(len(layout.action.names),)),
                         STATE: PolicyFeature(type=FeatureType.STATE, shape=(len(layout.state.names),))}
        self.features_map = {ACTION: layout.keys.action, STATE: layout.keys.state}
        for cam in layout.cameras:
            self.features[f"{PIXELS}/{cam}"] = PolicyFeature(type=FeatureType.VISUAL,
                                                              shape=layout.image_sizes[cam].shape)
            self.features_map[f"{PIXELS}/{cam}"] = layout.keys.images[cam]

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        return {"scene": self.scene, "config": self.config, "work_dir": self.work_dir,
                "resolution": self.resolution, "overrides": tuple(self.overrides),
                "action_meaning": self.action_meaning, "task": self.task, "render_mode": self.render_mode}

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        """``{"airvla": {0: VectorEnv}}`` of ``n_envs`` envs (AsyncVectorEnv when asked and n_envs > 1); a
        finished sub-env is frozen (LeRobot's `freeze_after_episode_end`) instead of starting a new episode. The
        splat and gripper library are made here first when the work folder lacks them, once for all envs."""
        from airvla_synth.export.lerobot_compat import freeze_after_episode_end  # lazy: airvla_synth on first env
        from airvla_synth.stages.sim_assets import make_run_assets  # lazy: the stages, only when envs are made

        make_run_assets(airvla_config(self.scene, self.config, self.work_dir, self.resolution, self.overrides,
                                      self.action_meaning))
        factory = functools.partial(make_airvla_env, **self.gym_kwargs)
        fns = [freeze_after_episode_end(factory) for _ in range(n_envs)]
        mode = gym.vector.AutoresetMode.SAME_STEP
        if use_async_envs and n_envs > 1:
            vec = gym.vector.AsyncVectorEnv(fns, context="forkserver", autoreset_mode=mode)
        else:
            vec = gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)
        return {self.type: {0: vec}}

    def get_env_processors(self):
        """Rename LeRobot's default observation keys (``observation.images.<cam>``, ``observation.state``) to the
        dataset's where its layout names them otherwise (e.g. the "openpi" layout)."""
        from airvla_synth.scene.cameras import CAMERA_NAMES  # lazy: airvla_synth on first env

        default = {f"{PIXELS}/{cam}": f"{OBS_IMAGES}.{cam}" for cam in CAMERA_NAMES}  # pixels/<camera>
        default[STATE] = OBS_STATE
        rename = {default[k]: v for k, v in self.features_map.items() if k in default and default[k] != v}
        steps = [RenameObservationsProcessorStep(rename_map=rename)] if rename else []
        return PolicyProcessorPipeline(steps=steps), PolicyProcessorPipeline(steps=[])
