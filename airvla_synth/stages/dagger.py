"""The DAgger stage (``airvla-synth dagger``): rounds of on-policy recovery data in the splat.

Round k (1 .. ``dagger.rounds``) in ``<work>/dagger/round_<k>/``, each step a stage of its own
(`airvla_synth.artifacts.run_stage`: skipped when its inputs are unchanged, resumed where a killed run stopped):

1. ``flights/``: the round's policy (round 1: ``dagger.policy``; later: ``round_<k-1>/train``) flown closed loop
   in `sim.AirvlaEnv` from the round's ``dagger.episodes`` starts (`round_starts`: randomizer attempts from
   ``dagger.first_attempt``, with ``evaluate.starts``), with the evaluation's runtime (`evaluation.rollout.fly_episode`
   with ``evaluate.execution``, ``latency_s`` and ``observation_codec``: `stages.evaluate.runtime_of`). Per flight,
   ``attempt_<a>.npz`` holds the visited states, one per frame the policy flew (the state it flew that frame from:
   ``t`` [F] s, ``x`` [F, 10] p, v, q_WB, gripper ``aperture`` / ``command`` [F], ``gate_passed`` [F], and
   ``policy_setpoint`` [F, 4]: the command the policy's action executed from it, x, y, z, yaw), and
   ``attempt_<a>.json`` its evaluation record (success, outcome, ...).
2. ``labels/``: every visited state labelled by the expert (`dagger.expert.expert_label`: the randomizer's plan
   re-planned from that state, flown by the data's expert) or dropped with the plan check's reason. Each run of
   consecutive labelled states becomes a frame log (`randomize.trajectory_files.write_frame_log`: the states,
   ``setpoint`` = the expert's commands) indexed ``<flight's place in the round> x 1000 + <run>``;
   ``flight_<a>.json`` counts the flight's visited, labelled and dropped states.
3. ``shards/``: each frame log rendered and exported as a one-episode dataset by the batch's own path
   (`stages.episodes.write_episode_shard`: the cameras at the logged states with the flight's gate pose and look,
   the gripper composited, the action naming the logged command in the config's dataset schema), so a labelled
   frame's action is what the data's export writes for the expert at that state.
4. ``dataset/``: the previous round's set (round 1: ``dagger.dataset``) followed by the new episodes
   (`export.merge.merge_datasets`); ``dagger.json`` beside it: ``visited``, ``labelled``, ``dropped`` (states),
   ``dropped_reasons``, ``success_rate`` (with its Wilson interval and the outcomes) of the round's flights, the
   episode counts and the seconds of each step.
5. ``train/`` (every round but the last): ``lerobot-train`` on ``dataset/`` with the checkpoint's own
   ``train_config.json`` (policy type and every argument), ``dagger.steps`` steps (null: its own); the log in
   ``train.log``. An interrupted training starts again.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from airvla_synth import episode as ep
from airvla_synth.artifacts import (
    StageInputs,
    StageResult,
    atomic_save_npz,
    atomic_write_json,
    clean_partials,
    file_digest,
    read_stamp,
    run_stage,
)
from airvla_synth.dagger.expert import label_states, labelled_runs
from airvla_synth.dagger.visits import VisitedStates
from airvla_synth.errors import InputError
from airvla_synth.evaluation.lerobot_policy import checkpoint_folder
from airvla_synth.evaluation.load import load_policy
from airvla_synth.evaluation.rollout import evaluation_starts, fly_episode
from airvla_synth.evaluation.summary import summarize
from airvla_synth.export.dataset_info import DatasetInfo
from airvla_synth.export.lerobot import is_complete_dataset, read_synthesis_table
from airvla_synth.export.merge import merge_datasets
from airvla_synth.export.schema import DatasetSchema, dataset_schema
from airvla_synth.randomize.attempt import draw_attempt
from airvla_synth.randomize.plans import placed_scene
from airvla_synth.randomize.trajectory_files import read_attempt, write_frame_log
from airvla_synth.scene.spec import SceneSpec, load_scene
from airvla_synth.sim.env import AirvlaEnv
from airvla_synth.stages.episodes import write_episode_shard
from airvla_synth.stages.evaluate import evaluate_inputs, observation_codec_of, runtime_of
from airvla_synth.stages.sim_assets import load_run_assets, make_run_assets

DAGGER_DIR = "dagger"
FLIGHTS_DIR = "flights"
LABELS_DIR = "labels"
SHARDS_DIR = "shards"
DATASET_DIR = "dataset"
TRAIN_DIR = "train"
DAGGER_FILE = "dagger.json"
TRAIN_LOG = "train.log"
SEGMENT_STRIDE = 1000
"""A frame log's index: the flight's place in the round x this + the run's place in the flight."""
FLIGHT_CODE = ("airvla_synth.evaluation.load", "airvla_synth.evaluation.rollout", "airvla_synth.evaluation.runtime",
               "airvla_synth.evaluation.codec", "airvla_synth.evaluation.summary", "airvla_synth.dagger.visits")
LABEL_CODE = ("airvla_synth.dagger.expert", "airvla_synth.randomize.trajectory_files", "airvla_synth.stages.dagger")
SHARD_CODE = ("airvla_synth.stages.episodes", "airvla_synth.stages.dagger")
"""The labels and shards also digest this module (it writes their files); the flights do not (their recorder is
`dagger.visits`), so editing it never flies again."""
FIELD_POLICY, FIELD_DATASET, FIELD_FIRST = "dagger.policy", "dagger.dataset", "dagger.first_attempt"


@dataclass(frozen=True)
class RoundPaths:
    """The folders of round ``k`` under ``<work>/dagger/round_<k>``."""

    root: Path

    @staticmethod
    def of(config, k: int) -> RoundPaths:
        return RoundPaths(config.work_path / DAGGER_DIR / f"round_{k}")

    @property
    def flights(self) -> Path:
        return self.root / FLIGHTS_DIR

    @property
    def labels(self) -> Path:
        return self.root / LABELS_DIR

    @property
    def shards(self) -> Path:
        return self.root / SHARDS_DIR

    @property
    def dataset(self) -> Path:
        return self.root / DATASET_DIR

    @property
    def train(self) -> Path:
        return self.root / TRAIN_DIR

    @property
    def summary(self) -> Path:
        return self.root / DAGGER_FILE


def flight_stem(folder: Path, attempt: int) -> Path:
    return folder / f"attempt_{attempt:07d}"


def label_journal(folder: Path, attempt: int) -> Path:
    return folder / f"flight_{attempt:07d}.json"


def shard_name(index: int) -> str:
    return f"episode_{index:07d}"


# ----------------------------------------------------------------------------- input checks
def schema_mismatch(layout: DatasetSchema, fps: int, robot_type: str | None, info: DatasetInfo) -> list[str]:
    """What keeps the episodes this config writes (``layout`` at ``fps``) from merging with the dataset ``info``:
    fps, robot type, feature keys, dtypes, shapes and names (the merge itself checks the video encodings too)."""
    out = []
    if info.fps != fps:
        out.append(f"fps: {fps} (this config) vs {info.fps}")
    if info.robot_type != robot_type:
        out.append(f"robot_type: {robot_type!r} (this config) vs {info.robot_type!r}")
    mine = layout.features()
    for key in sorted(set(mine) ^ set(info.features)):
        out.append(f"{key}: only in {'this config' if key in mine else info.root}")
    for key in (k for k in mine if k in info.features):
        for part in ("dtype", "shape", "names"):
            a, b = mine[key].get(part), info.features[key].get(part)
            if part == "shape":
                a, b = list(a or []), list(b or [])
            if a != b:
                out.append(f"{key} {part}: {a} (this config) vs {b}")
    return out


def checked_inputs(config, spec: SceneSpec, starts: list[list[int]]) -> tuple[Path, Path]:
    """(round 1's checkpoint folder, the training set root); InputError naming the key (and file) for a missing
    checkpoint, a folder that is not a dataset, a dataset whose schema differs from the one this config writes,
    and starts that overlap the evaluation's or the dataset's attempts."""
    cfg = config.dagger
    if not cfg.policy:
        raise InputError("dagger needs the checkpoint to fly: policy=<LeRobot checkpoint folder>", None, FIELD_POLICY)
    checkpoint = checkpoint_folder(cfg.policy)
    if checkpoint is None:
        raise InputError(f"not a LeRobot checkpoint: no config.json in {cfg.policy!r}, its pretrained_model/ or its "
                         "checkpoints/last/pretrained_model/", cfg.policy, FIELD_POLICY)
    if cfg.rounds > 1 and not (checkpoint / "train_config.json").is_file():
        raise InputError("the checkpoint has no train_config.json (lerobot-train saves one): the next round's policy "
                         "is trained with its arguments", checkpoint, FIELD_POLICY)
    if not cfg.dataset:
        raise InputError("dagger needs the policy's training set: dagger.dataset=<LeRobot dataset root>", None,
                         FIELD_DATASET)
    dataset = Path(cfg.dataset)
    info = DatasetInfo.read(dataset, FIELD_DATASET)
    if not is_complete_dataset(dataset):
        raise InputError("not a complete LeRobot dataset (meta/info.json, episodes and data)", dataset, FIELD_DATASET)
    problems = schema_mismatch(dataset_schema(config.export, config.image_size), config.fps, config.export.robot_type,
                               info)
    if problems:
        raise InputError("its schema differs from the episodes this config writes, so they cannot be merged:\n  "
                         + "\n  ".join(problems), info.info_path, FIELD_DATASET)
    flown = {a for round_ in starts for a in round_}
    ev = config.evaluate
    held_out = set(evaluation_starts(config.attempt, spec, ev.episodes, ev.first_attempt,
                                     ev.starts == "flyable").attempts)
    if flown & held_out:
        raise InputError(f"the dagger starts (attempts {min(flown)}-{max(flown)}) overlap the evaluation's "
                         f"({min(held_out)}-{max(held_out)}, evaluate.first_attempt): move one of them", None,
                         FIELD_FIRST)
    table = read_synthesis_table(dataset)
    if "attempt_index" in table.columns:
        same_seed = table[table["seed"] == config.seed] if "seed" in table.columns else table
        used = flown & {int(a) for a in same_seed["attempt_index"].dropna()}
        if used:
            raise InputError(f"{len(used)} dagger starts (e.g. attempt {min(used)}) are attempts of the training set "
                             f"{dataset} under seed {config.seed}: move dagger.first_attempt", None, FIELD_FIRST)
    return checkpoint, dataset


def round_starts(config, spec: SceneSpec) -> list[list[int]]:
    """The starts of each round: ``dagger.rounds x dagger.episodes`` consecutive randomizer attempts from
    ``dagger.first_attempt`` (with ``evaluate.starts: flyable``, those whose plan the randomizer would fly), the
    k-th ``episodes`` of them for round k."""
    cfg = config.dagger
    attempts = evaluation_starts(config.attempt, spec, cfg.rounds * cfg.episodes, cfg.first_attempt,
                                 config.evaluate.starts == "flyable").attempts
    return [attempts[k * cfg.episodes:(k + 1) * cfg.episodes] for k in range(cfg.rounds)]


# ----------------------------------------------------------------------------- 1. flights
def flight_config(config, policy: str, attempts: list[int]):
    """``config`` with the ``evaluate`` section flying ``policy`` from ``attempts`` (no video): what the round's
    flights depend on, in the evaluation's terms."""
    evaluate = dataclasses.replace(config.evaluate, policy=policy, episodes=len(attempts), first_attempt=attempts[0],
                                   video=False, name=None, scenes=None)
    return config.replace(evaluate=evaluate)


def flights_step(config, spec: SceneSpec, paths: RoundPaths, policy: str, attempts: list[int], assets,
                 progress: bool) -> StageResult:
    """Step 1 of a round (module docstring) into ``paths.flights``."""
    flown = flight_config(config, policy, attempts)
    layout = dataset_schema(config.export, config.image_size)
    loaded = load_policy(flown.evaluate, layout, config.fps, config.mpc, config.sim)
    images = bool(loaded.needs_images)
    base = evaluate_inputs(flown, spec, images)
    inputs = StageInputs(values=(*base.values, "dagger-flights"), files=base.files, code=(*base.code, *FLIGHT_CODE))

    def build(out: Path) -> dict:
        clean_partials(out)
        runtime = runtime_of(flown, loaded)
        codec = observation_codec_of(config, loaded)
        env = None
        records = []
        for attempt in tqdm(attempts, desc=f"dagger {paths.root.name}: flights", unit="episode", disable=not progress):
            stem = flight_stem(out, attempt)
            if not stem.with_suffix(".json").is_file():
                if env is None:
                    env = AirvlaEnv(config, assets(images), observe_images=images)
                visited = VisitedStates()
                result = fly_episode(env, loaded, attempt, runtime=runtime, codec=codec, on_state=visited)
                atomic_save_npz(stem.with_suffix(".npz"), **visited.arrays(env))
                atomic_write_json(stem.with_suffix(".json"), {**result.record(), "task": env.task})
            records.append(json.loads(stem.with_suffix(".json").read_text()))
        summary = summarize(records)
        return {"attempts": attempts, "policy": policy, "episodes_flown": len(records),
                "visited": sum(r["steps"] for r in records),
                **{k: summary[k] for k in ("success_rate", "success_rate_ci95", "success_count", "gate_passed_rate",
                                           "outcomes")},
                "seconds": round(sum(r["seconds"] for r in records), 3)}

    return run_stage("dagger_flights", paths.flights, inputs, build, resumable=True, goal=attempts)


# ----------------------------------------------------------------------------- 2. labels
def label_flight(config, spec: SceneSpec, flights: Path, out: Path, attempt: int, place: int, round_k: int,
                 policy: str) -> dict:
    """Label flight ``attempt`` (the ``place``-th of round ``round_k``) and write its frame logs into ``out``
    (module docstring); returns its journal entry (written last)."""
    start = time.perf_counter()
    with np.load(flight_stem(flights, attempt).with_suffix(".npz")) as z:
        visited = {k: z[k] for k in z.files}
    plan, _, _ = draw_attempt(config.attempt, spec, attempt)
    placed = placed_scene(spec, plan.gate_pose)
    n = len(visited["t"])
    setpoints, reasons = label_states(config.attempt, placed, plan, visited["x"], visited["gate_passed"])
    labelled = np.array([r == "" for r in reasons], dtype=bool)
    runs = labelled_runs(labelled)
    vehicle = config.vehicle
    segments = []
    for r, (i, j) in enumerate(runs):
        index = place * SEGMENT_STRIDE + r
        record = {"scene": spec.name, "seed": config.seed, "attempt_index": attempt, "kind": "dagger",
                  "task": plan.task, "reason": None, "draws": plan.draws(),
                  "metrics": {"dagger_round": round_k, "flight_attempt": attempt, "first_frame": i, "frames": j - i,
                              "policy": policy},
                  "vehicle": {"mass": vehicle.mass, "k_th": vehicle.k_th}}
        write_frame_log(out, index, record, np.arange(j - i) / config.fps, visited["x"][i:j],
                        visited["aperture"][i:j], visited["command"][i:j], setpoints[i:j])
        segments.append({"index": index, "first_frame": i, "frames": j - i})
    atomic_save_npz(out / f"flight_{attempt:07d}.npz", setpoint=setpoints, labelled=labelled)
    entry = {"attempt": attempt, "visited": n, "labelled": int(labelled.sum()), "dropped": int(n - labelled.sum()),
             "dropped_reasons": dict(Counter(r for r in reasons if r)), "segments": segments,
             "seconds": round(time.perf_counter() - start, 3)}
    atomic_write_json(label_journal(out, attempt), entry)
    return entry


def labels_step(config, spec: SceneSpec, paths: RoundPaths, flights: StageResult, round_k: int,
                progress: bool) -> StageResult:
    """Step 2 of a round (module docstring) into ``paths.labels``."""
    attempts = flights.summary["attempts"]
    policy = flights.summary["policy"]
    inputs = StageInputs(values=(read_stamp(flights.path).get("inputs"), round_k), code=LABEL_CODE)

    def build(out: Path) -> dict:
        clean_partials(out)
        entries = []
        for place, attempt in enumerate(tqdm(attempts, desc=f"dagger {paths.root.name}: labels", unit="flight",
                                             disable=not progress)):
            journal = label_journal(out, attempt)
            entries.append(json.loads(journal.read_text()) if journal.is_file() else
                           label_flight(config, spec, flights.path, out, attempt, place, round_k, policy))
        reasons: Counter = Counter()
        for e in entries:
            reasons.update(e["dropped_reasons"])
        return {"attempts": attempts, "visited": sum(e["visited"] for e in entries),
                "labelled": sum(e["labelled"] for e in entries), "dropped": sum(e["dropped"] for e in entries),
                "dropped_reasons": dict(reasons),
                "segments": [[attempt, s["index"]] for e, attempt in zip(entries, attempts, strict=True)
                             for s in e["segments"]],
                "seconds": round(sum(e["seconds"] for e in entries), 3)}

    return run_stage("dagger_labels", paths.labels, inputs, build, resumable=True, goal=attempts)


# ----------------------------------------------------------------------------- 3. shards
def shards_step(config, spec: SceneSpec, paths: RoundPaths, labels: StageResult, assets,
                artifacts: tuple[Path, Path], progress: bool) -> StageResult:
    """Step 3 of a round (module docstring) into ``paths.shards``."""
    segments = [tuple(s) for s in labels.summary["segments"]]
    values = (read_stamp(labels.path).get("inputs"), config.seed, config.resolution, config.fps, config.render,
              config.compositing, config.export, dataset_schema(config.export, config.image_size).summary(),
              config.randomize.appearance, spec.values())
    inputs = StageInputs(values=values, files=artifacts, code=SHARD_CODE)

    def build(out: Path) -> dict:
        clean_partials(out)
        done = []
        for attempt, index in tqdm(segments, desc=f"dagger {paths.root.name}: render + export", unit="episode",
                                   disable=not progress):
            shard = out / shard_name(index)
            record = out / f"{shard_name(index)}.json"
            if not record.is_file():
                traj = read_attempt(labels.path, index)
                frames = dataclasses.replace(ep.sample_frames(traj.t, traj.x, traj.gripper_aperture,
                                                              traj.gripper_command, config.fps, setpoint=traj.setpoint),
                                             last_commanded=True)  # every frame's command is the expert's
                if len(frames) != len(traj.t):
                    raise RuntimeError(f"frame log {index}: {len(traj.t)} states sampled as {len(frames)} frames")
                sim = assets(True)
                start = time.perf_counter()
                write_episode_shard(config, spec, attempt, traj, frames, shard, sim.gaussians, sim.library)
                atomic_write_json(record, {"frames": len(frames), "seconds": round(time.perf_counter() - start, 3)})
            done.append(json.loads(record.read_text()))
        return {"episodes": len(done), "shards": [shard_name(i) for _, i in segments],
                "frames": sum(d["frames"] for d in done), "seconds": round(sum(d["seconds"] for d in done), 3)}

    return run_stage("dagger_shards", paths.shards, inputs, build, resumable=True, goal=[i for _, i in segments])


# ----------------------------------------------------------------------------- 4. the merged set
def merge_step(config, paths: RoundPaths, previous: Path, previous_key: str, shards: StageResult) -> StageResult:
    """Step 4 of a round: ``previous`` (its identity ``previous_key``) + the round's shards -> ``paths.dataset``."""
    sources = [previous, *(shards.path / name for name in shards.summary["shards"])]
    inputs = StageInputs(values=(config.export.repo_id, previous_key, read_stamp(shards.path).get("inputs"),
                                 shards.summary["shards"]), code=("airvla_synth.export.merge",))

    def build(out: Path) -> dict:
        merge_datasets(sources, out, config.export.repo_id)
        return {"episodes": DatasetInfo.read(out, FIELD_DATASET).total_episodes,
                "previous_episodes": DatasetInfo.read(previous, FIELD_DATASET).total_episodes,
                "new_episodes": len(sources) - 1}

    return run_stage("dagger_merge", paths.dataset, inputs, build, create=False)


# ----------------------------------------------------------------------------- 5. training
def lerobot_train_command(checkpoint: Path, dataset: Path, out: Path, steps: int | None, job: str) -> list[str]:
    """``lerobot-train`` with ``checkpoint``'s ``train_config.json`` (policy type, its arguments, batch size, seed,
    ...) on ``dataset`` into ``out``, for ``steps`` steps (None: the config's own), saving at the end."""
    config = json.loads((checkpoint / "train_config.json").read_text())
    steps = int(steps or config["steps"])
    script = Path(sys.executable).with_name("lerobot-train")
    return [str(script), f"--config_path={checkpoint / 'train_config.json'}", f"--dataset.root={dataset}",
            f"--output_dir={out}", f"--steps={steps}", f"--save_freq={steps}", "--resume=false", f"--job_name={job}",
            "--wandb.enable=false", "--policy.push_to_hub=false"]


def train_step(config, paths: RoundPaths, checkpoint: Path, merged: StageResult, progress: bool) -> StageResult:
    """Step 5 of a round (module docstring) into ``paths.train``."""
    inputs = StageInputs(values=(read_stamp(merged.path).get("inputs"), config.dagger.steps),
                         files=(checkpoint / "train_config.json",), code=("airvla_synth.stages.dagger",))
    log = paths.root / TRAIN_LOG

    def build(out: Path) -> dict:
        command = lerobot_train_command(checkpoint, merged.path, out, config.dagger.steps, f"dagger_{paths.root.name}")
        if progress:
            print(f"dagger {paths.root.name}: training ({' '.join(command[2:5])}; log {log})", file=sys.stderr)
        start = time.perf_counter()
        env = {**os.environ, "HF_HUB_OFFLINE": "1"}
        with open(log, "w") as fh:
            done = subprocess.run(command, stdout=fh, stderr=subprocess.STDOUT, env=env, check=False)
        if done.returncode != 0:
            tail = "\n".join(log.read_text().splitlines()[-15:])
            raise RuntimeError(f"lerobot-train failed with exit status {done.returncode} (log {log}):\n{tail}")
        return {"command": command, "seconds": round(time.perf_counter() - start, 2)}

    return run_stage("dagger_train", paths.train, inputs, build, create=False)


# ----------------------------------------------------------------------------- the rounds
def dagger_stage(config, progress: bool = True) -> StageResult:
    """Every round (module docstring); returns the last round's merged set with ``dagger.json``'s numbers."""
    spec = load_scene(config.scene_dir)
    starts = round_starts(config, spec)
    checkpoint, previous = checked_inputs(config, spec, starts)
    previous_key = file_digest(previous / "meta")

    @functools.cache
    def assets(images: bool):
        return load_run_assets(config, images=images, progress=progress)

    artifacts = make_run_assets(config, progress)
    policy = config.dagger.policy
    ran = False
    summary: dict = {}
    for k in range(1, config.dagger.rounds + 1):
        paths = RoundPaths.of(config, k)
        flights = flights_step(config, spec, paths, policy, starts[k - 1], assets, progress)
        labels = labels_step(config, spec, paths, flights, k, progress)
        shards = shards_step(config, spec, paths, labels, assets, artifacts, progress)
        merged = merge_step(config, paths, previous, previous_key, shards)
        steps = [flights, labels, shards, merged]
        if k < config.dagger.rounds:
            trained = train_step(config, paths, checkpoint, merged, progress)
            steps.append(trained)
            policy = str(trained.path)
        ran = ran or any(s.ran for s in steps)
        summary = round_summary(config, k, flights, labels, shards, merged, steps[4] if len(steps) > 4 else None)
        atomic_write_json(paths.summary, summary)
        previous, previous_key = merged.path, read_stamp(merged.path).get("inputs")
    return StageResult("dagger", previous, ran, summary)


def round_summary(config, k: int, flights: StageResult, labels: StageResult, shards: StageResult,
                  merged: StageResult, trained: StageResult | None) -> dict:
    """``dagger.json`` of round ``k`` (module docstring)."""
    f, lab, s, m = flights.summary, labels.summary, shards.summary, merged.summary
    labelled = max(lab["labelled"], 1)
    seconds = {"flights": f["seconds"], "labels": lab["seconds"], "render_export": s["seconds"]}
    if trained is not None:
        seconds["train"] = trained.summary["seconds"]
    return {"round": k, "scene": Path(config.scene).name, "seed": config.seed, "policy": f["policy"],
            "attempts": f["attempts"], "episodes_flown": f["episodes_flown"],
            "execution": config.evaluate.execution, "latency_s": config.evaluate.latency_s,
            "observation_codec": config.evaluate.observation_codec,
            "success_rate": f["success_rate"], "success_rate_ci95": f["success_rate_ci95"],
            "success_count": f["success_count"], "gate_passed_rate": f["gate_passed_rate"], "outcomes": f["outcomes"],
            "visited": lab["visited"], "labelled": lab["labelled"], "dropped": lab["dropped"],
            "dropped_reasons": lab["dropped_reasons"], "new_episodes": m["new_episodes"],
            "previous_episodes": m["previous_episodes"], "dataset_episodes": m["episodes"],
            "dataset": str(merged.path), "trained": None if trained is None else str(trained.path),
            "seconds": seconds,
            "seconds_per_labelled_frame": {k2: round(v / labelled, 4) for k2, v in seconds.items() if k2 != "train"},
            "load_average": list(os.getloadavg())}


def one_line(result: StageResult) -> str:
    s = result.summary
    lo, hi = s["success_rate_ci95"]
    return (f"round {s['round']}: {s['success_count']}/{s['episodes_flown']} flights succeeded "
            f"({s['success_rate']:.2f}, 95 % CI {lo:.2f}-{hi:.2f}); {s['visited']} states visited, {s['labelled']} "
            f"labelled, {s['dropped']} dropped; {s['dataset_episodes']} episodes in {result.path}"
            f"{'' if result.ran else ' (unchanged, skipped)'}")
