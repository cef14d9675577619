"""Third-party LeRobot policy plugins (``lerobot_policy_*``) in ``airvla-synth evaluate`` and ``lerobot-eval
--env.type=airvla``, RTC checkpoints through the ``rtc`` mode, and ``lerobot-eval``'s seeds as ``evaluate``'s
held-out starts.

The plugin is a real, tiny LeRobot policy written here as an importable distribution (a package and its
``dist-info``, which is what ``register_third_party_plugins`` discovers): a linear map from the state to a
chunk of actions, with an RTC mode that keeps the committed prefix (its ``select_action`` refuses under RTC,
as pi0's does). Its checkpoint is made with LeRobot's own ``save_pretrained`` and processor factory."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

PLUGIN = "lerobot_policy_tinychunk"
CONFIGURATION = '''
from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig
from lerobot.policies.rtc.configuration_rtc import RTCConfig


@PreTrainedConfig.register_subclass("tinychunk")
@dataclass
class TinychunkConfig(PreTrainedConfig):
    chunk_size: int = 6
    n_action_steps: int = 3
    rtc_capable: bool = True
    rtc_config: RTCConfig | None = None
    normalization_mapping: dict = field(default_factory=lambda: {
        "VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.MEAN_STD,
        "ACTION": NormalizationMode.MEAN_STD})

    @property
    def observation_delta_indices(self):
        return None

    @property
    def action_delta_indices(self):
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self):
        return None

    def get_optimizer_preset(self):
        return AdamConfig(lr=1e-3)

    def get_scheduler_preset(self):
        return None

    def validate_features(self):
        pass
'''
MODELING = '''
import torch
from torch import nn

from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE

from .configuration_tinychunk import TinychunkConfig


class TinychunkPolicy(PreTrainedPolicy):
    config_class = TinychunkConfig
    name = "tinychunk"

    def __init__(self, config, **kwargs):
        super().__init__(config)
        self.state_dim = config.input_features[OBS_STATE].shape[0]
        self.action_dim = config.output_features[ACTION].shape[0]
        self.net = nn.Linear(self.state_dim, config.chunk_size * self.action_dim)
        self.calls = []
        self._queue = []

    def supports_rtc(self):
        return self.config.rtc_capable

    def get_optim_params(self):
        return self.parameters()

    def reset(self):
        self._queue = []

    def forward(self, batch):
        pred = self.net(batch[OBS_STATE]).view(-1, self.config.chunk_size, self.action_dim)
        return ((pred - batch[ACTION]) ** 2).mean(), {}

    def predict_action_chunk(self, batch, inference_delay=None, prev_chunk_left_over=None, **kwargs):
        chunk = self.net(batch[OBS_STATE]).view(-1, self.config.chunk_size, self.action_dim)
        self.calls.append((inference_delay, None if prev_chunk_left_over is None else
                           tuple(prev_chunk_left_over.shape)))
        if prev_chunk_left_over is not None and inference_delay:
            d = min(int(inference_delay), prev_chunk_left_over.shape[0])
            chunk = chunk.clone()
            chunk[:, :d] = prev_chunk_left_over[:d]   # the committed prefix is kept
        return chunk

    def select_action(self, batch, **kwargs):
        rtc = self.config.rtc_config
        assert rtc is None or not rtc.enabled, "RTC is not supported for select_action"
        if not self._queue:
            self._queue = list(self.predict_action_chunk(batch)[0, : self.config.n_action_steps])
        return self._queue.pop(0)[None]
'''
PROCESSOR = '''
from lerobot.processor import make_default_pre_post_processors


def make_tinychunk_pre_post_processors(config, dataset_stats=None):
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
'''
MAKE_CHECKPOINT = '''
import json, sys
from pathlib import Path

import torch
from lerobot.configs import FeatureType
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
from lerobot.utils.import_utils import register_third_party_plugins

from airvla_synth.config import load_config
from airvla_synth.evaluation.lerobot_policy import env_policy_features
from airvla_synth.export.schema import dataset_schema

register_third_party_plugins()
config = load_config("ci_tiny", [])
features = env_policy_features(dataset_schema(config.export, config.image_size))
features = {k: f for k, f in features.items() if "image" not in k}   # a state-only policy
inputs = {k: f for k, f in features.items() if f.type is not FeatureType.ACTION}
cfg = PreTrainedConfig.get_choice_class("tinychunk")(
    device="cpu", rtc_capable=sys.argv[2] == "rtc", input_features=inputs,
    output_features={k: f for k, f in features.items() if f.type is FeatureType.ACTION})
torch.manual_seed(0)
policy = get_policy_class("tinychunk")(cfg)
with torch.no_grad():
    policy.net.weight.mul_(0.01)
stats = {"observation.state": {"mean": torch.zeros(7), "std": torch.ones(7)},
         "action": {"mean": torch.zeros(7), "std": torch.full((7,), 0.05)}}
pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
folder = Path(sys.argv[1])
for part in (policy, pre, post):
    part.save_pretrained(folder)
print(json.dumps({"type": type(policy).__module__}))
'''


@pytest.fixture(scope="module")
def plugin_site(tmp_path_factory) -> Path:
    """A folder on PYTHONPATH holding the ``lerobot_policy_tinychunk`` distribution (package + dist-info)."""
    site = tmp_path_factory.mktemp("site")
    package = site / PLUGIN
    package.mkdir()
    (package / "__init__.py").write_text("from .configuration_tinychunk import TinychunkConfig  # noqa: F401\n")
    (package / "configuration_tinychunk.py").write_text(textwrap.dedent(CONFIGURATION))
    (package / "modeling_tinychunk.py").write_text(textwrap.dedent(MODELING))
    (package / "processor_tinychunk.py").write_text(textwrap.dedent(PROCESSOR))
    info = site / f"{PLUGIN}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {PLUGIN}\nVersion: 0.1\n")
    return site


def plugin_env(site: Path) -> dict:
    path = os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return {**os.environ, "PYTHONPATH": path, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}


def make_checkpoint(site: Path, folder: Path, rtc: bool) -> Path:
    """The plugin policy's checkpoint in ``folder`` (made in a process of its own, as a training would)."""
    done = subprocess.run([sys.executable, "-c", MAKE_CHECKPOINT, str(folder), "rtc" if rtc else "plain"],
                          env=plugin_env(site), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert json.loads(done.stdout.strip().splitlines()[-1])["type"] == f"{PLUGIN}.modeling_tinychunk"
    return folder


@pytest.fixture(scope="module")
def plugin_checkpoints(plugin_site, tmp_path_factory) -> dict[str, Path]:
    """The plugin's checkpoints: "rtc" (supports_rtc() true) and "plain" (false)."""
    root = tmp_path_factory.mktemp("tinychunk")
    return {kind: make_checkpoint(plugin_site, root / kind / "pretrained_model", rtc=kind == "rtc")
            for kind in ("rtc", "plain")}


@pytest.fixture
def installed(plugin_site, monkeypatch):
    """The plugin importable in this process (on sys.path, where importlib.metadata finds its dist-info)."""
    monkeypatch.syspath_prepend(str(plugin_site))


def test_evaluate_loads_a_third_party_policy_and_runs_rtc_without_select_action(installed, plugin_checkpoints,
                                                                                 run_cli, tmp_path, capsys):
    """One checkpoint of the plugin's type flown by ``evaluate`` (in this process: `LeRobotPolicy` registers the
    plugin itself) with its own select_action (ideal), as chunks (async) and with RTC (its select_action would
    refuse); a plugin policy without RTC is refused for ``rtc`` naming ``evaluate.execution``."""
    common = ("--config", "ci_tiny", f"work_dir={tmp_path}", "episodes=2", "sim.max_episode_s=1",
              "evaluate.video=false", "evaluate.latency_s=0.2", "--no-progress")
    for execution in ("ideal", "async", "rtc"):
        rc = run_cli("evaluate", *common, f"policy={plugin_checkpoints['rtc']}", f"evaluate.execution={execution}",
                     f"name={execution}")
        assert rc == 0, capsys.readouterr().err[-3000:]
        doc = json.loads((tmp_path / "eval" / execution / "eval.json").read_text())
        assert doc["policy_kind"] == "checkpoint" and doc["episodes_flown"] == 2 and doc["execution"] == execution
        if execution == "ideal":
            assert "inference" not in doc and doc["latency_frames"] == 0      # its own select_action, time stopped
        else:
            # chunks of 6, 3 executed each, 2 frames late: a call every 3 frames after the first, 10 frames each
            assert doc["latency_frames"] == 2 and doc["inference"]["calls"] >= 2 * 3
            assert doc["inference"]["held_frames"] >= 2 * 2                   # the first chunk's 2 frames
    capsys.readouterr()
    rc = run_cli("evaluate", *common, f"policy={plugin_checkpoints['plain']}", "evaluate.execution=rtc", "name=plain")
    err = capsys.readouterr().err
    assert rc == 2 and "evaluate.execution" in err and "supports_rtc() is true" in err


def test_lerobot_eval_loads_a_third_party_checkpoint_and_writes_its_eval_info(plugin_site, plugin_checkpoints,
                                                                              room_work_dir, tmp_path):
    out = tmp_path / "eval"
    work = tmp_path / "work"
    shutil.copytree(room_work_dir, work)
    script = str(Path(sys.executable).with_name("lerobot-eval"))
    done = subprocess.run([script, f"--policy.path={plugin_checkpoints['rtc']}", "--policy.device=cpu",
                           "--env.type=airvla", "--env.scene=ci_tiny", f"--env.work_dir={work}",
                           '--env.overrides=["sim.max_episode_s=1"]', "--eval.n_episodes=2", "--eval.batch_size=1",
                           "--eval.use_async_envs=false", "--seed=0", f"--output_dir={out}"],
                          env=plugin_env(plugin_site), capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2 and len(info["per_task"][0]["metrics"]["successes"]) == 2


def test_lerobot_eval_seeds_are_evaluates_starts(room_work_dir):
    from lerobot_env_airvla import make_airvla_env

    from airvla_synth.config import load_config
    from airvla_synth.evaluation.rollout import evaluation_starts
    from airvla_synth.scene.spec import load_scene

    config = load_config("ci_tiny", [f"work_dir={room_work_dir}"])
    starts = evaluation_starts(config.attempt, load_scene(config.scene_dir), 15, config.evaluate.first_attempt, True)
    env = make_airvla_env("ci_tiny", None, str(room_work_dir), None, (), None, None, "rgb_array")
    flown = []
    for seed in range(15):
        _, info = env.reset(seed=seed)
        flown.append(info["attempt"])
    assert flown == starts.attempts and min(flown) >= 1_000_000
    assert starts.skipped  # the sequence skips rejected plans as evaluate does (ci_tiny: ~1 in 5)
    _, info = env.reset()                      # no seed: the next start
    assert info["attempt"] == evaluation_starts(config.attempt, env.unwrapped.scene, 16,
                                                config.evaluate.first_attempt, True).attempts[-1]
    _, info = env.reset(seed=0, options={"attempt": 5})   # an explicit attempt is that attempt
    assert info["attempt"] == 5
