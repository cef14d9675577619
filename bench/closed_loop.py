"""The paper's data experiment in closed loop: does a policy trained on demos + synthetic recovery data fly the
gate better than one trained on the demos alone?

    .venv/bin/python bench/closed_loop.py [--preset full|verify|smoke] [--seed S] [--out DIR] [--json FILE]
        [--policies airflow,act] [--steps N] [--eval-starts N] [--dagger-rounds N] [--dagger-episodes N]
        [--execution ideal|sync|async|ensemble|rtc] [key=value ...]

Arms (one training set and one policy per arm over both gate scenes, as the paper trains one policy on both gate
positions):

- ``demos``: what a pilot flies: ``--demos`` episodes per scene from the nominal start, no recovery waypoints,
  no disturbances (`NOMINAL_OVERRIDES`; the gate crossing point, after-gate point and goal height are drawn);
- ``demos+synthetic``: the demos plus ``--synthetic`` episodes per scene of the randomized recovery data (the
  defaults: perturbed starts, recovery waypoints, plant and disturbance draws), merged by ``airvla-synth merge``;
- ``demos+synthetic+dagger``: arm (b)'s set plus on-policy corrections, ``--dagger-rounds`` rounds of DAgger in
  the splat: round k flies policy k (round 1: arm (b)'s policy) from ``--dagger-episodes`` starts per scene with
  ``airvla-synth dagger rounds=1`` (the flight runtime of the evaluation; each visited state labelled by the
  expert), scene after scene, each scene's labelled episodes merged after the set before; policy k+1 is trained
  on round k's set with the arms' budget and seed; the arm is the last round's policy. The round's success
  (its flights, ``dagger.json``) is the DAgger curve;
- the learning curve: ``demos`` + the first N synthetic episodes per scene for each N of ``--curve``.

Each arm is trained by ``lerobot-train`` with the same policy, steps, batch size and seeds (``--train-seeds``), and
flown by ``airvla-synth evaluate scenes=gate_left,gate_right`` on the same ``--eval-starts`` held-out disturbed
starts per scene (attempts from ``evaluate.first_attempt``), at ``--latency`` s inference latency, the dataset's
codec on the observations, each policy in its execution mode (`EXECUTION`: airflow with RTC, the small ACT
ensembled; ``--execution`` sets one mode for every policy, e.g. ``ensemble``, which flew airflow best:
docs/results.md). The oracle and hover bounds are flown on the same starts.

Every part is a cached step, so rerunning the same command goes on where it stopped: the data are the product's
own resumable runs (``airvla-synth train-set``), a merged set is rebuilt only when a source's digest changed, a
training resumes from its last checkpoint (``lerobot-train --resume``) and restarts when its data or command
changed, an evaluation is skipped by the product when nothing it depends on changed. Progress is printed while a
step runs (the training step, the evaluation's episodes).

Printed: per arm and policy the success pooled over scenes (Wilson 95 %), the spread over training seeds, gate
passage, hover given gate, collisions; the exact McNemar test of ``demos+synthetic`` against ``demos`` on the
same starts; the outcome taxonomy. Written: ``<out>/closed_loop.json`` (and ``--json``), ``closed_loop.png``,
``learning_curve.png`` and each evaluation's ``paths.png`` under ``<out>/figures/``. In the JSON,
``arms.<arm>`` (``success_rate``, ``successes``, ``n`` pooled over scenes and training seeds, ``scenes`` per
scene, ``seeds`` per training seed) and ``paired`` (``mcnemar_p``, ...) are the first policy's numbers (the
headline); ``arms.<arm>.policies.<policy>`` and ``paired.policies.<policy>`` hold every policy's.

Presets (`PRESETS`): ``full`` the experiment a reviewer reads (hours on 2 cores); ``verify`` a reduced rerun
(one training seed ``--seed``, fewer steps and starts, <= 35 min on 2 cores) writing the same JSON keys;
``smoke`` a seconds-long check of the chain. Options given explicitly override the preset's values.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402

from airvla_synth.compositing.library import LIBRARY_FILE  # noqa: E402
from airvla_synth.evaluation.summary import paired_comparison, summarize  # noqa: E402
from airvla_synth.figures import save_figure, subplots  # noqa: E402
from airvla_synth.sim.outcome import OUTCOMES  # noqa: E402
from airvla_synth.stages.gripper_library import STAGE_DIR as LIBRARY_DIR  # noqa: E402
from airvla_synth.stages.procedural import SPLAT_NAME  # noqa: E402
from airvla_synth.stages.splat import SPLAT_DIR  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SCENES = ("gate_left", "gate_right")
NOMINAL_OVERRIDES = ("randomize.x0_position=[0,0,0]", "randomize.x0_velocity=[0,0,0]", "randomize.x0_yaw_deg=0",
                     "randomize.x0_tilt_deg=0", "randomize.recovery_prob=0", "disturbances.enabled=false")
"""Config overrides of the demos: the nominal start, no recovery waypoint, a nominal plant with no disturbances."""
DEMO_SEED, SYNTHETIC_SEED = 0, 1
"""Run seeds of the demos and of the synthetic data (different attempts of the randomizer)."""
RUN_ASSETS = (Path(SPLAT_DIR) / SPLAT_NAME, Path(LIBRARY_DIR) / LIBRARY_FILE)
"""A run folder's splat and gripper library, relative to it (what a DAgger round's folder gets copied)."""
DAGGER_FIRST_ATTEMPT = 2_000_000
"""The first randomizer attempt DAgger flies (the default ``dagger.first_attempt``: away from the data's attempts and
the evaluation's held-out starts)."""
SMALL_ACT = ("--policy.dim_model=128", "--policy.dim_feedforward=512", "--policy.n_heads=4",
             "--policy.n_encoder_layers=2", "--policy.n_decoder_layers=1", "--policy.chunk_size=20",
             "--policy.n_action_steps=10", "--policy.use_vae=false", "--policy.pretrained_backbone_weights=null",
             "--policy.optimizer_lr=1e-4", "--policy.optimizer_lr_backbone=1e-4")
POLICY_ARGS = {"airflow": (), "act": SMALL_ACT}
"""``lerobot-train --policy.*`` flags per policy type (airflow: the plugin's defaults; act: a small ACT)."""
EXECUTION = {"airflow": "rtc", "act": "ensemble"}
"""Execution mode of each policy type in the evaluation (`evaluation.runtime`): airflow with RTC (the issue's), the
small ACT with its best mode in `bench/runtime_modes.py` (ensemble: airvla_synth/evaluation/README.md)."""
ARM_A, ARM_B, ARM_C = "demos", "demos+synthetic", "demos+synthetic+dagger"


def slug(arm: str) -> str:
    """An arm's name as a folder or evaluation name (letters, digits, '_', '-', '.')."""
    return arm.replace("+", "_")


@dataclasses.dataclass(frozen=True)
class Preset:
    """The sizes of one experiment (per scene where it says so)."""

    demos: int                      # demo episodes per scene
    synthetic: int                  # synthetic episodes per scene in arm (b)
    curve: tuple[int, ...]          # synthetic episodes per scene of the learning curve's extra points
    policies: tuple[str, ...]
    train_seeds: tuple[int, ...]
    steps: int                      # lerobot-train steps per policy
    batch_size: int
    eval_starts: int                # held-out starts per scene
    max_episode_s: float            # evaluation timeout, s
    save_freq: int                  # checkpoint every this many steps (what a resume goes on from)
    dagger_rounds: int = 0          # DAgger rounds of arm (c) (0: no arm (c))
    dagger_episodes: int = 10       # flights per scene per DAgger round


PRESETS = {
    "full": Preset(demos=20, synthetic=200, curve=(50,), policies=("airflow", "act"), train_seeds=(1, 2),
                   steps=6000, batch_size=16, eval_starts=50, max_episode_s=20.0, save_freq=1000, dagger_rounds=2,
                   dagger_episodes=10),
    "verify": Preset(demos=20, synthetic=100, curve=(), policies=("airflow",), train_seeds=(1,), steps=1500,
                     batch_size=16, eval_starts=10, max_episode_s=20.0, save_freq=500),
    "smoke": Preset(demos=2, synthetic=2, curve=(), policies=("airflow",), train_seeds=(1,), steps=2, batch_size=2,
                    eval_starts=1, max_episode_s=2.0, save_freq=1, dagger_rounds=1, dagger_episodes=1),
}


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "airvla_synth.cli", *args]


def script(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


class Steps:
    """Runs the experiment's commands (output to a log per step, progress printed), records wall times."""

    def __init__(self, out: Path, env: dict):
        self.logs = out / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.env = env
        self.times: dict[str, float] = {}

    def run(self, label: str, command: list[str], env: dict | None = None, progress=None) -> None:
        """Run ``command`` to ``logs/<label>.log``; every 30 s print ``progress(log text)`` when given; exit on
        failure with the log's tail."""
        log = self.logs / (label.replace(" ", "_").replace("/", "_").replace("+", "_") + ".log")
        print(f"[{label}] {' '.join(command)}", flush=True)
        start = time.perf_counter()
        with open(log, "w") as fh:
            proc = subprocess.Popen(command, stdout=fh, stderr=subprocess.STDOUT, env=env or self.env, cwd=REPO)
            while True:
                try:
                    rc = proc.wait(timeout=30)
                    break
                except subprocess.TimeoutExpired:
                    if progress is not None:
                        note = progress(log.read_text(errors="replace"))
                        if note:
                            print(f"[{label}] {time.perf_counter() - start:.0f} s: {note}", flush=True)
        elapsed = round(time.perf_counter() - start, 1)
        self.times[label] = round(self.times.get(label, 0.0) + elapsed, 1)
        print(f"[{label}] {elapsed:.1f} s (log {log})", flush=True)
        if rc != 0:
            print(log.read_text(errors="replace")[-4000:], file=sys.stderr)
            raise SystemExit(f"{label} failed with exit status {rc}")


def step_env() -> dict:
    """The environment of the experiment's commands: this checkout first on the path, the hub offline."""
    return {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}".rstrip(os.pathsep),
            "HF_HUB_OFFLINE": "1"}


def last_match(marker: str):
    """A progress reader: the last line of the log containing ``marker`` (tqdm's carriage returns split too)."""
    def read(text: str) -> str | None:
        lines = [s.strip() for s in text.replace("\r", "\n").splitlines() if marker in s]
        return lines[-1][-160:] if lines else None
    return read


def dataset_digest(root: Path) -> str:
    """SHA-1 over the relative paths and bytes of every file of a LeRobot dataset folder."""
    h = hashlib.sha1()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def make_data(steps: Steps, out: Path, name: str, episodes: int, seed: int, extra: tuple[str, ...],
              overrides: list[str], resolution: int, workers: str) -> Path:
    """``airvla-synth train-set`` of both scenes into ``<out>/data/<name>`` (the product resumes and skips what is
    done); returns its merged dataset."""
    work = out / "data" / name
    steps.run(f"data {name}", cli("train-set", "--scenes", ",".join(SCENES), f"episodes={episodes}",
                                  f"resolution={resolution}", f"seed={seed}", *extra, *overrides,
                                  f"work_dir={work}", "--workers", workers),
              progress=last_match("episodes:"))
    return work / "dataset"


def merged_set(steps: Steps, out: Path, name: str, sources: list[Path]) -> Path:
    """``airvla-synth merge`` of ``sources`` into ``<out>/sets/<name>``; rebuilt only when a source changed."""
    target = out / "sets" / slug(name)
    stamp = target.with_name(slug(name) + ".sources.json")
    wanted = {str(s): dataset_digest(s) for s in sources}
    if target.is_dir() and stamp.is_file() and json.loads(stamp.read_text()) == wanted:
        print(f"[merge {name}] unchanged, skipped", flush=True)
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    steps.run(f"merge {name}", cli("merge", *map(str, sources), "-o", str(target), "--force"))
    stamp.write_text(json.dumps(wanted, indent=1) + "\n")
    return target


def checkpoint_step(train_dir: Path) -> int:
    """The step of ``<train_dir>/checkpoints/last`` (0 when there is none)."""
    state = train_dir / "checkpoints" / "last" / "training_state" / "training_step.json"
    return int(json.loads(state.read_text())["step"]) if state.is_file() else 0


def train(steps: Steps, out: Path, arm: str, policy: str, seed: int, dataset: Path, preset: Preset,
          threads: int) -> Path:
    """``lerobot-train`` of ``policy`` on ``dataset`` into ``<out>/train/<arm>/<policy>_s<seed>``: skipped when done,
    resumed from the last checkpoint when interrupted, restarted when the dataset or the command changed."""
    train_dir = out / "train" / slug(arm) / f"{policy}_s{seed}"
    command = [script("lerobot-train"), "--dataset.repo_id=airvla_synth/synthetic", f"--dataset.root={dataset}",
               "--dataset.video_backend=pyav", f"--policy.type={policy}", "--policy.device=cpu",
               "--policy.push_to_hub=false", *POLICY_ARGS[policy], f"--output_dir={train_dir}",
               f"--steps={preset.steps}", f"--batch_size={preset.batch_size}", "--num_workers=1",
               f"--save_freq={preset.save_freq}", f"--log_freq={max(1, min(100, preset.steps // 20))}",
               "--wandb.enable=false", f"--seed={seed}"]
    stamp = train_dir.with_name(train_dir.name + ".inputs.json")
    # the step count is not an input: more steps go on from the last checkpoint
    wanted = {"dataset": dataset_digest(dataset), "command": [c for c in command if not c.startswith("--steps=")]}
    done = checkpoint_step(train_dir)
    label = f"train {arm} {policy} s{seed}"
    if not (stamp.is_file() and json.loads(stamp.read_text()) == wanted) or done > preset.steps:
        if train_dir.exists():
            print(f"[{label}] its data or command changed, or it ran past {preset.steps} steps: training again",
                  flush=True)
            shutil.rmtree(train_dir)
        done = 0
    if done == preset.steps:
        print(f"[{label}] done ({done} steps), skipped", flush=True)
        return train_dir
    if done > 0:
        config = train_dir / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
        run = [script("lerobot-train"), f"--config_path={config}", "--resume=true", f"--steps={preset.steps}"]
        print(f"[{label}] resuming at step {done}", flush=True)
    else:
        run = command
    train_dir.parent.mkdir(parents=True, exist_ok=True)
    stamp.write_text(json.dumps(wanted, indent=1) + "\n")
    env = {**steps.env, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    steps.run(label, run, env=env, progress=last_match("step:"))
    return train_dir


def dagger_arm(steps: Steps, out: Path, policy: str, seed: int, first_policy: Path, first_set: Path, preset: Preset,
               args) -> tuple[Path, list[dict]]:
    """Arm (c) for one policy type and training seed (module docstring): returns the last round's trained policy
    folder and each round's ``dagger.json`` per scene. A round's scene folder gets the synthetic run's splat and
    gripper library (the room the data were rendered in), so the dagger stage makes neither again."""
    current_policy, current_set = first_policy, first_set
    rounds = []
    for k in range(1, preset.dagger_rounds + 1):
        per_scene = {}
        for i, scene in enumerate(SCENES):
            work = out / "dagger" / f"{policy}_s{seed}" / f"round_{k}" / scene
            # a block of starts per round and scene: the dagger stage refuses starts whose attempt index the set
            # already holds under the run seed, and the synthesis table does not name the scene
            first = DAGGER_FIRST_ATTEMPT + ((k - 1) * len(SCENES) + i) * preset.dagger_episodes
            source = out / "data" / "synthetic" / scene
            for part in RUN_ASSETS:
                if not (work / part).is_file():
                    (work / part).parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(source / part, work / part)
            steps.run(f"dagger {policy} s{seed} round {k} {scene}", cli(
                "dagger", "--config", scene, f"policy={current_policy}", f"dagger.dataset={current_set}", "rounds=1",
                f"dagger.first_attempt={first}",
                f"episodes={preset.dagger_episodes}", f"resolution={args.resolution}", f"seed={SYNTHETIC_SEED}",
                f"work_dir={work}", f"sim.max_episode_s={preset.max_episode_s}", f"evaluate.latency_s={args.latency}",
                "evaluate.observation_codec=dataset", f"evaluate.execution={args.execution[policy]}", *args.overrides),
                progress=last_match("dagger"))
            round_dir = work / "dagger" / "round_1"
            per_scene[scene] = json.loads((round_dir / "dagger.json").read_text())
            current_set = round_dir / "dataset"
        rounds.append(per_scene)
        current_policy = train(steps, out, f"{ARM_C}_round{k}", policy, seed, current_set, preset, args.train_threads)
    return current_policy, rounds


def dagger_curve(rounds: dict[int, list[dict]]) -> list[dict]:
    """Per round: the round's flights pooled over scenes and training seeds (successes, n, rate) and the states
    visited, labelled and dropped."""
    curve = []
    for k in range(len(next(iter(rounds.values())))):
        docs = [d for per_seed in rounds.values() for d in per_seed[k].values()]
        n, wins = sum(d["episodes_flown"] for d in docs), sum(d["success_count"] for d in docs)
        curve.append({"round": k + 1, "successes": wins, "n": n, "success_rate": wins / n if n else None,
                      **{key: sum(d[key] for d in docs) for key in ("visited", "labelled", "dropped")}})
    return curve


def evaluate(steps: Steps, out: Path, name: str, policy: str, execution: str | None, args, preset: Preset) -> dict:
    """``airvla-synth evaluate scenes=gate_left,gate_right`` in the synthetic run's scene folders (the product skips
    it when nothing it depends on changed); returns its pooled ``eval.json``."""
    work = out / "data" / "synthetic"
    command = cli("evaluate", f"scenes={','.join(SCENES)}", f"work_dir={work}", f"policy={policy}", f"name={name}",
                  f"episodes={preset.eval_starts}", f"resolution={args.resolution}", f"seed={SYNTHETIC_SEED}",
                  f"sim.max_episode_s={preset.max_episode_s}", "evaluate.video=false",
                  f"evaluate.latency_s={args.latency}", "evaluate.observation_codec=dataset",
                  *([f"evaluate.execution={execution}"] if execution else []), *args.overrides)
    steps.run(f"evaluate {name}", command, progress=last_match("evaluate "))
    return json.loads((work / "eval" / name / "eval.json").read_text())


def starts_of(doc: dict) -> dict:
    """(scene, attempt) -> success of an evaluation's episodes."""
    return {(e["scene"], e["attempt"]): bool(e["success"]) for e in doc["episodes"]}


def arm_summary(docs: dict[int, dict]) -> dict:
    """One arm and policy over its training seeds: the pooled numbers (`summarize` over every seed's episodes),
    per seed success and the spread, per scene success."""
    records = [{**e, "train_seed": s} for s, d in docs.items() for e in d["episodes"]]
    pooled = summarize(records)
    per_seed = {str(s): {"success_rate": d["success_rate"], "successes": d["success_count"],
                         "n": d["episodes_flown"]} for s, d in docs.items()}
    rates = [v["success_rate"] for v in per_seed.values()]
    scenes = {}
    for scene in SCENES:
        rows = [r for r in records if r["scene"] == scene]
        if rows:
            k = sum(r["success"] for r in rows)
            scenes[scene] = {"success_rate": k / len(rows), "successes": k, "n": len(rows),
                             "success_rate_ci95": summarize(rows)["success_rate_ci95"]}
    return {"success_rate": pooled["success_rate"], "success_rate_ci95": pooled["success_rate_ci95"],
            "successes": pooled["success_count"], "n": len(records), "seeds": per_seed,
            "seed_spread": [min(rates), max(rates)], "scenes": scenes,
            **{k: pooled[k] for k in ("gate_passed_rate", "gate_passed_rate_ci95", "hover_given_gate_rate",
                                      "hover_given_gate_rate_ci95", "collision_rate", "collision_rate_ci95",
                                      "outcomes", "reasons", "mean_min_frame_clearance_m")}}


def paired(docs_a: dict[int, dict], docs_b: dict[int, dict]) -> dict:
    """``demos+synthetic`` (B) against ``demos`` (A), per training seed and pooled over the seeds (a pair is one
    start of one seed): `paired_comparison` (exact McNemar)."""
    per_seed = {str(s): paired_comparison(starts_of(docs_b[s]), starts_of(docs_a[s])) for s in docs_a if s in docs_b}
    pooled_b = {(s, *k): v for s in docs_b for k, v in starts_of(docs_b[s]).items()}
    pooled_a = {(s, *k): v for s in docs_a for k, v in starts_of(docs_a[s]).items()}
    return {**paired_comparison(pooled_b, pooled_a), "per_seed": per_seed,
            "reading": "only_a: starts demos+synthetic flew and demos did not; only_b: the reverse"}


def fmt_rate(doc: dict, key: str = "success_rate") -> str:
    v, (lo, hi) = doc[key], doc[key + "_ci95"]
    return "n/a" if v is None else f"{v:.2f} [{lo:.2f}, {hi:.2f}]"


def table(arms: dict, bounds: dict) -> str:
    head = (f"{'arm':<22} {'policy':<8} {'n':>4}  {'success (95 %)':<20} {'seed spread':<12} {'gate passed':<20} "
            f"{'hover | gate':<20} {'collisions':<20}")
    lines = [head, "-" * len(head)]
    for name, doc in bounds.items():
        lines.append(f"{name:<22} {'-':<8} {doc['episodes_flown']:>4}  {fmt_rate(doc):<20} {'-':<12} "
                     f"{fmt_rate(doc, 'gate_passed_rate'):<20} {fmt_rate(doc, 'hover_given_gate_rate'):<20} "
                     f"{fmt_rate(doc, 'collision_rate'):<20}")
    for arm, policies in arms.items():
        for policy, doc in policies.items():
            lo, hi = doc["seed_spread"]
            lines.append(f"{arm:<22} {policy:<8} {doc['n']:>4}  {fmt_rate(doc):<20} {f'{lo:.2f}-{hi:.2f}':<12} "
                         f"{fmt_rate(doc, 'gate_passed_rate'):<20} {fmt_rate(doc, 'hover_given_gate_rate'):<20} "
                         f"{fmt_rate(doc, 'collision_rate'):<20}")
    return "\n".join(lines)


def taxonomy_table(arms: dict) -> str:
    names = [o for o in OUTCOMES]
    head = f"{'arm':<22} {'policy':<8} " + " ".join(f"{n:>{max(6, len(n))}}" for n in names)
    lines = [head, "-" * len(head)]
    for arm, policies in arms.items():
        for policy, doc in policies.items():
            lines.append(f"{arm:<22} {policy:<8} " + " ".join(f"{doc['outcomes'].get(n, 0):>{max(6, len(n))}}"
                                                               for n in names))
    return "\n".join(lines)


def plot(arms: dict, bounds: dict, curve: dict, out: Path, title: str) -> None:
    """``closed_loop.png`` (success per arm and policy, Wilson bars, per-seed points) and ``learning_curve.png``."""
    rows = [(name, None, doc["success_rate"], doc["success_rate_ci95"], []) for name, doc in bounds.items()]
    rows += [(arm, policy, doc["success_rate"], doc["success_rate_ci95"],
              [v["success_rate"] for v in doc["seeds"].values()])
             for arm, policies in arms.items() for policy, doc in policies.items()]
    fig, ax = subplots(1, 1, figsize=(max(6.0, 1.3 * len(rows)), 4.0))
    for i, (name, policy, value, (lo, hi), seeds) in enumerate(rows):
        color = "0.7" if policy is None else {ARM_A: "tab:blue", ARM_B: "tab:orange"}.get(name, "tab:green")
        ax.bar(i, value, color=color, yerr=np.clip([[value - lo], [hi - value]], 0.0, None), capsize=4)
        ax.plot([i] * len(seeds), seeds, "k.", ms=6)
    ax.set_xticks(range(len(rows)), [n.replace("+", "+\n") + ("" if p is None else f"\n({p})") for n, p, *_ in rows],
                  fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success, both gate scenes")
    ax.set_title(textwrap.fill(title, 90), fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / "closed_loop.png", dpi=110)
    if len(curve) >= 2:
        fig, ax = subplots(1, 1, figsize=(5.5, 3.8))
        xs = sorted(curve)
        ys = [curve[x]["success_rate"] for x in xs]
        lo = [curve[x]["success_rate_ci95"][0] for x in xs]
        hi = [curve[x]["success_rate_ci95"][1] for x in xs]
        ax.errorbar(xs, ys, yerr=np.clip([np.subtract(ys, lo), np.subtract(hi, ys)], 0.0, None), marker="o",
                    capsize=4)
        ax.set_xlabel("synthetic episodes per gate scene (+ the demos)")
        ax.set_ylabel("success (95 % Wilson)")
        ax.set_ylim(0, 1.05)
        ax.set_title("learning curve of demos+synthetic", fontsize=9)
        fig.tight_layout()
        save_figure(fig, out / "learning_curve.png", dpi=110)


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def parse() -> tuple[argparse.Namespace, Preset]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), default="full")
    parser.add_argument("--out", type=Path, default=None, help="default outputs/bench_closed_loop_<preset>")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--seed", type=int, default=None, help="the one training seed (verify / smoke)")
    parser.add_argument("--policies", default=None, help="comma-separated policy types (airflow, act)")
    parser.add_argument("--steps", type=int, default=None, help="lerobot-train steps per policy")
    parser.add_argument("--eval-starts", type=int, default=None, help="held-out starts per scene")
    parser.add_argument("--synthetic", type=int, default=None, help="synthetic episodes per scene in arm (b)")
    parser.add_argument("--dagger-rounds", type=int, default=None, help="DAgger rounds of arm (c) (0: no arm (c))")
    parser.add_argument("--dagger-episodes", type=int, default=None, help="flights per scene per DAgger round")
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--latency", type=float, default=0.1, help="inference latency in simulated time, s")
    parser.add_argument("--workers", default="0", help="data generation workers (0: auto)")
    parser.add_argument("--train-threads", type=int, default=2, help="OMP threads of lerobot-train")
    parser.add_argument("--execution", default=None, choices=("ideal", "sync", "async", "ensemble", "rtc"),
                        help="execution mode of every policy's evaluations (default: EXECUTION per policy type); "
                             "a non-default mode is part of the evaluations' names, so each mode is kept")
    parser.add_argument("--no-curve", action="store_true", help="skip the learning curve's extra points")
    parser.add_argument("overrides", nargs="*", metavar="key=value",
                        help="airvla-synth config overrides of the evaluations")
    args = parser.parse_args()
    args.tag = "" if args.execution is None else f"_{args.execution}"
    args.execution = {p: args.execution or EXECUTION[p] for p in POLICY_ARGS}
    preset = PRESETS[args.preset]
    changes = {"policies": tuple(args.policies.split(",")) if args.policies else None, "steps": args.steps,
               "eval_starts": args.eval_starts, "synthetic": args.synthetic, "dagger_rounds": args.dagger_rounds,
               "dagger_episodes": args.dagger_episodes,
               "train_seeds": (args.seed,) if args.seed is not None else None,
               "curve": () if args.no_curve else None}
    preset = dataclasses.replace(preset, **{k: v for k, v in changes.items() if v is not None})
    unknown = [p for p in preset.policies if p not in POLICY_ARGS]
    if unknown:
        parser.error(f"--policies: unknown {unknown} (known: {sorted(POLICY_ARGS)})")
    if args.out is None:
        args.out = REPO / "outputs" / f"bench_closed_loop_{args.preset}"
    return args, preset


def main() -> None:
    args, preset = parse()
    out = args.out.resolve()
    steps = Steps(out, step_env())
    load_before = os.getloadavg()
    start = time.perf_counter()
    print(f"closed-loop experiment, preset {args.preset}: {preset}", flush=True)

    # 1. data: the demos, the synthetic data, the learning curve's smaller synthetic sets; merged per arm
    demos = make_data(steps, out, "demos", preset.demos, DEMO_SEED, NOMINAL_OVERRIDES, [], args.resolution,
                      args.workers)
    synthetic = make_data(steps, out, "synthetic", preset.synthetic, SYNTHETIC_SEED, (), [], args.resolution,
                          args.workers)
    sets = {ARM_B: merged_set(steps, out, ARM_B, [demos, synthetic]), ARM_A: demos}  # (b) first: the claim
    curve_sets = {}
    for n in sorted(set(preset.curve) - {0, preset.synthetic}):
        data = make_data(steps, out, f"synthetic_{n}", n, SYNTHETIC_SEED, (), [], args.resolution, args.workers)
        curve_sets[n] = merged_set(steps, out, f"{ARM_B}_{n}", [demos, data])

    # 2. bounds, then every arm x policy x training seed: train, evaluate
    bounds = {p: evaluate(steps, out, f"bench_{p}", p, None, args, preset) for p in ("oracle", "hover")}
    evals: dict[str, dict[str, dict[int, dict]]] = {}
    dagger_rounds: dict[str, dict[int, list[dict]]] = {}
    for policy in preset.policies:
        for arm, dataset in sets.items():
            for seed in preset.train_seeds:
                train_dir = train(steps, out, arm, policy, seed, dataset, preset, args.train_threads)
                evals.setdefault(arm, {}).setdefault(policy, {})[seed] = evaluate(
                    steps, out, f"bench_{slug(arm)}_{policy}_s{seed}{args.tag}", str(train_dir),
                    args.execution[policy], args, preset)
                if arm == ARM_B and preset.dagger_rounds > 0:
                    last, rounds = dagger_arm(steps, out, policy, seed, train_dir, dataset, preset, args)
                    dagger_rounds.setdefault(policy, {})[seed] = rounds
                    evals.setdefault(ARM_C, {}).setdefault(policy, {})[seed] = evaluate(
                        steps, out, f"bench_{slug(ARM_C)}_{policy}_s{seed}{args.tag}", str(last),
                        args.execution[policy], args, preset)
    curve_policy, curve_seed = preset.policies[0], preset.train_seeds[0]
    curve_docs = {0: evals[ARM_A][curve_policy][curve_seed], preset.synthetic: evals[ARM_B][curve_policy][curve_seed]}
    for n, dataset in curve_sets.items():
        train_dir = train(steps, out, f"{ARM_B}_{n}", curve_policy, curve_seed, dataset, preset, args.train_threads)
        curve_docs[n] = evaluate(steps, out, f"bench_{slug(ARM_B)}_{n}_{curve_policy}_s{curve_seed}{args.tag}",
                                 str(train_dir), args.execution[curve_policy], args, preset)

    # 3. numbers, tables, figures
    arms = {arm: {p: arm_summary(d) for p, d in policies.items()} for arm, policies in evals.items()}
    comparison = {p: paired(evals[ARM_A][p], evals[ARM_B][p]) for p in preset.policies}
    comparison_c = {p: paired(evals[ARM_B][p], evals[ARM_C][p]) for p in preset.policies if p in evals.get(ARM_C, {})}
    curves_dagger = {p: dagger_curve(r) for p, r in dagger_rounds.items()}
    headline = preset.policies[0]
    curve = {n: {"success_rate": d["success_rate"], "success_rate_ci95": d["success_rate_ci95"],
                 "successes": d["success_count"], "n": d["episodes_flown"]} for n, d in sorted(curve_docs.items())}
    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    for name in [f"bench_{p}" for p in bounds] + [f"bench_{slug(a)}_{p}_s{s}{args.tag}" for a in evals for p in evals[a]
                                                     for s in evals[a][p]]:
        for scene in SCENES:
            source = out / "data" / "synthetic" / scene / "eval" / name / "paths.png"
            if source.is_file():
                shutil.copyfile(source, figures / f"paths_{name}_{scene}.png")
    text = table(arms, bounds)
    lines = [text, "", "paired, exact McNemar (demos+synthetic vs demos, same starts):"]
    for p, c in comparison.items():
        lines.append(f"  {p}: n {c['n']}, only demos+synthetic {c['only_a']}, only demos {c['only_b']}, "
                     f"p = {c['mcnemar_p']:.4g}")
    for p, c in comparison_c.items():
        lines.append(f"  {p}, demos+synthetic+dagger vs demos+synthetic: n {c['n']}, only the dagger arm "
                     f"{c['only_a']}, only demos+synthetic {c['only_b']}, p = {c['mcnemar_p']:.4g}")
    for p, curve_d in curves_dagger.items():
        lines.append(f"  {p}, DAgger rounds (the round's flights, both scenes): " + ", ".join(
            f"round {r['round']} {r['successes']}/{r['n']} ({r['labelled']} of {r['visited']} states labelled)"
            for r in curve_d))
    lines += ["", "outcomes:", taxonomy_table(arms)]
    if len(curve) >= 2:
        lines += ["", f"learning curve ({curve_policy}, seed {curve_seed}): " + ", ".join(
            f"{n}: {c['successes']}/{c['n']}" for n, c in curve.items())]
    report = "\n".join(lines)
    print("\n" + report)
    wall = round(time.perf_counter() - start, 1)
    print(f"\nwall time {wall:.0f} s; steps (s): " + ", ".join(f"{k} {v:.0f}" for k, v in steps.times.items()))
    doc = {"command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]), "commit": git_commit(),
           "preset": args.preset, "sizes": dataclasses.asdict(preset), "resolution": args.resolution,
           "latency_s": args.latency, "execution": {p: args.execution[p] for p in preset.policies},
           "observation_codec": "dataset", "scenes": list(SCENES), "nominal_overrides": list(NOMINAL_OVERRIDES),
           "overrides": args.overrides, "headline_policy": headline,
           # arms.<arm> and paired: the headline (first) policy's numbers, every policy's under .policies
           "arms": {arm: {**policies[headline], "policy": headline, "policies": policies}
                    for arm, policies in arms.items()},
           "paired": {**comparison[headline], "policy": headline, "policies": comparison},
           "paired_dagger": {"reading": "only_a: starts demos+synthetic+dagger flew and demos+synthetic did not",
                             "policies": comparison_c},
           "dagger_rounds": {"curve": curves_dagger, "per_seed": dagger_rounds},
           "bounds": {n: {k: d[k] for k in ("success_rate", "success_rate_ci95", "gate_passed_rate",
                                            "episodes_flown", "outcomes")} for n, d in bounds.items()},
           "learning_curve": {"policy": curve_policy, "train_seed": curve_seed,
                              "points": {str(n): c for n, c in curve.items()}},
           "table": report, "wall_time_s": wall, "step_wall_time_s": steps.times,
           "machine": {"platform": platform.platform(), "processor": platform.processor(),
                       "python": platform.python_version(), "cpus": os.cpu_count(),
                       "load_average_before": load_before, "load_average_after": os.getloadavg()}}
    for path in [out / "closed_loop.json"] + ([args.json] if args.json else []):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc, indent=2) + "\n")
    plot(arms, bounds, curve, out, f"{args.preset}: {', '.join(preset.policies)} trained {preset.steps} steps; "
         f"{preset.demos} demos + {preset.synthetic} synthetic per scene; {preset.eval_starts} starts per scene, "
         f"latency {args.latency} s, {', '.join(sorted(set(args.execution[p] for p in preset.policies)))}")
    print(f"-> {out / 'closed_loop.json'}, {out / 'closed_loop.png'}")


if __name__ == "__main__":
    main()
