"""Ray on a cluster that shares no folder with the driver: a head node (no CPUs for work, so every task
runs on a worker node) and two worker nodes of 1 CPU each, every node with its own Ray temp folder, the
worker nodes in mount namespaces of their own where the test's whole temp tree (the driver's work
folder, splat, gripper library, trajectories) is an empty tmpfs: a worker that opened a driver path
would find nothing there and write into a folder the driver never sees. Shown on the cluster first
(a task pinned to each worker node sees the folder empty, in another mount namespace); then
``airvla-synth trajectories --ray <cluster>`` flies the in-process stage's attempts into the same files,
and ``airvla-synth run --ray <cluster>`` of ci_tiny, SIGKILLed once an episode is journaled and run
again, ends with the same episodes as the in-process run, each exactly once, in a dataset
LeRobotDataset loads, the episodes journaled before the kill untouched, and every attempt journaled as
run on a worker node (the Ray node id in its entry): both worker nodes, never the head node."""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from airvla_synth.export.lerobot import open_dataset, read_synthesis_table

NODE_START_S = 180
EPISODES = 3
"""ci_tiny's: the first run is killed once one attempt is journaled; the rerun then has at least two to do, at
once, so on two 1-CPU worker nodes (the run's attempts journaled on both, whichever attempt the kill lands
after). At ci_tiny's 64 x 64: another resolution would rebuild the gripper library in the driver (~9 s
under load), more than its smaller renders save on the workers (~2 s an episode)."""


def unshare_prefix() -> list[str] | None:
    """The command prefix that runs a command in a mount namespace of its own (root, else a user
    namespace mapped to root), or None where this machine allows neither."""
    for prefix in (["unshare", "-m"], ["unshare", "-r", "-m"]):
        if shutil.which(prefix[0]) and subprocess.run([*prefix, "sh", "-c", "mount -t tmpfs tmpfs /mnt"],
                                                      capture_output=True).returncode == 0:
            return prefix
    return None


def start_isolated_node(prefix: list[str], address: str, temp_dir: str, hidden: Path, log: Path) -> subprocess.Popen:
    """``ray start`` of a 1-CPU worker node in its own mount namespace, ``hidden`` covered by an empty tmpfs."""
    ray_cli = Path(sys.executable).parent / "ray"
    script = (f"mount --make-rprivate / && mount -t tmpfs tmpfs {shlex.quote(str(hidden))} && exec "
              f"{shlex.quote(str(ray_cli))} start --address={address} --num-cpus=1 --temp-dir={temp_dir} "
              "--disable-usage-stats --include-log-monitor=False --block")  # no log monitor: the driver reads no logs
    return subprocess.Popen([*prefix, "sh", "-c", script], stdout=open(log, "ab"), stderr=subprocess.STDOUT,
                            start_new_session=True)


def stop_node(proc: subprocess.Popen) -> None:
    """SIGTERM the ``ray start --block`` we started (it stops its node's processes), then SIGKILL its group."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def test_ray_cluster_without_shared_folder_survives_a_driver_sigkill(ci_tiny_run, seed_work_dir, batch_runs,
                                                                      tmp_path, tmp_path_factory, monkeypatch):
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    prefix = unshare_prefix()
    if prefix is None:
        pytest.skip("needs mount namespaces (unshare -m) to hide the driver's folders from the worker nodes")
    hidden = tmp_path_factory.getbasetemp()  # every folder of this test session, ci_tiny_run's included
    work = tmp_path / "driver" / "work"
    seed_work_dir(ci_tiny_run, work)
    shutil.rmtree(work / "trajectories")  # flown on the cluster below
    shutil.copy(ci_tiny_run / "splat" / "splat.ply", tmp_path / "driver" / "splat.ply")
    overrides = [f"work_dir={work}", f"splat={tmp_path / 'driver' / 'splat.ply'}", f"episodes={EPISODES}",
                 "scene_check.enabled=false"]  # the session's ci_tiny run checked this splat

    ray_temp = Path(tempfile.mkdtemp(prefix="airvla_ray_", dir="/tmp"))  # outside ``hidden``; short socket paths
    assert not ray_temp.is_relative_to(hidden)
    (ray_temp / "ray").mkdir()
    monkeypatch.setenv("RAY_TMPDIR", str(ray_temp))  # Ray's default folder (the cluster's address file) too
    cluster = Cluster(initialize_head=True, enable_token_auth=False,
                      head_node_args={"num_cpus": 0, "temp_dir": str(ray_temp / "head"), "include_dashboard": False})
    nodes: list[subprocess.Popen] = []
    try:
        for i in range(2):
            nodes.append(start_isolated_node(prefix, cluster.address, str(ray_temp / f"worker{i}"), hidden,
                                             tmp_path / f"node{i}.log"))
        ray.init(address=cluster.address, include_dashboard=False, log_to_driver=False)
        head = cluster.head_node.node_id
        deadline = time.monotonic() + NODE_START_S
        while len(workers := [n for n in ray.nodes() if n["Alive"] and n["NodeID"] != head]) < 2:
            assert time.monotonic() < deadline, [p.read_text()[-2000:] for p in tmp_path.glob("node*.log")]
            assert all(p.poll() is None for p in nodes), [p.read_text()[-2000:] for p in tmp_path.glob("node*.log")]
            time.sleep(1)
        worker_nodes = {n["NodeID"] for n in workers}
        assert all(n["Resources"].get("CPU") == 1 for n in workers) and len(worker_nodes) == 2

        def mount_namespace_and_listing(folder: str) -> tuple[str, list[str]]:  # pickled by value (nested)
            return os.readlink("/proc/self/ns/mnt"), sorted(os.listdir(folder)) if os.path.isdir(folder) else [
                "<missing>"]

        look = ray.remote(num_cpus=1)(mount_namespace_and_listing)
        seen = ray.get([look.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False))
                        .remote(str(work)) for n in workers])
        ours = os.readlink("/proc/self/ns/mnt")
        assert [listing for _, listing in seen] == [["<missing>"], ["<missing>"]]  # the driver's folder is not there
        assert all(ns != ours for ns, _ in seen) and work.is_dir()
        ray.shutdown()

        # the trajectories stage on the cluster: the same attempts and files as the in-process stage (whose
        # first EPISODES accepted attempts these are); the run below reuses them
        log = tmp_path / "run.log"
        cmd = [sys.executable, "-m", "airvla_synth.cli", "trajectories", "--config", "ci_tiny", *overrides,
               "--ray", cluster.address, "--workers", "2"]
        done = subprocess.run(cmd, stdout=open(log, "ab"), stderr=subprocess.STDOUT, timeout=batch_runs.timeout_s)
        assert done.returncode == 0, log.read_text()[-3000:]
        summary = json.loads((work / "trajectories" / "summary.json").read_text())
        ref_summary = json.loads((ci_tiny_run / "trajectories" / "summary.json").read_text())
        assert summary["episode_attempts"] == ref_summary["episode_attempts"][:EPISODES] and summary["workers"] == 2
        flown = sorted((work / "trajectories").glob("episode_*.npz"))
        assert len(flown) == EPISODES
        for got_file in flown:
            with np.load(ci_tiny_run / "trajectories" / got_file.name) as want, np.load(got_file) as got:
                for name in want.files:
                    np.testing.assert_array_equal(got[name], want[name], err_msg=f"{got_file.name}: {name}")

        ray_flags = ("--ray", cluster.address, "--workers", "2")
        proc = batch_runs.start_run(overrides, log, *ray_flags)
        batch_runs.wait_for(proc, lambda: batch_runs.journal(work), "a journaled episode", log)
        batch_runs.kill_all(proc)
        batch_runs.check_consistent(work)
        before = batch_runs.journal(work)
        assert 1 <= len(before)

        proc = batch_runs.start_run(overrides, log, *ray_flags)
        assert proc.wait(timeout=batch_runs.timeout_s) == 0, log.read_text()[-3000:]
    finally:
        if ray.is_initialized():
            ray.shutdown()
        for proc in nodes:
            stop_node(proc)
        cluster.shutdown()
        shutil.rmtree(ray_temp, ignore_errors=True)

    batch_runs.check_consistent(work)
    after = batch_runs.journal(work)
    for k, entry in before.items():  # journaled work is never redone
        assert after[k] == entry
    accepted_before = sum(e["status"] == "accepted" for e in before.values())
    assert accepted_before < sum(e["status"] == "accepted" for e in after.values()) == EPISODES  # rerun: the rest
    ran_on = {k: entry["node"] for k, entry in after.items()}
    assert head not in ran_on.values(), f"attempts journaled as run on the head node {head}: {ran_on}"
    assert set(ran_on.values()) == worker_nodes, f"attempts' nodes {ran_on}, worker nodes {sorted(worker_nodes)}"
    ds, ref = open_dataset(work / "dataset"), open_dataset(ci_tiny_run / "dataset")
    assert ds.num_episodes == EPISODES
    n = int(sum(ref.meta.episodes["length"][:EPISODES]))
    assert len(ds) == n
    table, ref_table = read_synthesis_table(work / "dataset"), read_synthesis_table(ci_tiny_run / "dataset")
    assert table["attempt_index"].tolist() == ref_table["attempt_index"].tolist()[:EPISODES]
    assert len(set(table["attempt_index"])) == EPISODES  # each episode exactly once
    for c in ("observation.state", "action", "episode_index", "frame_index"):
        np.testing.assert_allclose(np.asarray(ds.hf_dataset.with_format("numpy")[c]),
                                   np.asarray(ref.hf_dataset.with_format("numpy")[c])[:n], atol=1e-6, err_msg=c)
    last = ds[len(ds) - 1]  # the videos decode to the end
    assert last["observation.images.downward"].shape == (3, 64, 64)
