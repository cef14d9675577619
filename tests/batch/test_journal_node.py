"""The journal's ``node`` field (the Ray node that ran an attempt): an entry written before it existed still
reads (as run without Ray), so an older interrupted run resumes instead of redoing its attempts; a new entry
round-trips it."""

from __future__ import annotations

import dataclasses
import json

from airvla_synth.batch.executors import ray_node_id
from airvla_synth.stages.episodes import AttemptOutcome, BatchPaths, read_journal

OLD_ENTRY = {"attempt_index": 3, "status": "rejected", "reason": "collision:gate", "num_frames": 0, "shard": None,
             "timings": {"trajectory": 0.5}, "worker": "host:1234"}
"""A journal entry as written before ``node`` existed."""


def test_an_entry_without_node_reads_as_run_without_ray(tmp_path):
    paths = BatchPaths(tmp_path / "batch")
    paths.journal.mkdir(parents=True)
    paths.entry(3).write_text(json.dumps(OLD_ENTRY))
    node = "ab" * 28
    paths.entry(4).write_text(json.dumps({**OLD_ENTRY, "attempt_index": 4, "node": node}))
    journal = read_journal(paths)
    assert sorted(journal) == [3, 4]  # neither is dropped (a dropped entry's attempt would be redone)
    assert journal[3] == AttemptOutcome(**OLD_ENTRY) and journal[3].node == ""
    assert journal[4].node == node and dataclasses.asdict(journal[4]) == {**OLD_ENTRY, "attempt_index": 4,
                                                                           "node": node}


def test_no_node_outside_ray():
    assert ray_node_id() == ""  # this process has not joined a Ray cluster
