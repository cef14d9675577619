"""`AirflowConfig` (``--policy.type=airflow``) and its inference-time `GuidanceConfig` (``--policy.guidance.*``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig
from lerobot.policies.rtc import RTCConfig

GUIDANCE_MODES = ("payload", "tracking")
SCHEDULES = ("constant", "linear")
INTENTS = ("chunk", "aperture")


@dataclass
class GuidanceConfig:
    """Guidance inside the flow-matching sampler (inference only; nothing here changes training).

    At every Euler step the denoised estimate of the chunk ``A_hat = x_t - t v(x_t, t)`` (LeRobot's time: t = 1
    noise, t = 0 actions) is read out in physical units (the policy's action statistics), a loss ``Phi`` is put on
    it, and its gradient is mapped back to the noisy sample by one autograd vector-Jacobian product
    ``xi = (d A_hat / d x_t)^T grad Phi``; the velocity becomes ``v + s(t) xi`` (LeRobot integrates from t = 1 to
    0 with dt < 0, so this is the paper's ``v - s(tau) xi`` with tau = 1 - t: a descent step on ``Phi``).

    ``mode``:

    - ``payload`` (the paper's payload-aware guidance): ``Phi = lambda_z / 2 * alpha * sum_t w_t (z_t - z_des)^2``
      on the chunk's altitude, z_t the running sum of the chunk's dz from the current z (``action_meaning:
      delta``; the action's z itself for ``absolute``), ``z_des = z_curr + dz``. ``alpha`` in [0, 1]: with
      ``intent: chunk`` (the paper) the product of o_intent = the mean of the ``k`` gripper commands the
      previous chunk commits next (RTC's ``prev_chunk_left_over``; +1 = close) mapped to [0, 1], and o_flag =
      the measured aperture below ``closed_below``; with no previous chunk, o_intent = o_flag. ``intent:
      aperture``: alpha = o_flag alone (a scripted grasp, e.g. ``sim.close_gripper_at``, that the policy does
      not command itself).
    - ``tracking``: ``Phi = 1/2 * sum_t w_t sum_d lambdas[d] (A_t,d - ref_t,d)^2`` towards a reference chunk
      [B, T, Da] in physical action units, passed as ``predict_action_chunk(..., reference_chunk=...)`` (alpha
      = 1). The same code with other weights.

    ``w_t = 1 - W_t`` with ``W`` RTC's soft prefix mask (`RTCProcessor.get_prefix_weights` of the inference
    delay and execution horizon; 1 on the frozen prefix): the guidance acts where RTC lets the chunk move, and
    its term is zeroed on the frozen prefix (the first ``inference_delay`` steps). Without a previous chunk
    ``w_t = 1``. The losses add to RTC's own continuity term (RTC corrects the guided velocity).
    """

    enabled: bool = False
    mode: str = "payload"
    """``payload`` | ``tracking``."""
    lambda_z: float = 0.5
    """Altitude loss weight (the paper's lambda_z)."""
    dz: float = 0.15
    """Altitude offset of the target above the current altitude, m (the paper's Delta z)."""
    k: int = 4
    """Gripper commands averaged for o_intent (the paper's K)."""
    intent: str = "chunk"
    """``chunk`` (the previous chunk's gripper commands and the measured aperture) | ``aperture`` (aperture only)."""
    closed_below: float = 0.5
    """o_flag: the measured aperture (state, 1 = open) is below this."""
    scale: float = 100.0
    """s0 of the schedule s(t) (see ``schedule``). The loss is in metres and the step in normalized action units, so
    the step's strength goes with lambda_z x std_z^2 (std_z: the dz statistics' std) x T^2 / num_steps: with
    gate_left's std_z = 0.018 m, T = 20 and 10 steps, s0 = 300 is about the largest stable value (1000 diverges);
    100 keeps a margin of 3 (plugins/lerobot_policy_airflow/README.md). Choose it per dataset."""
    schedule: str = "linear"
    """``constant``: s(t) = s0; ``linear``: s(t) = s0 (1 - t) (no pull at pure noise, full pull at the data end)."""
    lambdas: list[float] = field(default_factory=list)
    """``tracking``: per action dimension lambda_d (empty: 1 for every dimension)."""
    action_meaning: str = "delta"
    """How the chunk's z dimension reads: ``delta`` (per-frame dz) | ``absolute`` (z)."""
    action_z_index: int = 2
    action_gripper_index: int = 6
    state_z_index: int = 2
    state_aperture_index: int = 6

    def __post_init__(self):
        for name, value, allowed in (("mode", self.mode, GUIDANCE_MODES), ("schedule", self.schedule, SCHEDULES),
                                     ("intent", self.intent, INTENTS),
                                     ("action_meaning", self.action_meaning, ("delta", "absolute"))):
            if value not in allowed:
                raise ValueError(f"guidance.{name}: expected one of {allowed}, got {value!r}")
        if self.k < 1:
            raise ValueError(f"guidance.k: expected >= 1, got {self.k}")
        if self.lambda_z < 0 or self.scale < 0:
            raise ValueError("guidance.lambda_z and guidance.scale must be >= 0")


@PreTrainedConfig.register_subclass("airflow")
@dataclass
class AirflowConfig(PreTrainedConfig):
    """A small flow-matching chunk policy: one conv encoder per camera, the state, a learned embedding of the task
    string, and a transformer velocity head over the action chunk (``chunk_size`` actions at the dataset's fps).

    Trained by flow matching with LeRobot's own samplers (`lerobot.policies.common.flow_matching`: Gaussian
    noise, Beta-distributed times as pi0), sampled by its ``euler_integrate`` in ``num_steps`` steps, with RTC
    (``rtc_config``) and `GuidanceConfig` (``guidance``) at inference.
    """

    n_obs_steps: int = 1
    chunk_size: int = 20
    n_action_steps: int = 20

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    image_size: int = 64
    """Camera images are resized (area) to image_size x image_size before the encoder, px."""
    encoder_channels: tuple[int, ...] = (16, 32, 64, 64)
    """Channels of the stride-2 conv layers of each camera's encoder."""
    state_clip: float = 5.0
    """The normalized state is clamped to +-state_clip before its token: a quantity constant in the data (std 0,
    e.g. the aperture of navigation-only data) becomes +-1e8 under LeRobot's MEAN_STD when it changes."""
    task_buckets: int = 64
    """The task string is hashed (CRC32) into this many learned embeddings."""
    dim_model: int = 128
    n_heads: int = 4
    n_layers: int = 2
    dim_feedforward: int = 256
    dropout: float = 0.0

    num_steps: int = 10
    """Euler steps of the sampler."""
    time_beta_alpha: float = 1.5
    time_beta_beta: float = 1.0
    time_scale: float = 0.999
    time_offset: float = 0.001
    """Training times ~ Beta(alpha, beta) * scale + offset (pi0's values)."""

    rtc_config: RTCConfig | None = None
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)

    optimizer_lr: float = 3e-4
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 10.0

    def __post_init__(self):
        super().__post_init__()
        if self.n_action_steps > self.chunk_size:
            raise ValueError(f"n_action_steps ({self.n_action_steps}) must be <= chunk_size ({self.chunk_size})")
        if self.n_obs_steps != 1:
            raise ValueError(f"n_obs_steps must be 1, got {self.n_obs_steps}")
        if self.dim_model % self.n_heads:
            raise ValueError(f"dim_model ({self.dim_model}) must be a multiple of n_heads ({self.n_heads})")
        if isinstance(self.guidance, dict):  # a config.json read back by hand
            self.guidance = GuidanceConfig(**self.guidance)

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay,
                           grad_clip_norm=self.optimizer_grad_clip_norm)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if not self.image_features and not self.robot_state_feature:
            raise ValueError("airflow needs at least one camera or observation.state among the input features")
        if self.action_feature is None:
            raise ValueError("airflow needs an action output feature")

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None
