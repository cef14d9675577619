"""The evaluation stage: a policy flown closed loop in the run's splat from held-out starts ->
``<work>/eval/<name>/``.

The starts are randomizer attempts ``evaluate.first_attempt``, ... (`evaluation.rollout.evaluation_starts`),
each flown in `airvla_synth.sim.AirvlaEnv` (state-only when neither the policy nor the video needs the
cameras) by the policy ``evaluate.policy`` names (`evaluation.load`), in the dataset schema the export writes
(the default layout, or with ``export.match`` the matched dataset's: the policy sees its state and cameras and
answers with its actions). The folder holds ``eval.json`` (``schema``: which one, and its ``image_sizes``;
``success_rate`` and its Wilson 95 % interval, the same for gate passage, collisions and goal holds, the mean
minimum frame clearance with its t interval, the end reasons, the skipped attempts, and ``episodes``: one record
per start), ``paths.png`` (the flown paths over the scene by outcome) and, with ``evaluate.video``,
``videos/attempt_<k>.mp4`` (the schema's cameras side by side; default external | forward | downward). The
stage is skipped when nothing it depends on changed (the checkpoint's bytes included).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from tqdm import tqdm

from airvla_synth.artifacts import StageInputs, StageResult, atomic_write_json, run_stage
from airvla_synth.errors import InputError
from airvla_synth.evaluation.codec import FrameCodec
from airvla_synth.evaluation.load import default_name, load_policy, policy_kind, resolve_checkpoint
from airvla_synth.evaluation.plots import VideoWriter, plot_paths
from airvla_synth.evaluation.policies import ReplayPolicy
from airvla_synth.evaluation.rollout import evaluation_starts, fly_episode
from airvla_synth.evaluation.runtime import Runtime, latency_frames
from airvla_synth.evaluation.summary import summarize
from airvla_synth.export.schema import dataset_schema
from airvla_synth.scene.spec import SceneSpec, load_scene
from airvla_synth.sim.env import AirvlaEnv
from airvla_synth.stages.episodes import BatchPaths
from airvla_synth.stages.merge import DATASET_DIR
from airvla_synth.stages.scenes import scene_configs
from airvla_synth.stages.sim_assets import load_run_assets, run_artifact_paths
from airvla_synth.stages.trajectories import STAGE_DIR as TRAJECTORIES_DIR

STAGE_NAME = "evaluate"
EVAL_DIR = "eval"
EVAL_FILE = "eval.json"
PATHS_FILE = "paths.png"
VIDEOS_DIR = "videos"
CODE = ("airvla_synth.evaluation.load", "airvla_synth.evaluation.rollout", "airvla_synth.evaluation.summary",
        "airvla_synth.evaluation.plots", "airvla_synth.evaluation.runtime", "airvla_synth.evaluation.codec",
        "airvla_synth.evaluation.oracle_chunks")
"""The library the stage runs: its import closure is part of the stage's inputs."""


ROW_KEYS = ("success_rate", "success_rate_ci95", "success_count", "gate_passed_rate", "gate_passed_rate_ci95",
            "gate_passed_count", "collision_rate", "collision_rate_ci95", "hover_given_gate_rate",
            "hover_given_gate_rate_ci95", "outcomes", "reasons", "seconds")
"""The numbers of a scene's row in a several-scene ``eval.json`` (those its own ``eval.json`` has)."""
RUNTIME_KEYS = ("execution", "latency_s", "latency_frames", "observation_codec")


def inference_summary(records: list[dict]) -> dict:
    """Policy calls over an evaluation (from the episodes' ``inference`` logs): count, mean and max wall seconds
    per call, and the codec's wall seconds per call; {} when the policy acted every frame itself."""
    logs = [r["inference"] for r in records if "inference" in r]
    if not logs:
        return {}
    calls = sum(log["calls"] for log in logs)
    total = sum(log["calls"] * (log["wall_s_mean"] or 0.0) for log in logs)
    codec = sum(r.get("codec_s", 0.0) for r in records)
    return {"inference": {"calls": calls, "wall_s_mean": round(total / max(calls, 1), 5),
                          "wall_s_max": max((log["wall_s_max"] or 0.0) for log in logs),
                          "held_frames": sum(log["held_frames"] for log in logs),
                          "codec_s_per_call": round(codec / max(calls, 1), 5)}}


def evaluation_name(config) -> str:
    """``evaluate.name``, or the policy's default name."""
    return config.evaluate.name or default_name(config.evaluate.policy)


def evaluation_dir(config) -> Path:
    """``<work>/eval/<name>``."""
    return config.work_path / EVAL_DIR / evaluation_name(config)


def evaluate_inputs(config, spec: SceneSpec, images: bool) -> StageInputs:
    """What an evaluation depends on: the seed, rates and every section the env, the plant and the renders
    read, the dataset schema the env speaks (`dataset_schema`: with ``export.match`` what the matched dataset
    fixes), the ``evaluate`` section (not ``name``), the scene spec, the splat and gripper library (when it
    renders) and the checkpoint's files (a checkpoint policy), and the code."""
    render = dataclasses.asdict(config.render)
    render.pop("threads", None)
    evaluate = dataclasses.asdict(config.evaluate)
    evaluate.pop("name", None)
    evaluate.pop("scenes", None)
    files: list[Path] = list(run_artifact_paths(config)) if images else []
    if policy_kind(config.evaluate.policy) == "checkpoint":
        files.append(resolve_checkpoint(config.evaluate.policy))
    if policy_kind(config.evaluate.policy) == "replay" and config.evaluate.replay_run:
        dataset, _ = replay_run_folders(config)
        files.extend(sorted((dataset / "data").glob("chunk-*/file-*.parquet")))
    layout = dataset_schema(config.export, config.image_size).summary()  # a matched dataset's schema included
    values = (config.seed, config.fps, config.control_hz, config.resolution, config.vehicle, config.reference,
              config.mpc, config.simulation, config.disturbances, config.randomize, config.sim, render,
              config.compositing, config.export, layout, evaluate, images, spec.values())
    return StageInputs(values=values, files=tuple(files), code=CODE)


def replay_run_folders(config) -> tuple[Path, list[Path]]:
    """The dataset and the trajectory folders (``run``'s batch one first, then ``trajectories``') of the finished
    run ``evaluate.replay_run``; InputError naming the key when it is unset."""
    run = config.evaluate.replay_run
    if not run:
        raise InputError("policy=replay needs evaluate.replay_run=<work folder of a finished run>", None,
                         "evaluate.replay_run")
    replayed = config.replace(work_dir=str(run))
    return replayed.work_path / DATASET_DIR, [BatchPaths.of(replayed).trajectories,
                                              replayed.work_path / TRAJECTORIES_DIR]


def replay_policy(config, layout) -> ReplayPolicy:
    """`ReplayPolicy` of the run ``evaluate.replay_run``, in the dataset schema ``layout``."""
    dataset, trajectories = replay_run_folders(config)
    return ReplayPolicy(dataset, trajectories, layout)


def runtime_of(config, policy) -> Runtime | None:
    """The chunk runtime of ``policy`` (``evaluate.execution``, ``latency_s``), None for a scripted policy (it acts
    every frame, no latency); InputError on ``evaluate.execution`` for ``rtc`` with a policy without RTC."""
    cfg = config.evaluate
    if not getattr(policy, "chunked", False):
        return None
    if cfg.execution == "rtc" and not policy.supports_rtc:
        raise InputError(f"execution rtc needs a policy whose supports_rtc() is true; {policy.name} has none "
                         "(execution: ideal | sync | async | ensemble)", None, "evaluate.execution")
    return Runtime(cfg.execution, cfg.latency_s, config.fps, cfg.execution_horizon)


def observation_codec_of(config, policy) -> FrameCodec | None:
    """The codec a policy's camera images pass through before it sees them (``evaluate.observation_codec:
    dataset``: the export's video settings), None for ``raw`` or a policy without images."""
    if config.evaluate.observation_codec == "dataset" and policy.needs_images:
        return FrameCodec.from_export(config.export, config.fps)
    return None


def execution_summary(config, runtime: Runtime | None, codec: FrameCodec | None) -> dict:
    """What ``eval.json`` says about the runtime: the mode actually run, its latency, the observation codec."""
    cfg = config.evaluate
    if runtime is None:
        return {"execution": "every_frame", "latency_s": 0.0, "latency_frames": 0, "observation_codec": "raw"}
    frames = None if cfg.latency_s == "measured" else latency_frames(float(cfg.latency_s), config.fps)
    return {"execution": runtime.execution, "latency_s": cfg.latency_s, "execution_horizon": runtime.horizon,
            "latency_frames": 0 if runtime.execution == "ideal" else frames,
            "observation_codec": "dataset" if codec is not None else "raw"}


def evaluate_stage(config, force: bool = False, progress: bool = True) -> StageResult:
    """Run the evaluation into ``<work>/eval/<name>/`` (skipped when its inputs are unchanged); with
    ``evaluate.scenes``, one per scene (in each scene's work folder) and the pooled ``eval.json``
    (`evaluate_scenes`)."""
    if config.evaluate.scene_names():
        return evaluate_scenes(config, force=force, progress=progress)
    return evaluate_one(config, force=force, progress=progress)


def evaluate_scenes(config, force: bool = False, progress: bool = True) -> StageResult:
    """The same policy flown in each of ``evaluate.scenes`` (`stages.scenes.scene_configs`: each scene's work folder
    ``<work_dir>/<scene>``, or ``outputs/<scene>`` without a ``work_dir``), then ``<work>/eval/<name>/eval.json``
    with ``scenes`` (one row per scene: its rates, intervals, counts, folder) and the pooled rates over all their
    episodes (each episode record names its ``scene``)."""
    name = evaluation_name(config)
    configs = scene_configs(config, config.evaluate.scene_names(), config.work_dir, "evaluate.scenes")
    one = dataclasses.replace(config.evaluate, scenes=None)
    results = [evaluate_one(dataclasses.replace(c, evaluate=one), force=force, progress=progress) for c in configs]
    docs = [json.loads((r.path / EVAL_FILE).read_text()) for r in results]
    records = [{**e, "scene": d["scene"]} for d in docs for e in d["episodes"]]
    summary = summarize(records)
    rows = [{"scene": d["scene"], "eval": str(r.path / EVAL_FILE), "episodes_flown": d["episodes_flown"],
             **{k: d[k] for k in ROW_KEYS if k in d}} for d, r in zip(docs, results, strict=True)]
    out = config.work_path / EVAL_DIR / name
    out.mkdir(parents=True, exist_ok=True)
    doc = {"policy": config.evaluate.policy, "policy_kind": docs[0]["policy_kind"], "name": name,
           "scenes": rows, "scene": "+".join(d["scene"] for d in docs), "seed": config.seed,
           "episodes_flown": len(records), **{k: docs[0][k] for k in RUNTIME_KEYS if k in docs[0]}, **summary,
           "seconds": round(sum(d["seconds"] for d in docs), 2), "episodes": records}
    atomic_write_json(out / EVAL_FILE, doc)
    keys = ("name", "policy", "episodes_flown", "success_rate", "success_rate_ci95", "gate_passed_rate",
            "collision_rate", "mean_min_frame_clearance_m", "reasons", "seconds")
    return StageResult(STAGE_NAME, out, any(r.ran for r in results), {k: doc[k] for k in keys})


def evaluate_one(config, force: bool = False, progress: bool = True) -> StageResult:
    """One scene's evaluation into ``<work>/eval/<name>/``."""
    cfg = config.evaluate
    spec = load_scene(config.scene_dir)
    # a checkpoint whose features do not fit the env fails here
    layout = dataset_schema(config.export, config.image_size)
    if policy_kind(cfg.policy) == "replay":
        policy = replay_policy(config, layout)
    else:
        policy = load_policy(cfg, layout, config.fps, config.mpc, config.sim)
    name = evaluation_name(config)
    kind = policy_kind(cfg.policy)
    runtime = runtime_of(config, policy)
    codec = observation_codec_of(config, policy)
    images = bool(policy.needs_images or cfg.video)
    assets = load_run_assets(config, images=images, progress=progress)  # makes the splat and library if need be

    def build(out: Path) -> dict:
        start = time.perf_counter()
        starts = evaluation_starts(config.attempt, spec, cfg.episodes, cfg.first_attempt, cfg.starts == "flyable")
        if kind == "replay":  # a finished run's episodes, each from its own attempt
            starts = dataclasses.replace(starts, attempts=list(policy.attempts), skipped={})
        env = AirvlaEnv(config, assets, observe_images=images)
        records, paths = [], []
        bar = tqdm(starts.attempts, desc=f"evaluate {name}", unit="episode", disable=not progress)
        for attempt in bar:
            if cfg.video:
                video = Path(VIDEOS_DIR) / f"attempt_{attempt:07d}.mp4"
                with VideoWriter(out / video, config.fps) as writer:
                    result = fly_episode(env, policy, attempt, on_frame=writer.add, runtime=runtime, codec=codec)
            else:
                result = fly_episode(env, policy, attempt, runtime=runtime, codec=codec)
            record = result.record()
            if kind == "replay":
                record.update(policy.episode_fields(attempt, result.path))
            if cfg.video:
                record["video"] = str(video)
            records.append(record)
            paths.append(result.path)
            bar.set_postfix(success=f"{sum(r['success'] for r in records)}/{len(records)}")
        bar.close()
        seconds = time.perf_counter() - start
        frames = sum(r["steps"] for r in records)
        summary = summarize(records)
        doc = {"policy": cfg.policy, "policy_kind": kind, "name": name, "scene": spec.name, "seed": config.seed,
               "first_attempt": cfg.first_attempt, "starts": cfg.starts, "episodes_flown": len(records),
               "resolution": config.resolution, "schema": env.schema.describe(),
               "image_sizes": {c: str(s) for c, s in env.schema.image_sizes.items()},
               "max_episode_s": config.sim.max_episode_s,
               "disturbances": config.disturbances.enabled, **execution_summary(config, runtime, codec),
               **inference_summary(records), **summary,
               "skipped": [{"attempt": k, "reason": r} for k, r in starts.skipped.items()],
               "seconds": round(seconds, 2), "frames": frames,
               "seconds_per_frame": round(seconds / max(frames, 1), 5), "episodes": records}
        atomic_write_json(out / EVAL_FILE, doc)
        lo, hi = summary["success_rate_ci95"]
        plot_paths(spec, records, paths, out / PATHS_FILE,
                   title=f"{spec.name}: {name}, success {summary['success_count']}/{len(records)} "
                         f"(95 % CI {lo:.2f}-{hi:.2f}), seed {config.seed}, attempts from {cfg.first_attempt}")
        return {key: doc[key] for key in ("name", "policy", "episodes_flown", "success_rate", "success_rate_ci95",
                                          "gate_passed_rate", "collision_rate", "mean_min_frame_clearance_m",
                                          "reasons", "seconds")}

    return run_stage(STAGE_NAME, evaluation_dir(config), evaluate_inputs(config, spec, images), build, force=force)


def one_line(result: StageResult) -> str:
    """The command's one-line summary."""
    s = result.summary
    lo, hi = s["success_rate_ci95"]
    skipped = "" if result.ran else " (unchanged, skipped)"
    reasons = ", ".join(f"{k} {v}" for k, v in s["reasons"].items())
    return (f"{s['name']}: success {s['success_rate']:.2f} (95 % CI {lo:.2f}-{hi:.2f}) over {s['episodes_flown']} "
            f"starts, gate passed {s['gate_passed_rate']:.2f}, collisions {s['collision_rate']:.2f}; {reasons} -> "
            f"{result.path / EVAL_FILE}{skipped}")
