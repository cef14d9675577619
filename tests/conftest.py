"""Shared fixtures. The ci_tiny pipeline runs once per test session, stage by stage, into
one work folder; a test asks for the stage it needs and gets the folder (stages skip work
whose inputs are unchanged, so asking twice costs nothing). Tests are grouped in folders that
mirror the package (tests/render for airvla_synth/render, ...); helpers they share live here."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def _run_cli(*argv: str) -> int:
    from airvla_synth.cli import main

    return main(list(argv))


@pytest.fixture(scope="session")
def run_cli():
    """``run_cli(*argv) -> exit status``: the ``airvla-synth`` command line, in-process."""
    return _run_cli


def _stage(work: Path, stage: str) -> Path:
    rc = _run_cli(stage, "--config", "ci_tiny", f"work_dir={work}")
    assert rc == 0, f"airvla-synth {stage} failed with exit status {rc}"
    return work


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real test data next to the repository (splats, the fox capture). Missing: a skip on a
    developer's machine, a failure in CI (``CI=true``), where the data must be there."""
    if not SHARED_DATA.is_dir():
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"shared test data not found at {SHARED_DATA} (CI=true: the data must be present)")
        pytest.skip(f"shared test data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def ci_tiny_work(tmp_path_factory) -> Path:
    """The session's ci_tiny work folder (empty until a stage fixture runs)."""
    return tmp_path_factory.mktemp("ci_tiny_work")


@pytest.fixture(scope="session")
def ci_tiny_capture(ci_tiny_work) -> Path:
    return _stage(ci_tiny_work, "capture")


@pytest.fixture(scope="session")
def ci_tiny_colmap(ci_tiny_capture) -> Path:
    return _stage(ci_tiny_capture, "colmap")


@pytest.fixture(scope="session")
def ci_tiny_splat(ci_tiny_colmap) -> Path:
    return _stage(ci_tiny_colmap, "train")


@pytest.fixture(scope="session")
def ci_tiny_trajectories(ci_tiny_work) -> Path:
    return _stage(ci_tiny_work, "trajectories")


@pytest.fixture(scope="session")
def ci_tiny_run(ci_tiny_splat, ci_tiny_trajectories) -> Path:
    """The whole ci_tiny pipeline (``airvla-synth run``), dataset included."""
    return _stage(ci_tiny_splat, "run")


@pytest.fixture(scope="session")
def ci_tiny_config(ci_tiny_run):
    """The config of the session's ci_tiny run (its work folder)."""
    from airvla_synth.config import load_config

    return load_config("ci_tiny", [f"work_dir={ci_tiny_run}"])


@pytest.fixture(scope="session")
def seed_work_dir():
    """``seed_work_dir(src, dst) -> overrides``: a fresh work dir that reuses ``src``'s splat, gripper
    library and trajectories (stage outputs with matching stamps) so that only the episodes stage runs."""

    def seed(src: Path, dst: Path) -> list[str]:
        dst.mkdir(parents=True, exist_ok=True)
        for name in ("gripper_library", "trajectories"):
            if (src / name).is_dir():
                shutil.copytree(src / name, dst / name)
        return [f"work_dir={dst}", f"splat={src / 'splat' / 'splat.ply'}"]

    return seed
