"""Training and inference speed of the airflow policy (plugins/lerobot_policy_airflow) next to the small ACT of
bench/closed_loop.py (``SMALL_ACT``), measured in the same run with A/B alternation.

Both policies are built for the default dataset layout at ``--resolution`` px (three cameras, state [7], action
[7]; the export's own features) with unit statistics; a batch of ``--batch`` random frames (images in [0, 1],
normalized state and actions, a task string) is the input. A training step = forward + backward + AdamW step
(what ``lerobot-train`` reports as ``updt_s``; data loading excluded) with ``--train-threads`` torch threads. A
chunk = ``predict_action_chunk`` of one observation with ``--infer-threads`` threads: airflow plain (10 Euler
steps), with RTC (a previous chunk, delay 3), and with RTC + payload guidance (alpha = 1: a closed gripper);
ACT's one forward pass. Printed: the median over ``--reps`` alternating rounds of ``--steps`` steps / chunks.

    .venv/bin/python bench/policy_speed.py [--resolution 64] [--batch 8] [--reps 5] [--steps 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from closed_loop import SMALL_ACT  # noqa: E402


def config_keywords(flags: tuple[str, ...]) -> dict:
    """``--policy.<field>=<value>`` flags (what ``lerobot-train`` is given) as config keywords: ints, floats,
    ``true`` / ``false``, ``null`` as None, else the string."""
    def value(text: str):
        if text in ("true", "false"):
            return text == "true"
        if text == "null":
            return None
        for kind in (int, float):
            try:
                return kind(text)
            except ValueError:
                pass
        return text

    return {flag.split("=", 1)[0].removeprefix("--policy."): value(flag.split("=", 1)[1]) for flag in flags}


SMALL_ACT_KW = config_keywords(SMALL_ACT)
"""bench/closed_loop.py's SMALL_ACT as ACTConfig keywords (the backbone without weights)."""


def features(resolution: int):
    from lerobot.configs.types import FeatureType

    from airvla_synth.config import load_config
    from airvla_synth.export import schema
    from airvla_synth.export.lerobot_compat import dataset_to_policy_features

    config = load_config("ci_tiny", [])
    feats = dataset_to_policy_features(schema.features(config.export, resolution))
    inputs = {k: f for k, f in feats.items() if f.type is not FeatureType.ACTION}
    outputs = {k: f for k, f in feats.items() if f.type is FeatureType.ACTION}
    return inputs, outputs


def make_batch(inputs, outputs, batch: int, chunk: int) -> dict:
    from lerobot.configs.types import FeatureType

    out: dict = {"task": ["fly through the gate and hover over the object"] * batch}
    for key, f in inputs.items():
        out[key] = torch.rand(batch, *f.shape) if f.type is FeatureType.VISUAL else torch.randn(batch, *f.shape)
    for key, f in outputs.items():
        out[key] = torch.randn(batch, chunk, *f.shape)
        out["action_is_pad"] = torch.zeros(batch, chunk, dtype=torch.bool)
    return out


def timed(fn, n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--train-threads", type=int, default=2)
    parser.add_argument("--infer-threads", type=int, default=1)
    args = parser.parse_args()

    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.rtc.configuration_rtc import RTCConfig
    from lerobot_policy_airflow.configuration_airflow import AirflowConfig, GuidanceConfig
    from lerobot_policy_airflow.modeling_airflow import AirflowPolicy

    inputs, outputs = features(args.resolution)
    torch.manual_seed(0)
    flow = AirflowPolicy(AirflowConfig(device="cpu", input_features=inputs, output_features=outputs,
                                       rtc_config=RTCConfig(enabled=True, execution_horizon=10)))
    act = ACTPolicy(ACTConfig(device="cpu", input_features=inputs, output_features=outputs, **SMALL_ACT_KW))
    policies = {"airflow": flow, "small ACT": act}
    params = {name: sum(p.numel() for p in pol.parameters()) for name, pol in policies.items()}
    optims = {name: torch.optim.AdamW(pol.parameters(), lr=1e-4) for name, pol in policies.items()}
    batches = {"airflow": make_batch(inputs, outputs, args.batch, flow.config.chunk_size),
               "small ACT": make_batch(inputs, outputs, args.batch, act.config.chunk_size)}

    def train_step(name):
        pol, opt = policies[name], optims[name]
        pol.train()
        loss, _ = pol.forward(dict(batches[name]))
        opt.zero_grad()
        loss.backward()
        opt.step()

    one = {name: {k: (v[:1] if torch.is_tensor(v) else v[:1]) for k, v in b.items() if k != "action"
                  and k != "action_is_pad"} for name, b in batches.items()}
    aperture = inputs["observation.state"].shape[0] - 1
    closed = dict(one["airflow"])
    closed["observation.state"] = one["airflow"]["observation.state"].clone()
    closed["observation.state"][:, aperture] = -1.0  # normalized aperture 0 (unit statistics: mean 0, std 1)
    with torch.no_grad():
        flow.eval()
        prev = flow.predict_action_chunk(one["airflow"])[0, 5:]

    def chunk(kind):
        if kind == "small ACT":
            act.eval()
            with torch.no_grad():
                return act.predict_action_chunk(one["small ACT"])
        flow.config.guidance = GuidanceConfig(enabled=kind == "airflow rtc+guidance", intent="aperture")
        if kind == "airflow":
            return flow.predict_action_chunk(one["airflow"])
        return flow.predict_action_chunk(closed, inference_delay=3, prev_chunk_left_over=prev)

    train_s: dict[str, list[float]] = {n: [] for n in policies}
    chunk_kinds = ("airflow", "airflow rtc", "airflow rtc+guidance", "small ACT")
    chunk_s: dict[str, list[float]] = {k: [] for k in chunk_kinds}
    for name in policies:  # warm-up
        torch.set_num_threads(args.train_threads)
        train_step(name)
    for _ in range(args.reps):
        torch.set_num_threads(args.train_threads)
        for name in policies:
            train_s[name].append(timed(lambda name=name: train_step(name), args.steps))
        torch.set_num_threads(args.infer_threads)
        for kind in chunk_kinds:
            chunk(kind)
            chunk_s[kind].append(timed(lambda kind=kind: chunk(kind), args.steps))
    print(f"{args.resolution} px, batch {args.batch}, train threads {args.train_threads}, inference threads "
          f"{args.infer_threads}; median of {args.reps} alternating rounds of {args.steps}; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print("| policy | parameters | s per training step | chunk, ms |")
    print("| --- | --- | --- | --- |")
    for kind in chunk_kinds:
        name = "small ACT" if kind == "small ACT" else "airflow"
        train = f"{statistics.median(train_s[name]):.3f}" if kind in policies else ""
        count = f"{params[name] / 1e6:.2f} M" if kind in policies else ""
        print(f"| {kind} | {count} | {train} | {1000 * statistics.median(chunk_s[kind]):.1f} |")


if __name__ == "__main__":
    main()
