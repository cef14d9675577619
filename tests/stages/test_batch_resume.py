"""Resume: a batch run (2 worker processes) SIGKILLed at several points — a worker mid-episode,
the whole run mid-episode, the whole run mid-merge — then run again with the same config,
ends with every requested episode exactly once, the same episodes as the uninterrupted
in-process run, and a valid dataset; a half-written shard or dataset is never trusted."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np

from airvla_synth.export.lerobot import open_dataset, read_synthesis_table


def partial_shards(work: Path) -> list[Path]:
    return sorted((work / "batch" / "shards").glob(".episode_*.partial-*"))


def test_sigkill_at_several_points_then_resume(ci_tiny_run, seed_work_dir, batch_runs, tmp_path):
    start_run, wait_for, kill_all = batch_runs.start_run, batch_runs.wait_for, batch_runs.kill_all
    journal, check_consistent = batch_runs.journal, batch_runs.check_consistent
    work = tmp_path / "resume"
    overrides = seed_work_dir(ci_tiny_run, work)
    log = tmp_path / "run.log"

    # 1. a worker killed mid-episode (while its shard is being encoded): the pool restarts it
    proc = start_run(overrides, log, "--workers", "2")
    partial = wait_for(proc, lambda: partial_shards(work), "a shard being written", log)[0]
    os.kill(int(partial.name.rsplit("-", 1)[1]), signal.SIGKILL)
    # 2. then the whole run killed as soon as an episode is journaled (the other worker is mid-episode)
    wait_for(proc, lambda: journal(work), "a journaled episode", log)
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
    assert proc.wait(timeout=batch_runs.timeout_s) == 0, log.read_text()[-3000:]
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


def test_choose_takes_the_first_accepted_attempts_once_all_before_are_done():
    from airvla_synth.batch.ordered import first_accepted
    from airvla_synth.stages.episodes import AttemptOutcome

    def choose(outcomes, episodes, upto):
        return first_accepted(outcomes, episodes, upto, accepted=lambda o: o.accepted)

    def o(k, ok):
        return AttemptOutcome(k, "accepted" if ok else "rejected", None if ok else "collision", 60 if ok else 0,
                              f"episode_{k:06d}" if ok else None)

    done = {0: o(0, True), 1: o(1, False), 3: o(3, True), 4: o(4, True)}
    assert choose(done, 2, 20) is None  # attempt 2 is still running: it may be accepted
    done[2] = o(2, False)
    assert choose(done, 2, 20) == [0, 3]
    assert choose(done, 3, 20) == [0, 3, 4]
    assert choose(done, 4, 20) is None
    assert choose(done, 3, 4) is None  # the attempt cap


def test_journal_entry_without_its_shard_is_not_trusted(tmp_path):
    from airvla_synth.artifacts import atomic_write_json
    from airvla_synth.stages.episodes import AttemptOutcome, BatchPaths, read_journal

    paths = BatchPaths(tmp_path / "batch")
    for k, shard in ((0, "episode_000000"), (1, "episode_000001")):
        atomic_write_json(paths.entry(k), AttemptOutcome(k, "accepted", None, 60, shard).__dict__)
    (paths.shards / "episode_000000").mkdir(parents=True)
    atomic_write_json(paths.entry(2), AttemptOutcome(2, "rejected", "collision: table", 0, None).__dict__)
    (paths.journal / ".attempt_000003.json.partial-123").write_text("{")
    assert sorted(read_journal(paths)) == [0, 2]


def test_bad_batch_input_exits_2(run_cli, tmp_path, capsys):
    assert run_cli("run", "--config", "ci_tiny", f"work_dir={tmp_path}", "--workers", "-1") == 2
    assert "--workers" in capsys.readouterr().err
    assert run_cli("trajectories", "--config", "ci_tiny", f"work_dir={tmp_path}", "--workers", "-2") == 2
    assert "--workers" in capsys.readouterr().err
    assert run_cli("run", "--config", "ci_tiny", f"work_dir={tmp_path}", "batch.workers=-1") == 2
    assert "batch.workers" in capsys.readouterr().err
    assert run_cli("export", "--config", "ci_tiny", f"work_dir={tmp_path}", "export.layout=lerobot") == 2
    assert "export.layout" in capsys.readouterr().err
    assert not (tmp_path / "dataset").exists()
