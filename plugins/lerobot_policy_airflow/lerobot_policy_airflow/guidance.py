"""Guidance inside the flow-matching sampler: a loss on the denoised chunk, mapped to the noisy sample by a VJP.

LeRobot's flow-matching convention (`lerobot.policies.common.flow_matching`): x_t = t * noise + (1 - t) * A,
velocity v = noise - A, integrated from t = 1 (noise) to t = 0 (actions) with dt = -1 / num_steps. The denoised
estimate of the chunk at x_t is ``A_hat = x_t - t v(x_t, t)`` (what RTC compares with the previous chunk). A
loss ``Phi(A_hat)`` (`payload_loss`, `tracking_loss`: one weighted quadratic, `weighted_quadratic`) gives
``xi = (d A_hat / d x_t)^T grad Phi``, one autograd VJP (`guided_velocity`), and the velocity the sampler
integrates becomes ``v + s(t) xi``: with dt < 0 that moves x_t down the gradient of Phi.

Every tensor here is [B, T, Da] for a chunk (normalized action units, as the model sees them) unless named
otherwise; physical units (m, the dataset's action units) come from the action statistics ``mean`` / ``std``
[Da] of the MEAN_STD normalisation the policy was trained with.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from lerobot_policy_airflow.configuration_airflow import GuidanceConfig


def weighted_quadratic(y: Tensor, y_ref: Tensor, lambdas: Tensor, weights: Tensor, alpha: Tensor) -> Tensor:
    """``sum_b alpha_b / 2 * sum_t weights_t * sum_d lambdas_d (y - y_ref)_btd^2``: the one loss of both modes.

    ``y``, ``y_ref``: [B, T, D]; ``lambdas``: [D]; ``weights``: [T] (or [B, T]); ``alpha``: [B]. Returns a scalar
    (summed over the batch, so each sample's gradient is its own)."""
    w = weights if weights.dim() == 2 else weights.unsqueeze(0)
    per = ((y - y_ref) ** 2 * lambdas).sum(-1) * w
    return 0.5 * (alpha * per.sum(-1)).sum()


def altitude(chunk_phys: Tensor, z_curr: Tensor, cfg: GuidanceConfig) -> Tensor:
    """The chunk's altitude z_t [B, T] (m, world): the running sum of its dz from ``z_curr`` [B] (``delta``), or its
    z (``absolute``); ``chunk_phys``: [B, T, Da] in physical units."""
    z = chunk_phys[..., cfg.action_z_index]
    if cfg.action_meaning == "delta":
        return z_curr.unsqueeze(-1) + torch.cumsum(z, dim=-1)
    return z


def payload_loss(chunk_phys: Tensor, z_curr: Tensor, weights: Tensor, alpha: Tensor, cfg: GuidanceConfig) -> Tensor:
    """The paper's ``Phi_payload = lambda_z / 2 * alpha * sum_t w_t (z_t(A) - z_des)^2`` with ``z_des = z_curr +
    dz`` (summed over the batch)."""
    z = altitude(chunk_phys, z_curr, cfg).unsqueeze(-1)
    z_des = (z_curr + cfg.dz).view(-1, 1, 1).expand_as(z)
    return weighted_quadratic(z, z_des, chunk_phys.new_tensor([cfg.lambda_z]), weights, alpha)


def tracking_loss(chunk_phys: Tensor, reference: Tensor, weights: Tensor, cfg: GuidanceConfig) -> Tensor:
    """General tracking-error guidance: ``1/2 * sum_t w_t sum_d lambda_d (A_t,d - ref_t,d)^2`` (alpha = 1)."""
    n = chunk_phys.shape[-1]
    lambdas = chunk_phys.new_tensor(cfg.lambdas) if cfg.lambdas else chunk_phys.new_ones(n)
    if lambdas.shape[0] != n:
        raise ValueError(f"guidance.lambdas: expected {n} values (one per action dimension), got {len(cfg.lambdas)}")
    return weighted_quadratic(chunk_phys, reference, lambdas, weights, chunk_phys.new_ones(chunk_phys.shape[0]))


def payload_alpha(aperture: Tensor, prev_gripper_commands: Tensor | None, cfg: GuidanceConfig) -> Tensor:
    """alpha [B] in [0, 1] from the measured aperture [B] (1 = open) and the previous chunk's next gripper commands
    [B, T_prev] (physical, +1 = close; None on a first chunk): o_flag = aperture < ``closed_below``; o_intent =
    (mean of the first ``k`` commands + 1) / 2 (``intent: chunk``; o_flag without a previous chunk or with
    ``intent: aperture``); alpha = o_intent * o_flag."""
    o_flag = (aperture < cfg.closed_below).to(aperture.dtype)
    if cfg.intent == "aperture" or prev_gripper_commands is None or prev_gripper_commands.shape[-1] == 0:
        return o_flag
    c_intent = prev_gripper_commands[..., : cfg.k].mean(-1)
    o_intent = ((c_intent + 1.0) / 2.0).clamp(0.0, 1.0)
    return o_intent * o_flag


def schedule(time: float, cfg: GuidanceConfig) -> float:
    """s(t) at LeRobot time ``time`` (1 = noise, 0 = actions)."""
    return cfg.scale if cfg.schedule == "constant" else cfg.scale * (1.0 - float(time))


def guided_velocity(denoise: Callable[[Tensor], Tensor], x_t: Tensor, time: float,
                    loss: Callable[[Tensor], Tensor], scale: float, frozen: int = 0) -> tuple[Tensor, Tensor]:
    """(v + scale * xi, xi) at ``x_t`` [B, T, Da] and scalar LeRobot time ``time``.

    ``denoise(x) -> v`` the velocity; ``loss(A_hat) -> Phi`` a scalar of the denoised estimate ``A_hat = x - time
    v(x)`` (normalized units); ``xi = d Phi(A_hat(x)) / d x`` by one VJP through the velocity network. The
    returned ``xi`` is the full gradient; the term added to v is zero on the first ``frozen`` chunk steps (RTC's
    frozen prefix)."""
    with torch.enable_grad():
        x = x_t.detach().requires_grad_(True)
        v = denoise(x)
        a_hat = x - time * v
        phi = loss(a_hat)
        (xi,) = torch.autograd.grad(phi, x)
    term = xi
    if frozen > 0:
        term = xi.clone()
        term[:, :frozen] = 0.0
    return v.detach() + scale * term, xi


@dataclass
class ChunkGuidance:
    """The guidance of one ``predict_action_chunk`` call: the loss on the denoised chunk in normalized units.

    ``mean``, ``std``: [Da] the action statistics; ``weights``: [T] w_t; ``frozen``: RTC's frozen prefix length;
    payload: ``z_curr`` [B] (m), ``alpha`` [B]; tracking: ``reference`` [B, T, Da] (physical units)."""

    cfg: GuidanceConfig
    mean: Tensor
    std: Tensor
    weights: Tensor
    frozen: int = 0
    z_curr: Tensor | None = None
    alpha: Tensor | None = None
    reference: Tensor | None = None

    def loss(self, a_hat: Tensor) -> Tensor:
        chunk = a_hat * self.std + self.mean
        if self.cfg.mode == "payload":
            return payload_loss(chunk, self.z_curr, self.weights, self.alpha, self.cfg)
        return tracking_loss(chunk, self.reference, self.weights, self.cfg)

    def copied(self) -> ChunkGuidance:
        """The same guidance with ordinary copies of its tensors (outside inference mode)."""
        def c(t):
            return None if t is None else t.clone()
        return ChunkGuidance(self.cfg, c(self.mean), c(self.std), c(self.weights), self.frozen, c(self.z_curr),
                             c(self.alpha), c(self.reference))

    @property
    def active(self) -> bool:
        """False when the term is zero for every sample (payload with alpha = 0): the sampler skips the VJP."""
        return self.cfg.mode != "payload" or bool(torch.any(self.alpha > 0))

    def wrap(self, denoise_fn: Callable[[Tensor, Tensor], Tensor]) -> Callable[[Tensor, Tensor], Tensor]:
        """``denoise_fn(x, t_vec) -> v`` (what `euler_integrate` calls) with the guidance term added."""

        def guided(x: Tensor, t_vec: Tensor) -> Tensor:
            time = float(t_vec[0])
            v, _ = guided_velocity(lambda y: denoise_fn(y, t_vec), x, time, self.loss, schedule(time, self.cfg),
                                   self.frozen)
            return v

        return guided
