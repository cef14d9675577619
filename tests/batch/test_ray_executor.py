"""Ray: ``airvla-synth run --ray local`` (a local Ray instance, 2 CPUs) runs the same worker code
as the process pool, in Ray tasks (each journal entry names the local Ray node, and a process other than
the driver, this one: ``run_cli`` runs the command in-process), and produces the same episodes as the
in-process ci_tiny run (which the resume test shows the process pool reproduces too)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from airvla_synth.export.lerobot import open_dataset, read_synthesis_table

EPISODES = 2


def test_ray_local_produces_the_same_episodes(ci_tiny_run, run_cli, seed_work_dir, tmp_path):
    ray = pytest.importorskip("ray")

    work = tmp_path / "ray"
    overrides = seed_work_dir(ci_tiny_run, work)
    rc = run_cli("run", "--config", "ci_tiny", *overrides, f"episodes={EPISODES}", "--ray", "local", "--workers", "2")
    assert rc == 0
    report = json.loads((work / "report" / "report.json").read_text())
    assert report["executor"] == "ray" and report["workers"] == 2
    entries = [json.loads(p.read_text()) for p in (work / "batch" / "journal").glob("*.json")]
    assert entries and all(not e["worker"].endswith(f":{os.getpid()}") for e in entries)  # not in this, the driver
    nodes = {e["node"] for e in entries}  # in Ray tasks (a local process pool journals no node): the one local node
    assert len(nodes) == 1 and len(bytes.fromhex(nodes.pop())) == ray.NodeID.size(), entries

    ds, ref = open_dataset(work / "dataset"), open_dataset(ci_tiny_run / "dataset")
    assert ds.num_episodes == EPISODES
    n = int(sum(ref.meta.episodes["length"][:EPISODES]))
    assert len(ds) == n
    table, ref_table = read_synthesis_table(work / "dataset"), read_synthesis_table(ci_tiny_run / "dataset")
    assert table["attempt_index"].tolist() == ref_table["attempt_index"].tolist()[:EPISODES]
    for c in ("observation.state", "action", "frame_index"):
        got = np.asarray(ds.hf_dataset.with_format("numpy")[c])
        want = np.asarray(ref.hf_dataset.with_format("numpy")[c])[:n]
        np.testing.assert_allclose(got, want, atol=1e-6, err_msg=c)
    a, b = ds[n - 1]["observation.images.forward"].numpy(), ref[n - 1]["observation.images.forward"].numpy()
    assert np.abs(a - b).mean() < 0.02  # same renders (lossy video both times)
