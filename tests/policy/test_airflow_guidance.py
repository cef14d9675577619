"""The airflow policy's sampler guidance (plugins/lerobot_policy_airflow/lerobot_policy_airflow/guidance.py): the
term the sampler adds is the VJP of the loss through the denoised estimate (equal to a finite-difference gradient
of the loss through the sampler step, 1e-3 relative), zero when alpha = 0, and RTC's frozen prefix is kept with
the guidance on while the guidance lifts the chunk's altitude. A tiny random network in float64: the gradients are
those of the network whatever its weights."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("lerobot_policy_airflow")

from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot.policies.rtc.configuration_rtc import RTCConfig  # noqa: E402
from lerobot_policy_airflow.configuration_airflow import AirflowConfig, GuidanceConfig  # noqa: E402
from lerobot_policy_airflow.guidance import guided_velocity, payload_alpha  # noqa: E402
from lerobot_policy_airflow.modeling_airflow import AirflowPolicy  # noqa: E402

T, DA = 20, 7
STATE = "observation.state"


def tiny_policy(**guidance) -> AirflowPolicy:
    cfg = AirflowConfig(device="cpu", dim_model=32, n_heads=2, n_layers=1, dim_feedforward=64, chunk_size=T,
                        n_action_steps=T, encoder_channels=(8, 8), image_size=16,
                        input_features={STATE: PolicyFeature(FeatureType.STATE, (7,)),
                                        "observation.images.forward": PolicyFeature(FeatureType.VISUAL, (3, 16, 16))},
                        output_features={"action": PolicyFeature(FeatureType.ACTION, (DA,))},
                        rtc_config=RTCConfig(enabled=True, execution_horizon=10),
                        guidance=GuidanceConfig(enabled=True, **guidance))
    torch.manual_seed(0)
    # action statistics of a delta dataset (dz per frame ~ 0.05 m), state statistics (z ~ 1 m)
    stats = {"action": {"mean": torch.tensor([0.02, 0.0, 0.01, 0.0, 0.0, 0.0, -1.0]),
                        "std": torch.tensor([0.1, 0.05, 0.05, 0.02, 0.0, 0.0, 0.5])},
             STATE: {"mean": torch.tensor([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
                     "std": torch.tensor([1.0, 0.5, 0.3, 0.5, 0.0, 0.0, 0.5])}}
    policy = AirflowPolicy(cfg, dataset_stats=stats).double().eval()
    return policy


def observation(policy: AirflowPolicy, aperture: float, z: float = 1.2) -> dict:
    state = torch.tensor([[0.5, 0.1, z, 0.2, 0.0, 0.0, aperture]], dtype=torch.float64)
    norm = (state - policy.state_mean) / (policy.state_std + 1e-8)
    torch.manual_seed(1)
    return {STATE: norm, "observation.images.forward": torch.rand(1, 3, 16, 16, dtype=torch.float64),
            "task": ["fly through the gate"]}


def test_the_guidance_term_is_the_finite_difference_gradient_of_the_loss_through_the_sampler_step():
    policy = tiny_policy(mode="payload", lambda_z=0.5, dz=0.15)
    batch = observation(policy, aperture=0.0)
    cond = policy.condition(batch)
    prev = torch.randn(1, 12, DA, dtype=torch.float64) * 0.5
    prev[..., 6] = (1.0 - (-1.0)) / 0.5  # normalized +1 (= close) gripper commands: intent to hold the payload
    guidance = policy._guidance(batch, 1, "cpu", 3, prev, None, None)
    assert float(guidance.alpha[0]) == 1.0 and guidance.frozen == 3
    assert guidance.weights[:3].tolist() == [0.0, 0.0, 0.0] and guidance.weights[-1] == 1.0  # 1 - RTC's mask
    time = 0.6
    t_vec = torch.full((1,), time, dtype=torch.float64)

    def denoise(x):
        return policy.velocity(cond, x, t_vec)

    def phi(x):
        return guidance.loss(x - time * denoise(x))  # the loss through the sampler step's denoised estimate

    torch.manual_seed(2)
    x = torch.randn(1, T, DA, dtype=torch.float64)
    v_guided, xi = guided_velocity(denoise, x, time, guidance.loss, scale=2.0, frozen=3)
    h = 1e-5
    fd = torch.zeros_like(x)
    with torch.no_grad():
        for i in range(T):
            for d in range(DA):
                e = torch.zeros_like(x)
                e[0, i, d] = h
                fd[0, i, d] = (phi(x + e) - phi(x - e)) / (2 * h)
    assert float(fd.norm()) > 1e-3  # the loss really depends on x
    assert float((xi - fd).norm() / fd.norm()) < 1e-3
    with torch.no_grad():
        v = denoise(x)
    expected = v + 2.0 * xi
    expected[:, :3] = v[:, :3]  # zero on RTC's frozen prefix
    assert torch.allclose(v_guided, expected, atol=1e-12)


def test_the_guidance_term_is_zero_when_alpha_is_zero():
    policy = tiny_policy(mode="payload", scale=50.0)
    open_gripper = observation(policy, aperture=1.0)  # o_flag = 0: no payload held
    guidance = policy._guidance(open_gripper, 1, "cpu", None, None, None, None)
    assert float(guidance.alpha[0]) == 0.0 and not guidance.active
    cond = policy.condition(open_gripper)
    x = torch.randn(1, T, DA, dtype=torch.float64)
    t_vec = torch.full((1,), 0.5, dtype=torch.float64)
    v_guided, xi = guided_velocity(lambda y: policy.velocity(cond, y, t_vec), x, 0.5, guidance.loss, 50.0)
    assert float(xi.abs().max()) == 0.0
    noise = torch.randn(1, T, DA, dtype=torch.float64)
    on = policy.predict_action_chunk(open_gripper, noise=noise.clone())
    policy.config.guidance.enabled = False
    off = policy.predict_action_chunk(open_gripper, noise=noise.clone())
    assert torch.equal(on, off)


def test_alpha_follows_the_gripper_intent_and_the_measured_aperture():
    cfg = GuidanceConfig(k=4, closed_below=0.5)
    closing = torch.tensor([[1.0, 1.0, 1.0, 1.0, -1.0, -1.0]])  # the next 4 commands: close
    opening = torch.tensor([[-1.0, -1.0, 1.0, 1.0, 1.0, 1.0]])  # 2 of the next 4: open
    closed, wide = torch.tensor([0.1]), torch.tensor([0.9])
    assert payload_alpha(closed, closing, cfg).item() == 1.0
    assert payload_alpha(closed, opening, cfg).item() == 0.5
    assert payload_alpha(wide, closing, cfg).item() == 0.0
    assert payload_alpha(closed, None, cfg).item() == 1.0  # a first chunk: the aperture alone
    assert payload_alpha(closed, -closing, GuidanceConfig(intent="aperture")).item() == 1.0


def test_rtc_keeps_its_frozen_prefix_with_the_guidance_on_and_the_guidance_lifts_the_rest():
    policy = tiny_policy(mode="payload", scale=30.0, schedule="constant", intent="aperture")
    batch = observation(policy, aperture=0.0)
    torch.manual_seed(3)
    prev = torch.randn(15, DA, dtype=torch.float64) * 0.3  # the previous chunk's unexecuted actions (normalized)
    noise = torch.randn(1, T, DA, dtype=torch.float64)
    delay = 4
    on = policy.predict_action_chunk(batch, noise=noise.clone(), inference_delay=delay, prev_chunk_left_over=prev)
    policy.config.guidance.enabled = False
    off = policy.predict_action_chunk(batch, noise=noise.clone(), inference_delay=delay, prev_chunk_left_over=prev)
    prefix_on = float((on[0, :delay] - prev[:delay]).abs().max())
    prefix_off = float((off[0, :delay] - prev[:delay]).abs().max())
    std, mean = policy.action_std[2], policy.action_mean[2]
    climb_on = float((on[0, delay:, 2] * std + mean).sum())   # m the unfrozen part commands upwards
    climb_off = float((off[0, delay:, 2] * std + mean).sum())
    print(f"prefix error on {prefix_on:.4f} off {prefix_off:.4f}; climb on {climb_on:.3f} m off {climb_off:.3f} m")
    assert prefix_off < 0.1  # RTC inpaints the frozen prefix (normalized units)
    assert prefix_on < prefix_off + 0.02  # ... and keeps it with the guidance on
    assert climb_on > climb_off + 0.01  # the guidance raises the chunk's altitude towards z + dz


def test_rtc_and_guidance_work_under_inference_mode():
    """lerobot-eval and airvla-synth evaluate call the policy under torch.inference_mode, where autograd is off."""
    policy = tiny_policy(mode="payload", scale=30.0, intent="aperture")
    batch = observation(policy, aperture=0.0)
    prev = torch.randn(15, DA, dtype=torch.float64) * 0.3
    noise = torch.randn(1, T, DA, dtype=torch.float64)
    outside = policy.predict_action_chunk(batch, noise=noise.clone(), inference_delay=4, prev_chunk_left_over=prev)
    with torch.inference_mode():
        inside = policy.predict_action_chunk(batch, noise=noise.clone(), inference_delay=4, prev_chunk_left_over=prev)
    assert torch.allclose(inside, outside, atol=1e-12)
