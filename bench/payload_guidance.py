"""Payload-aware guidance against hover sag: a trained airflow checkpoint flown with a payload, guidance off / on.

Each arm flies the same ``--episodes`` held-out starts (`evaluation_starts` from ``evaluate.first_attempt``) of
the run's scene with ``sim.payload_kg`` = each of ``--payloads`` added at take-off (``sim.payload_at=0``), the
gripper closed by script from the start (``sim.close_gripper_at=0``: a navigation policy does not command it),
the disturbance observer off (the env turns it off with a payload), and the guidance off or on
(``evaluate.guidance``: ``enabled``, ``intent=aperture`` since the grasp is scripted, one guided arm per
``--scales``). The flights go through `evaluation.rollout.fly_episode` with the evaluator's runtime and
observation codec (``evaluate.execution``, ``latency_s``, ``execution_horizon``, ``observation_codec``, as
`airvla-synth evaluate` flies them: e.g. ``evaluate.execution=rtc evaluate.latency_s=0.1``), the sampler's noise
seeded by the attempt, so the arms differ only by the guidance.

Per arm: success, gate passed, hover given gate, and the altitude error during the final hover: z minus the
episode's drawn goal height over the last ``randomize.hover_window_s`` of every flight that passed the gate
(negative = sag), its mean and the 95th percentile of the sag; and, with ``0`` among ``--payloads``, the
altitude after the gate paired with the unloaded unguided flight from the same start (`paired_against_unloaded`):
the sag the payload causes, with what differs between starts taken out. A flight may pass the gate and then
crash; the final window then holds its fall, which the paired measure leaves out.

    .venv/bin/python bench/payload_guidance.py --config gate_left --run <work dir> --policy <checkpoint> \\
        [--episodes 20] [--payloads 0 0.1 0.2] [--scales 100 300] [--json out.json] [key=value ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from airvla_synth.config import load_config
from airvla_synth.evaluation.lerobot_policy import LeRobotPolicy, checkpoint_folder
from airvla_synth.evaluation.load import SCRIPTED, load_policy, policy_kind
from airvla_synth.evaluation.rollout import evaluation_starts, fly_episode
from airvla_synth.evaluation.summary import mcnemar_exact_p
from airvla_synth.export.schema import dataset_schema
from airvla_synth.sim.env import AirvlaEnv
from airvla_synth.stages.evaluate import execution_summary, observation_codec_of, runtime_of
from airvla_synth.stages.sim_assets import load_run_assets

CRASH_MARGIN_S = 0.5
"""A flight that ends in a collision: its last this many seconds are left out of the post-gate altitude (the fall
into the obstacle is not hover sag), s."""


def fly_arm(config, assets, policy, attempts: list[int]) -> dict:
    env = AirvlaEnv(config, assets, observe_images=policy.needs_images)
    runtime = runtime_of(config, policy)
    codec = observation_codec_of(config, policy)
    window = int(round(config.randomize.hover_window_s * config.control_hz))
    per_frame = config.control_hz // config.fps
    crash_margin = int(round(CRASH_MARGIN_S * config.control_hz))
    errors, rows = [], []
    for attempt in attempts:
        torch.manual_seed(attempt)  # the same sampler noise in every arm: paired starts
        result = fly_episode(env, policy, attempt, runtime=runtime, codec=codec)
        info = result.info
        row = {"attempt": attempt, "success": bool(info["is_success"]), "gate_passed": bool(info["gate_passed"]),
               "reason": info["reason"]}
        if info["gate_passed"]:
            dz = result.path[-window:, 2] - float(env.plan.goal[2])
            errors.append(dz)
            row["hover_dz_mean"] = round(float(dz.mean()), 4)
            # the altitude after the gate, once per frame, less the last CRASH_MARGIN_S before a collision
            first = int(round(info["gate_passed_time"] * config.control_hz))
            last = len(result.path) - (crash_margin if info["collision"] else 0)
            row["post_gate_z"] = [round(float(z), 4) for z in result.path[first:max(first, last):per_frame, 2]]
        rows.append(row)
    n = len(rows)
    gate = sum(r["gate_passed"] for r in rows)
    succ = sum(r["success"] for r in rows)
    dz = np.concatenate(errors) if errors else np.zeros(0)
    reasons: dict[str, int] = {}
    for r in rows:
        reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    return {"episodes": n, "reasons": reasons, "success_rate": succ / n, "gate_passed_rate": gate / n,
            "hover_given_gate_rate": succ / gate if gate else None,
            "hover_dz_mean_m": float(dz.mean()) if dz.size else None,
            "hover_sag_p95_m": float(np.percentile(-dz, 95)) if dz.size else None,
            **execution_summary(config, runtime, codec), "per_episode": rows}


def arm_name(kg: float, scale: float | None | str) -> str:
    """``<kg> kg, guidance off`` (``scale`` None), ``... on`` (the checkpoint's scale: ``"own"``) or ``... on,
    scale <s>``."""
    if scale is None:
        return f"{kg:g} kg, guidance off"
    return f"{kg:g} kg, guidance on" + ("" if scale == "own" else f", scale {scale:g}")


def paired_against_unloaded(arms: dict[str, dict]) -> None:
    """Add to every arm, on the starts where it and the unloaded unguided arm (``0 kg, guidance off``, when flown)
    both passed the gate, its altitude after the gate minus that arm's at the same time after the passage, frame by
    frame over the shorter of the two post-gate flights (``paired_vs_unloaded``: ``dz_mean_m``, the mean over
    starts of each start's mean difference, and ``sag_p95_m``, the 95th percentile of the pooled drop: the sag the
    payload causes, the start, its goal height draw and the policy's own altitude choice taken out); and to each
    guided arm the exact McNemar p of its successes against the unguided arm of the same payload."""
    def by_start(arm):
        return {r["attempt"]: r for r in arm["per_episode"]}

    reference = arms.get(arm_name(0.0, None))
    for arm in arms.values():
        if reference is not None and arm is not reference:
            ref, mine = by_start(reference), by_start(arm)
            diffs = []
            for k, row in mine.items():
                a, b = row.get("post_gate_z"), ref.get(k, {}).get("post_gate_z")
                n = min(len(a or ()), len(b or ()))
                if n:
                    diffs.append(np.asarray(a[:n]) - np.asarray(b[:n]))
            pooled = np.concatenate(diffs) if diffs else np.zeros(0)
            arm["paired_vs_unloaded"] = {"n": len(diffs),
                                         "dz_mean_m": float(np.mean([d.mean() for d in diffs])) if diffs else None,
                                         "sag_p95_m": float(np.percentile(-pooled, 95)) if pooled.size else None}
        unguided = arms.get(arm_name(arm["payload_kg"], None))
        if arm["guidance"] and unguided is not None:
            on, off = by_start(arm), by_start(unguided)
            only_on = sum(on[k]["success"] and not off[k]["success"] for k in on if k in off)
            only_off = sum(off[k]["success"] and not on[k]["success"] for k in on if k in off)
            arm["success_vs_unguided_mcnemar_p"] = mcnemar_exact_p(only_on, only_off)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="gate_left")
    parser.add_argument("--run", required=True, help="the run's work folder (its splat and gripper library)")
    parser.add_argument("--policy", required=True,
                        help="an airflow checkpoint (a lerobot-train output folder), or oracle / oracle_chunks / hover "
                             "(the scripted policies of `airvla-synth evaluate`: one unguided arm per payload, the "
                             "reference of what the executor allows under that load)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--payloads", type=float, nargs="+", default=[0.1, 0.2])
    parser.add_argument("--scales", type=float, nargs="+", default=None,
                        help="evaluate.guidance.scale of the guided arms, one arm each (default: the checkpoint's)")
    parser.add_argument("--json", default=None)
    parser.add_argument("overrides", nargs="*", metavar="key=value")
    args = parser.parse_args()

    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).resolve().parents[1]).stdout.strip()
    doc: dict = {"command": " ".join(["bench/payload_guidance.py", *sys.argv[1:]]), "commit": commit,
                 "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                             "load_average_before": os.getloadavg()},
                 "config": args.config, "policy": args.policy, "episodes": args.episodes, "arms": {}}
    for kg in args.payloads:
        config = load_config(args.config, [f"work_dir={args.run}", f"sim.payload_kg={kg}", "sim.payload_at=0",
                                           "sim.close_gripper_at=0", *args.overrides])
        assets = load_run_assets(config)  # the splat and library once per payload, shared by its arms
        starts = evaluation_starts(config.attempt, assets.spec, args.episodes, config.evaluate.first_attempt,
                                   config.evaluate.starts == "flyable").attempts
        layout = dataset_schema(config.export, config.image_size)
        scripted = policy_kind(args.policy) in SCRIPTED  # replay: refused by load_policy
        for scale in (None,) if scripted else (None, *(args.scales or ["own"])):
            if scripted:
                policy = load_policy(dataclasses.replace(config.evaluate, policy=args.policy), layout, config.fps,
                                     config.mpc, config.sim)
            else:
                guidance = {"enabled": scale is not None, "intent": "aperture"}
                if isinstance(scale, float):
                    guidance["scale"] = scale
                policy = LeRobotPolicy(checkpoint_folder(args.policy), layout, guidance=guidance)
            start = time.perf_counter()
            arm = fly_arm(config, assets, policy, starts)
            arm.update(seconds=round(time.perf_counter() - start, 1), payload_kg=kg, guidance=scale is not None,
                       scale=policy.config.guidance.scale if scale is not None else None)
            name = arm_name(kg, scale)
            doc["arms"][name] = arm
            print(f"{name}: success {arm['success_rate']:.2f}, gate {arm['gate_passed_rate']:.2f}, hover|gate "
                  f"{arm['hover_given_gate_rate']}, hover dz mean {arm['hover_dz_mean_m']}, sag p95 "
                  f"{arm['hover_sag_p95_m']}, ends {arm['reasons']} ({arm['seconds']} s)", flush=True)
    paired_against_unloaded(doc["arms"])
    first = next(iter(doc["arms"].values()))
    print(f"execution {first['execution']}, latency {first['latency_s']} s, observation codec "
          f"{first['observation_codec']}")
    print("| payload, guidance | success | gate passed | hover given gate | final-hover dz mean, m | sag p95, m | "
          "after the gate vs 0 kg off: dz mean, m (starts) | sag p95, m | success vs guidance off: McNemar p |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name, arm in doc["arms"].items():
        def fmt(v, spec=".3f"):
            return "n/a" if v is None else format(v, spec)
        paired = arm.get("paired_vs_unloaded") or {}
        print(f"| {name} | {arm['success_rate']:.2f} | {arm['gate_passed_rate']:.2f} | "
              f"{fmt(arm['hover_given_gate_rate'], '.2f')} | {fmt(arm['hover_dz_mean_m'])} | "
              f"{fmt(arm['hover_sag_p95_m'])} | {fmt(paired.get('dz_mean_m'))} ({paired.get('n', 0)}) | "
              f"{fmt(paired.get('sag_p95_m'))} | "
              f"{fmt(arm.get('success_vs_unguided_mcnemar_p'), '.2f')} |")
    doc["machine"]["load_average_after"] = os.getloadavg()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(doc, f, indent=1)


if __name__ == "__main__":
    main()
