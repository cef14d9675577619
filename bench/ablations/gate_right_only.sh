#!/bin/bash
# One-scene ablation: arm (b)'s gate_right half alone (20 demos + 100 synthetic), same training (airflow, 1500
# steps, batch 16, seed 2), flown on the same 10 gate_right starts as the verify run. Does the two-scene policy's
# gate_right failure come from sharing one policy with gate_left? Needs the seed-2 verify run's folder first:
#   .venv/bin/python bench/closed_loop.py --preset verify --seed 2
# Writes outputs/bench_closed_loop_verify/ablation/gate_right_only/ and the evaluation's eval.json under
# outputs/bench_closed_loop_verify/data/synthetic/eval/ablation_gate_right_only_s2/ (results: docs/results.md).
set -e
cd "$(dirname "$0")/../.."
O=outputs/bench_closed_loop_verify
A=$O/ablation/gate_right_only
mkdir -p $A
T0=$(date +%s)
.venv/bin/python -m airvla_synth.cli merge $O/data/demos/gate_right/dataset $O/data/synthetic/gate_right/dataset -o $A/dataset --force
OMP_NUM_THREADS=2 MKL_NUM_THREADS=2 HF_HUB_OFFLINE=1 .venv/bin/lerobot-train --dataset.repo_id=airvla_synth/synthetic --dataset.root=$A/dataset --dataset.video_backend=pyav --policy.type=airflow --policy.device=cpu --policy.push_to_hub=false --output_dir=$A/train --steps=1500 --batch_size=16 --num_workers=1 --save_freq=500 --log_freq=75 --wandb.enable=false --seed=2 > $A/train.log 2>&1
T1=$(date +%s)
HF_HUB_OFFLINE=1 .venv/bin/python -m airvla_synth.cli evaluate scenes=gate_right work_dir=$O/data/synthetic policy=$A/train name=ablation_gate_right_only_s2 episodes=10 resolution=64 seed=1 sim.max_episode_s=20.0 evaluate.video=false evaluate.latency_s=0.1 evaluate.observation_codec=dataset evaluate.execution=rtc > $A/evaluate.log 2>&1
T2=$(date +%s)
echo "train $((T1-T0)) s, evaluate $((T2-T1)) s"
