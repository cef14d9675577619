"""`AirflowPolicy`: a small flow-matching action-chunk policy (LeRobot `PreTrainedPolicy`).

Inputs (after the preprocessor: MEAN_STD state, images float in [0, 1] [B, 3, H, W], the ``task`` strings):
each camera through its own conv encoder (stride-2 convs, ReLU, global average pool) to one token, the state to
one token, the task string to one token (CRC32 hashed into ``task_buckets`` learned embeddings). The velocity
head is a transformer encoder over those tokens and the ``chunk_size`` noisy action tokens (each: a linear map
of the action + a learned position + an embedding of the flow time); its chunk outputs are the velocity.

Training (``forward``): LeRobot's flow matching as pi0 / smolvla do it, with `flow_matching.sample_noise` and
`sample_time_beta`: x_t = t noise + (1 - t) A, target u = noise - A, MSE over the unpadded chunk steps.
Inference (``predict_action_chunk``): `flow_matching.euler_integrate` from noise in ``num_steps`` steps, through
LeRobot's `RTCProcessor` when ``rtc_config.enabled`` (``inference_delay``, ``prev_chunk_left_over``,
``execution_horizon`` forwarded as LeRobot's RTC passes them), and `guidance.ChunkGuidance` when
``guidance.enabled``. Chunks are in normalized action units (the postprocessor unnormalizes).
"""

from __future__ import annotations

import math
import zlib
from collections import deque

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.rtc import RTCProcessor
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor, nn

from airvla_synth.export.lerobot_compat import euler_integrate, sample_noise, sample_time_beta
from lerobot_policy_airflow.configuration_airflow import AirflowConfig
from lerobot_policy_airflow.guidance import ChunkGuidance, payload_alpha

TASK = "task"
NORMALIZER_EPS = 1e-8
"""LeRobot's MEAN_STD: (x - mean) / (std + eps) (`NormalizerProcessorStep.eps`); its inverse reads the state."""


def task_ids(tasks, batch_size: int, buckets: int, device) -> Tensor:
    """[B] bucket of each task string (CRC32 mod ``buckets``; a missing task is bucket 0)."""
    if tasks is None:
        return torch.zeros(batch_size, dtype=torch.long, device=device)
    if isinstance(tasks, str):
        tasks = [tasks] * batch_size
    ids = [zlib.crc32(t.encode()) % buckets for t in tasks]
    if len(ids) == 1 and batch_size > 1:
        ids = ids * batch_size
    return torch.tensor(ids, dtype=torch.long, device=device)


def time_embedding(t: Tensor, dim: int) -> Tensor:
    """Sinusoidal embedding [B, dim] of flow times t [B] in [0, 1]."""
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, device=t.device, dtype=t.dtype) / half)
    angles = t.unsqueeze(-1) * 1000.0 * freqs
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)


class CameraEncoder(nn.Module):
    """[B, 3, S, S] in [0, 1] -> one token [B, dim_model]."""

    def __init__(self, channels: tuple[int, ...], dim_model: int):
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for i, c in enumerate(channels):
            layers += [nn.Conv2d(c_in, c, 5 if i == 0 else 3, stride=2, padding=2 if i == 0 else 1), nn.ReLU()]
            c_in = c
        self.convs = nn.Sequential(*layers)
        self.out = nn.Linear(c_in, dim_model)

    def forward(self, image: Tensor) -> Tensor:
        return self.out(self.convs(image * 2.0 - 1.0).mean(dim=(-2, -1)))


class AirflowPolicy(PreTrainedPolicy):
    """The airflow policy of ``config`` (module docstring). ``dataset_stats`` (LeRobot's factory passes the
    dataset's) fill the action / state statistics buffers the guidance reads physical units with; they are saved
    with the weights."""

    config_class = AirflowConfig
    name = "airflow"

    def __init__(self, config: AirflowConfig, dataset_stats: dict | None = None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        d = config.dim_model
        action_dim = config.action_feature.shape[0]
        self.action_dim = action_dim
        self.cameras = list(config.image_features)
        self.encoders = nn.ModuleDict({str(i): CameraEncoder(tuple(config.encoder_channels), d)
                                       for i, _ in enumerate(self.cameras)})
        state = config.robot_state_feature
        self.state_proj = nn.Linear(state.shape[0], d) if state is not None else None
        self.task_embedding = nn.Embedding(config.task_buckets, d)
        self.n_cond = len(self.cameras) + (1 if state is not None else 0) + 1
        self.cond_pos = nn.Parameter(torch.zeros(self.n_cond, d))
        self.action_in = nn.Linear(action_dim, d)
        self.action_pos = nn.Parameter(torch.randn(config.chunk_size, d) * 0.02)
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        layer = nn.TransformerEncoderLayer(d, config.n_heads, config.dim_feedforward, config.dropout,
                                           batch_first=True, norm_first=True, activation="gelu")
        self.transformer = nn.TransformerEncoder(layer, config.n_layers, enable_nested_tensor=False)
        self.action_out = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, action_dim))
        state_dim = state.shape[0] if state is not None else 0
        self.register_buffer("action_mean", torch.zeros(action_dim))
        self.register_buffer("action_std", torch.ones(action_dim))
        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("state_std", torch.ones(state_dim))
        if dataset_stats:
            self._set_stats(dataset_stats)
        self.rtc_processor = RTCProcessor(config.rtc_config) if config.rtc_config is not None else None
        self.reset()

    def _set_stats(self, stats: dict) -> None:
        for key, prefix in ((ACTION, "action"), (OBS_STATE, "state")):
            entry = stats.get(key) or {}
            for name in ("mean", "std"):
                if name in entry:
                    buf = getattr(self, f"{prefix}_{name}")
                    buf.copy_(torch.as_tensor(entry[name], dtype=buf.dtype).reshape(buf.shape))

    # ------------------------------------------------------------------------- LeRobot interface
    def supports_rtc(self) -> bool:
        return True

    def init_rtc_processor(self) -> None:
        """(Re)make the RTC processor from ``config.rtc_config`` (after a runtime changes it)."""
        self.rtc_processor = RTCProcessor(self.config.rtc_config) if self.config.rtc_config is not None else None

    def _rtc_enabled(self) -> bool:
        return self.config.rtc_config is not None and self.config.rtc_config.enabled

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        self._queue: deque = deque(maxlen=self.config.n_action_steps)

    # ------------------------------------------------------------------------- the network
    def condition(self, batch: dict) -> Tensor:
        """The conditioning tokens [B, n_cond, dim_model] of an observation batch."""
        tokens = []
        size = self.config.image_size
        for i, key in enumerate(self.cameras):
            image = batch[key]
            if image.dim() == 5:  # [B, n_obs, 3, H, W]
                image = image[:, -1]
            if image.shape[-2:] != (size, size):
                image = F.interpolate(image, size=(size, size), mode="area")
            tokens.append(self.encoders[str(i)](image))
        if self.state_proj is not None:
            state = batch[OBS_STATE]
            state = state[:, -1] if state.dim() == 3 else state
            tokens.append(self.state_proj(state.clamp(-self.config.state_clip, self.config.state_clip)))
        bsize = tokens[0].shape[0]
        tokens.append(self.task_embedding(task_ids(batch.get(TASK), bsize, self.config.task_buckets,
                                                   tokens[0].device)))
        return torch.stack(tokens, dim=1) + self.cond_pos

    def velocity(self, cond: Tensor, x_t: Tensor, t: Tensor) -> Tensor:
        """The velocity [B, T, Da] at noisy chunk x_t [B, T, Da], times t [B], conditioning ``cond``."""
        temb = self.time_mlp(time_embedding(t.to(x_t.dtype), self.config.dim_model)).unsqueeze(1)
        act = self.action_in(x_t) + self.action_pos + temb
        out = self.transformer(torch.cat([cond, act], dim=1))
        return self.action_out(out[:, cond.shape[1]:])

    # ------------------------------------------------------------------------- training
    def forward(self, batch: dict, noise: Tensor | None = None, time: Tensor | None = None):
        actions = batch[ACTION]
        bsize = actions.shape[0]
        if noise is None:
            noise = sample_noise(actions.shape, actions.device)
        if time is None:
            c = self.config
            time = sample_time_beta(bsize, actions.device, alpha=c.time_beta_alpha, beta=c.time_beta_beta,
                                    scale=c.time_scale, offset=c.time_offset)
        te = time[:, None, None]
        x_t = te * noise + (1 - te) * actions
        target = noise - actions
        v = self.velocity(self.condition(batch), x_t, time)
        losses = F.mse_loss(v, target, reduction="none")
        pad = batch.get("action_is_pad")
        if pad is not None:
            valid = (~pad).unsqueeze(-1).to(losses.dtype)
            loss = (losses * valid).sum() / (valid.sum() * losses.shape[-1]).clamp_min(1)
        else:
            loss = losses.mean()
        return loss, {"loss": loss.item()}

    # ------------------------------------------------------------------------- inference
    def _guidance(self, batch: dict, bsize: int, device, inference_delay: int | None,
                  prev_chunk_left_over: Tensor | None, execution_horizon: int | None,
                  reference_chunk: Tensor | None) -> ChunkGuidance | None:
        g = self.config.guidance
        if not g.enabled:
            return None
        T = self.config.chunk_size
        weights = torch.ones(T, device=device)
        frozen = 0
        use_rtc = self._rtc_enabled() and prev_chunk_left_over is not None and self.rtc_processor is not None
        if use_rtc:
            horizon = execution_horizon if execution_horizon is not None else self.config.rtc_config.execution_horizon
            prev_len = prev_chunk_left_over.shape[-2]
            horizon = min(horizon, prev_len)
            delay = int(inference_delay or 0)
            weights = 1.0 - self.rtc_processor.get_prefix_weights(delay, horizon, T).to(device)
            frozen = min(delay, horizon)
        guidance = ChunkGuidance(g, self.action_mean, self.action_std + NORMALIZER_EPS, weights, frozen)
        if g.mode == "tracking":
            if reference_chunk is None:
                raise ValueError("guidance.mode=tracking needs predict_action_chunk(..., reference_chunk=[B, T, Da])")
            guidance.reference = torch.as_tensor(reference_chunk, device=device, dtype=torch.float32).expand(
                bsize, T, self.action_dim)
            return guidance
        state = batch[OBS_STATE]
        state = state[:, -1] if state.dim() == 3 else state
        state_phys = state * (self.state_std + NORMALIZER_EPS) + self.state_mean  # LeRobot's MEAN_STD inverse
        guidance.z_curr = state_phys[:, g.state_z_index]
        aperture = state_phys[:, g.state_aperture_index]
        prev_cmd = None
        if prev_chunk_left_over is not None:
            prev = prev_chunk_left_over if prev_chunk_left_over.dim() == 3 else prev_chunk_left_over.unsqueeze(0)
            idx = g.action_gripper_index
            prev_cmd = (prev[..., idx] * (self.action_std[idx] + NORMALIZER_EPS) + self.action_mean[idx]).expand(
                bsize, -1)
        guidance.alpha = payload_alpha(aperture, prev_cmd, g)
        return guidance

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, noise: Tensor | None = None, inference_delay: int | None = None,
                             prev_chunk_left_over: Tensor | None = None, execution_horizon: int | None = None,
                             reference_chunk: Tensor | None = None, **kwargs) -> Tensor:
        """One action chunk [B, chunk_size, Da] (normalized units) for an observation batch.

        RTC (``config.rtc_config.enabled`` and a ``prev_chunk_left_over``): LeRobot's `RTCProcessor` inpaints the
        chunk towards the previous chunk's unexecuted actions [T_prev, Da] or [B, T_prev, Da] (normalized, as
        `ActionQueue.get_left_over` returns them), ``inference_delay`` steps of it frozen. ``reference_chunk``:
        the tracking guidance's reference (physical units)."""
        self.eval()
        cond = self.condition(batch)
        bsize, device = cond.shape[0], cond.device
        if noise is None:
            noise = sample_noise((bsize, self.config.chunk_size, self.action_dim), device)
        if prev_chunk_left_over is not None:
            prev_chunk_left_over = prev_chunk_left_over.to(device)

        def denoise(x: Tensor, t: Tensor) -> Tensor:
            return self.velocity(cond, x, t)

        guidance = self._guidance(batch, bsize, device, inference_delay, prev_chunk_left_over, execution_horizon,
                                  reference_chunk)
        guided = guidance is not None and guidance.active
        rtc = self._rtc_enabled() and prev_chunk_left_over is not None
        fn = guidance.wrap(denoise) if guided else denoise
        if (guided or rtc) and torch.is_inference_mode_enabled():
            # RTC and the guidance take autograd steps, which inference mode forbids (a caller such as lerobot-eval
            # or airvla-synth evaluate may be in it): leave it, with ordinary copies of its tensors
            with torch.inference_mode(False):
                cond, noise = cond.clone(), noise.clone()
                prev = prev_chunk_left_over.clone() if prev_chunk_left_over is not None else None
                if guidance is not None:
                    guidance = guidance.copied()
                    fn = guidance.wrap(denoise) if guided else denoise
                return euler_integrate(fn, noise, self.config.num_steps, rtc_processor=self.rtc_processor,
                                       rtc_enabled=rtc, inference_delay=inference_delay, prev_chunk_left_over=prev,
                                       execution_horizon=execution_horizon).clone()
        return euler_integrate(fn, noise, self.config.num_steps, rtc_processor=self.rtc_processor, rtc_enabled=rtc,
                               inference_delay=inference_delay, prev_chunk_left_over=prev_chunk_left_over,
                               execution_horizon=execution_horizon)

    @torch.no_grad()
    def select_action(self, batch: dict, noise: Tensor | None = None, **kwargs) -> Tensor:
        """One action [B, Da] (normalized): the next of a queue of ``n_action_steps`` actions of a chunk (no RTC:
        a runtime that chunks in real time calls ``predict_action_chunk`` itself)."""
        if not self._queue:
            chunk = self.predict_action_chunk(batch, noise=noise)
            self._queue.extend(chunk.transpose(0, 1)[: self.config.n_action_steps])
        return self._queue.popleft()
