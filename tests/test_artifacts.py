"""`airvla_synth.artifacts`: the hidden partial folders a stage builds in are cleaned only when their writer is
gone, so two commands writing into one work folder at once (two evaluations, say) do not delete each other's."""

from __future__ import annotations

import os
import subprocess
import sys

from airvla_synth.artifacts import clean_partials


def test_partials_of_a_running_process_are_kept_and_those_of_a_finished_one_removed(tmp_path):
    finished = subprocess.Popen([sys.executable, "-c", "pass"])
    finished.wait()
    live = tmp_path / f".eval_a.partial-{os.getpid()}"   # this process: still writing
    live.mkdir()
    (live / "eval.json").write_text("{}")
    stale = tmp_path / f".eval_b.partial-{finished.pid}"
    stale.mkdir()
    old = tmp_path / f".eval_c.old-{finished.pid}"
    old.write_text("")
    unnamed = tmp_path / ".eval_d.partial-x"
    unnamed.write_text("")
    clean_partials(tmp_path)
    assert (live / "eval.json").is_file()
    assert not stale.exists() and not old.exists() and not unnamed.exists()
