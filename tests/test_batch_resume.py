"""Resume: a batch run (2 worker processes) SIGKILLed at several points — a worker mid-episode,
the whole run mid-episode, the whole run mid-merge — then run again with the same config,
ends with every requested episode exactly once, the same episodes as the uninterrupted
in-process run, and a valid dataset; a half-written shard or dataset is never trusted."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from airvla_synth.export.lerobot import is_complete_dataset, open_dataset, read_synthesis_table

TIMEOUT_S = 400


def seed_work_dir(src: Path, dst: Path) -> list[str]:
    """A fresh work dir that reuses ``src``'s splat, gripper library and trajectories (stage outputs
    with matching stamps) so that only the batch stage runs. Returns the config overrides."""
    dst.mkdir(parents=True, exist_ok=True)
    for name in ("gripper_library", "trajectories"):
        if (src / name).is_dir():
            shutil.copytree(src / name, dst / name)
    return [f"work_dir={dst}", f"splat={src / 'splat' / 'splat.ply'}"]


def start_run(overrides: list[str], log: Path, *flags: str) -> subprocess.Popen:
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE", HF_HUB_OFFLINE="1")
    cmd = [sys.executable, "-m", "airvla_synth.cli", "run", "--config", "ci_tiny", *overrides, "--no-report", *flags]
    return subprocess.Popen(cmd, stdout=open(log, "ab"), stderr=subprocess.STDOUT, env=env, start_new_session=True)


def wait_for(proc: subprocess.Popen, cond, what: str, log: Path):
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        found = cond()
        if found:
            return found
        if proc.poll() is not None:
            pytest.fail(f"run ended (rc {proc.returncode}) before {what}:\n{log.read_text()[-3000:]}")
        time.sleep(0.02)
    proc.kill()
    pytest.fail(f"timed out waiting for {what}")


def kill_all(proc: subprocess.Popen) -> None:
    """SIGKILL the driver and its workers (its whole session), as a crash or an OOM kill would."""
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def partial_shards(work: Path) -> list[Path]:
    return sorted((work / "batch" / "shards").glob(".episode_*.partial-*"))


def journal(work: Path) -> dict[int, dict]:
    out = {}
    for p in (work / "batch" / "journal").glob("attempt_*.json"):
        entry = json.loads(p.read_text())
        out[entry["attempt_index"]] = entry
    return out


def check_consistent(work: Path) -> None:
    """What a killed run may leave: journal entries only for complete shards, no half dataset."""
    for k, entry in journal(work).items():
        if entry["status"] == "accepted":
            assert is_complete_dataset(work / "batch" / "shards" / entry["shard"]), f"attempt {k}"
    if (work / "dataset").exists():
        assert is_complete_dataset(work / "dataset")


def test_sigkill_at_several_points_then_resume(ci_tiny_run, tmp_path):
    work = tmp_path / "resume"
    overrides = seed_work_dir(ci_tiny_run, work)
    log = tmp_path / "run.log"

    # 1. a worker killed mid-episode (while its shard is being encoded): the pool restarts it
    proc = start_run(overrides, log, "--workers", "2")
    partial = wait_for(proc, lambda: partial_shards(work), "a shard being written", log)[0]
    os.kill(int(partial.name.rsplit("-", 1)[1]), signal.SIGKILL)
    # 2. then the whole run killed while another episode is mid-write
    wait_for(proc, lambda: journal(work) and partial_shards(work), "a journaled episode and another one mid-write",
             log)
    kill_all(proc)
    check_consistent(work)
    done_before = journal(work)
    assert len(done_before) >= 1

    # 3. rerun, killed mid-merge (the staging folder of the dataset exists)
    proc = start_run(overrides, log, "--workers", "2")
    wait_for(proc, lambda: list(work.glob(".dataset.partial-*")), "the merge", log)
    kill_all(proc)
    check_consistent(work)
    assert not (work / "dataset").exists()
    for k, entry in done_before.items():  # journaled work is never redone
        assert journal(work)[k] == entry

    # 4. rerun to the end
    proc = start_run(overrides, log, "--workers", "2")
    assert proc.wait(timeout=TIMEOUT_S) == 0, log.read_text()[-3000:]
    check_consistent(work)
    assert not partial_shards(work) and not list(work.glob(".dataset.*"))

    ds = open_dataset(work / "dataset")
    ref = open_dataset(ci_tiny_run / "dataset")
    assert ds.num_episodes == ref.num_episodes == 3
    table, ref_table = read_synthesis_table(work / "dataset"), read_synthesis_table(ci_tiny_run / "dataset")
    assert table["attempt_index"].tolist() == ref_table["attempt_index"].tolist()
    assert len(set(table["attempt_index"])) == 3  # each requested episode exactly once
    cols = ["observation.state", "action", "episode_index", "frame_index"]
    got = {c: np.asarray(ds.hf_dataset.with_format("numpy")[c]) for c in cols}
    want = {c: np.asarray(ref.hf_dataset.with_format("numpy")[c]) for c in cols}
    for c in cols:
        np.testing.assert_allclose(got[c], want[c], atol=1e-6, err_msg=c)
    last = ds[len(ds) - 1]  # the videos decode to the end
    assert last["observation.images.downward"].shape == (3, 64, 64)
