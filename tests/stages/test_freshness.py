"""What a run redoes: nothing when nothing changed; the episodes (and what follows them) when a
file of the code an episode runs changed; the stages before them (the splat, the scene check, the gripper
library) stay as they were.

The run is made from a copy of the package, so that a source file can really be edited between
two runs (the stages digest the source of the modules they run)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _run(tree: Path, work: Path, splat: Path) -> str:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_WAIT_POLICY="PASSIVE", HF_HUB_OFFLINE="1")
    cmd = [sys.executable, "-m", "airvla_synth.cli", "run", "--config", "ci_tiny", f"work_dir={work}",
           f"splat={splat}", "episodes=1"]
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout.strip().splitlines()[-1]


def _unchanged(summary: str) -> set[str]:
    m = re.search(r"unchanged: ([a-z_, ]+);", summary)
    return set(m.group(1).split(", ")) if m else set()


def test_a_changed_episode_module_redoes_the_episodes_and_nothing_else(ci_tiny_run, tmp_path):
    tree = tmp_path / "tree"
    for name in ("airvla_synth", "configs", "scenes"):
        shutil.copytree(REPO / name, tree / name, ignore=shutil.ignore_patterns("__pycache__"))
    work = tmp_path / "work"
    splat = ci_tiny_run / "splat" / "splat.ply"

    first = _run(tree, work, splat)
    assert "episodes" not in _unchanged(first)
    journal = sorted((work / "batch" / "journal").glob("attempt_*.json"))
    before = {p.name: p.stat().st_mtime_ns for p in journal}

    again = _run(tree, work, splat)
    assert _unchanged(again) == {"splat", "scene_check", "gripper_library", "episodes", "merge", "report"}, again
    assert {p.name: p.stat().st_mtime_ns for p in (work / "batch" / "journal").glob("attempt_*.json")} == before

    schema = tree / "airvla_synth" / "export" / "schema.py"
    schema.write_text(schema.read_text() + "\n# an edit: the dataset schema module changed\n")
    edited = _run(tree, work, splat)
    assert _unchanged(edited) == {"splat", "scene_check", "gripper_library"}, edited
    after = {p.name: p.stat().st_mtime_ns for p in (work / "batch" / "journal").glob("attempt_*.json")}
    assert after.keys() == before.keys() and all(after[k] > before[k] for k in before)  # every episode redone
