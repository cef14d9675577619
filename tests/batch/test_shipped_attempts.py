"""Ray without a shared folder, without Ray: a folder sent as bytes comes back byte for byte; a worker
building an attempt from `ShippedInputs` opens none of the driver's paths (its config names a work
folder that does not exist, and it still does not after), and the files it returns, written by the
driver (`receive_attempt`), are the shard the in-process run wrote (same frames, a complete
dataset) with its journal entry; an executor puts an argument of consecutive submits once; a dead
worker's temporary folders are swept."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest

from airvla_synth.artifacts import read_tree, write_tree
from airvla_synth.config import load_config
from airvla_synth.export.dataset_info import DatasetInfo, schema_differences
from airvla_synth.export.lerobot import is_complete_dataset, open_dataset
from airvla_synth.scene.spec import load_scene
from airvla_synth.stages.episodes import (
    BatchPaths,
    ShippedInputs,
    WorkerContext,
    attempt_files,
    produce_shipped_attempt,
    read_journal,
    receive_attempt,
    sweep_dead_workers_folders,
)


def test_tree_bytes_round_trip_and_refuse_paths_outside(tmp_path):
    src = tmp_path / "src"
    files = {"meta/info.json": b'{"total_episodes": 1}', "data/chunk-000/file-000.parquet": bytes(range(256)) * 40,
             "videos/a b/x.mp4": b"\x00" * 3 + b"\xff", "empty.bin": b""}
    for rel, data in files.items():
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / rel).write_bytes(data)
    sent = read_tree(src)
    assert sent == files

    dst = tmp_path / "dst"
    (dst / "stale").mkdir(parents=True)  # an existing folder is replaced whole
    write_tree(dst, sent)
    assert read_tree(dst) == files
    assert not (dst / "stale").exists() and not list(tmp_path.glob(".dst.*"))

    for bad in ("../escape.txt", "/etc/x", "a/../../b"):
        with pytest.raises(ValueError, match="inside the folder"):
            write_tree(tmp_path / "bad", {bad: b"x"})
        assert not (tmp_path / "bad").exists() and not (tmp_path / "escape.txt").exists()


def test_shipped_attempt_opens_no_driver_path_and_lands_as_the_same_shard(ci_tiny_run, tmp_path):

    ref = BatchPaths(ci_tiny_run / "batch")
    journal = read_journal(ref)
    k = min(i for i, o in journal.items() if o.accepted)
    config = load_config("ci_tiny", [f"work_dir={ci_tiny_run}"])
    spec = load_scene(config.scene)
    inputs = ShippedInputs.of(config, spec, ci_tiny_run / "splat" / "splat.ply", ci_tiny_run / "gripper_library")
    given = attempt_files(ref, None, k)  # the driver's copy of the flown attempt
    assert given and all(name.startswith("trajectories/") for name in given)

    absent = tmp_path / "driver_work_not_on_this_node"
    worker_config = load_config("ci_tiny", [f"work_dir={absent}", f"splat={absent / 'splat.ply'}"])
    shipped = produce_shipped_attempt(worker_config, k, WorkerContext("", "", 1), inputs, given)
    assert not absent.exists()
    assert shipped.outcome.accepted and shipped.outcome.attempt_index == k
    assert shipped.outcome.num_frames == journal[k].num_frames
    assert not any(name.startswith(("journal/", "trajectories/")) for name in shipped.files)  # given files stay home
    assert any(name.startswith(f"shards/{shipped.outcome.shard}/meta/") for name in shipped.files)

    driver = BatchPaths(tmp_path / "driver" / "batch")
    outcome = receive_attempt(driver, shipped)
    assert read_journal(driver) == {k: outcome}
    assert is_complete_dataset(driver.shard(k))
    got, want = open_dataset(driver.shard(k)), open_dataset(ref.shard(k))
    assert len(got) == len(want) == journal[k].num_frames
    for c in ("observation.state", "action"):
        np.testing.assert_allclose(np.asarray(got.hf_dataset.with_format("numpy")[c]),
                                   np.asarray(want.hf_dataset.with_format("numpy")[c]), atol=1e-6, err_msg=c)


def test_shipped_attempt_reads_export_match_from_the_copy_sent(ci_tiny_run, teleop_dataset, tmp_path):
    """``export.match``'s schema reaches a worker with the inputs (its meta/ and data/, no videos): the worker's
    config names a matched dataset that is not on its node, and the shard has the real dataset's features."""

    real = teleop_dataset(tmp_path / "real", "absolute", height=64, width=64)
    cameras = {"forward": "observation.images.cam_front", "downward": "observation.images.cam_wrist",
               "external": "observation.images.cam_room"}
    config = load_config("ci_tiny", [f"work_dir={ci_tiny_run}", f"export.match={real}",
                                     *[f"export.cameras.{c}={k}" for c, k in cameras.items()]])
    inputs = ShippedInputs.of(config, load_scene(config.scene), ci_tiny_run / "splat" / "splat.ply",
                              ci_tiny_run / "gripper_library")
    assert "meta/info.json" in inputs.matched and any(name.startswith("data/") for name in inputs.matched)
    assert not any(name.startswith("videos/") for name in inputs.matched)

    ref = BatchPaths(ci_tiny_run / "batch")
    k = min(i for i, o in read_journal(ref).items() if o.accepted)
    absent = tmp_path / "not_on_this_node"
    worker_config = dataclasses.replace(config, work_dir=str(absent / "work"),
                                        export=dataclasses.replace(config.export, match=str(absent / "real")))
    shipped = produce_shipped_attempt(worker_config, k, WorkerContext("", "", 1), inputs, attempt_files(ref, None, k))
    assert not absent.exists()
    driver = BatchPaths(tmp_path / "driver" / "batch")
    receive_attempt(driver, shipped)
    assert schema_differences(DatasetInfo.read(real), DatasetInfo.read(driver.shard(k))) == []


def test_a_dead_workers_temporary_folders_are_swept(tmp_path):
    """Folders a Ray worker builds in carry its pid; those of a process that is gone (killed mid-attempt)
    are removed, those of a live process and unrelated folders are kept."""
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                          check=True)
    dead_pid = int(gone.stdout)
    dead = [tmp_path / f"airvla_synth_attempt_{dead_pid}_ab12", tmp_path / f"airvla_synth_match_{dead_pid}_cd34"]
    live = tmp_path / f"airvla_synth_attempt_{os.getpid()}_ef56"
    other = [tmp_path / "airvla_synth_attempt_q5er39bw", tmp_path / f"someone_else_{dead_pid}_x"]
    for folder in [*dead, live, *other]:
        (folder / "batch").mkdir(parents=True)
        (folder / "batch" / "file").write_bytes(b"x")
    removed = sweep_dead_workers_folders(tmp_path)
    assert sorted(removed) == sorted(dead)
    assert not any(f.exists() for f in dead) and live.is_dir() and all(f.is_dir() for f in other)
